//! A mission as the GCS starts it from a scenario file: only the `[briefing]` and the `map`
//! it names are read (the `[truth]` section is for the simulator and is never parsed here),
//! giving the [`MissionContext`] (briefing + map facts, paper Sec. 2.1), the planner's
//! [`SearchMap`] and the profile's ISRID [`RingDistances`].
//!
//! Used by `cairn-gcs serve` and by the `cairn mission` runner, so both fly the same mission.

use std::path::{Path, PathBuf};

use cairn_kb::map::MapFeature as KbFeature;
use cairn_kb::scenario_file::MAX_DRONES;
use cairn_kb::{Cover, KnowledgeBase, MapData, MissionFile, StructureCategory};
use cairn_proto::MissionTime;

use crate::context::{FeatureKind, MapFacts, MapFeature, MissionContext, TrailDensity, Vegetation};
use crate::mission::{MissionConfig, MissionControl, MissionError};
use crate::planner::{PlannerConfig, RingDistances, SearchMap};

/// Why a mission could not be set up; names the file and the field.
pub type SetupError = cairn_kb::ScenarioError;

/// Everything the GCS needs to start a mission.
#[derive(Debug, Clone)]
pub struct MissionSetup {
    /// Scenario id, e.g. `lost_girl_bear_lake`.
    pub scenario: String,
    pub ctx: MissionContext,
    pub map: SearchMap,
    pub map_path: PathBuf,
    pub rings: RingDistances,
}

impl MissionSetup {
    /// Reads a scenario's briefing and its map. `drones` overrides the briefing's count.
    pub fn from_scenario_file(
        path: &Path,
        kb: &KnowledgeBase,
        drones: Option<usize>,
    ) -> Result<MissionSetup, SetupError> {
        let (mission, map_data) = MissionFile::load(path, kb)?;
        let map_path = mission.map_path(path);
        MissionSetup::from_mission(
            &path.display().to_string(),
            mission,
            &map_data,
            map_path,
            kb,
            drones,
        )
    }

    /// The setup for a parsed mission file and its map (`map_path` is where the map was
    /// read from). The briefing is validated against the map and the knowledge base.
    pub fn from_mission(
        file: &str,
        mission: MissionFile,
        map_data: &MapData,
        map_path: PathBuf,
        kb: &KnowledgeBase,
        drones: Option<usize>,
    ) -> Result<MissionSetup, SetupError> {
        let bad = |field: &str, message: String| SetupError {
            file: file.to_owned(),
            field: field.into(),
            message,
        };
        mission.briefing.validate(file, map_data, kb)?;
        if mission.has_truth() {
            tracing::debug!(file = %file, "the file's [truth] section is for the simulator; not read");
        }
        let map = SearchMap::from_map(map_data);
        let n = drones.unwrap_or(usize::from(mission.briefing.drones));
        if n == 0 || n > MAX_DRONES {
            return Err(bad(
                "briefing.drones",
                format!("{n} must be in 1..={MAX_DRONES}"),
            ));
        }
        let briefing = mission.briefing.to_briefing(map_data, &mission.map, n);
        let ctx = MissionContext {
            briefing,
            map: map_facts(map_data),
            mission_area: None,
            zones: Vec::new(),
            operations: Default::default(),
            subject_facts: Default::default(),
        };
        ctx.validate().map_err(|m| bad("briefing", m.to_string()))?;
        let rings = rings(&ctx, &map, kb).map_err(|m| bad("briefing.profile", m))?;
        Ok(MissionSetup {
            scenario: mission.id,
            ctx,
            map,
            map_path,
            rings,
        })
    }

    /// The mission service core on the embedded defaults (built-in knowledge base,
    /// deterministic reasoner, embedded belief network).
    pub fn mission_control(
        &self,
        planner: PlannerConfig,
        cfg: MissionConfig,
        now: MissionTime,
    ) -> Result<MissionControl, MissionError> {
        let backend = std::sync::Arc::new(crate::pipeline::deterministic::Deterministic);
        self.mission_control_with(planner, cfg, now, backend)
    }

    /// [`MissionSetup::mission_control`] with another reasoner (its calls are the shell's
    /// to make: [`MissionControl::take_model_calls`]).
    pub fn mission_control_with(
        &self,
        planner: PlannerConfig,
        cfg: MissionConfig,
        now: MissionTime,
        backend: std::sync::Arc<dyn crate::reasoner::Reasoner>,
    ) -> Result<MissionControl, MissionError> {
        MissionControl::embedded_with(
            self.ctx.clone(),
            self.map.clone(),
            self.rings,
            planner,
            cfg,
            now,
            backend,
        )
    }
}

fn rings(
    ctx: &MissionContext,
    map: &SearchMap,
    kb: &KnowledgeBase,
) -> Result<RingDistances, String> {
    let s = &ctx.briefing.subject;
    let p = kb
        .profile(&s.profile)
        .ok_or_else(|| format!("no profile `{}` in the knowledge base", s.profile))?;
    RingDistances::from_profile(
        p,
        map.eco_region.unwrap_or(cairn_kb::EcoRegion::Any),
        map.terrain.unwrap_or(cairn_kb::Terrain::Any),
        s.age_years,
    )
    .ok_or_else(|| format!("profile `{}` has no distance ring", s.profile))
}

/// The relief: the map's ISRID terrain class, else its elevation grid's range (< 50 m flat,
/// < 300 m hilly), else unknown (the node stays unobserved).
fn terrain_of(map: &MapData) -> Option<crate::context::Terrain> {
    use crate::context::Terrain as T;
    match map.terrain {
        cairn_kb::Terrain::Mountainous => Some(T::Mountainous),
        cairn_kb::Terrain::Flat => Some(T::Flat),
        cairn_kb::Terrain::Any => map.elevation.as_ref().and_then(|g| {
            let (lo, hi) = g
                .elevations_m
                .iter()
                .fold((f64::MAX, f64::MIN), |(lo, hi), e| (lo.min(*e), hi.max(*e)));
            (hi >= lo).then_some(match hi - lo {
                r if r < 50.0 => T::Flat,
                r if r < 300.0 => T::Hilly,
                _ => T::Mountainous,
            })
        }),
    }
}

/// Map facts for Eq. 1 and the features stage 5 plans over, from the map: lakes, then
/// waterways, trails and roads, then structures, each kind in file order (unnamed ones are
/// "lake 2", "trail 1", ...).
pub fn map_facts(map: &MapData) -> MapFacts {
    let fallback = |kind: &str, i: usize, name: &Option<String>| {
        name.clone().unwrap_or_else(|| format!("{kind} {}", i + 1))
    };
    let mut features = Vec::new();
    let lakes = map.features.iter().filter_map(|f| match f {
        KbFeature::Lake { name, outline } => Some((name, outline)),
        _ => None,
    });
    for (i, (name, outline)) in lakes.enumerate() {
        features.push(MapFeature {
            name: fallback("lake", i, name),
            kind: FeatureKind::Water,
            polygon: Some(outline.clone()),
            line: Vec::new(),
        });
    }
    for (kind, fk) in [
        ("waterway", FeatureKind::Stream),
        ("trail", FeatureKind::Trail),
        ("road", FeatureKind::Road),
    ] {
        let lines = map.features.iter().filter_map(|f| match f {
            KbFeature::Waterway { name, line }
            | KbFeature::Trail { name, line, .. }
            | KbFeature::Road { name, line }
                if f.kind() == kind =>
            {
                Some((name, line))
            }
            _ => None,
        });
        for (i, (name, line)) in lines.enumerate() {
            features.push(MapFeature {
                name: fallback(kind, i, name),
                kind: fk,
                polygon: None,
                line: line.clone(),
            });
        }
    }
    let structures = map.features.iter().filter_map(|f| match f {
        KbFeature::Structure {
            name,
            category,
            location,
            ..
        } => Some((name, category, location)),
        _ => None,
    });
    for (i, (name, category, location)) in structures.enumerate() {
        let kind = if matches!(
            category,
            StructureCategory::Trailhead | StructureCategory::Parking
        ) {
            FeatureKind::Trailhead
        } else {
            FeatureKind::Structure
        };
        features.push(MapFeature {
            name: fallback("structure", i, name),
            kind,
            polygon: None,
            line: vec![*location],
        });
    }
    let covers = |c: &[Cover]| {
        map.features
            .iter()
            .any(|f| matches!(f, KbFeature::Landcover { cover, .. } if c.contains(cover)))
    };
    let (forest, open) = (
        covers(&[Cover::Forest]),
        covers(&[Cover::Open, Cover::Shrub]),
    );
    let count = |kind: &str| map.count(kind);
    MapFacts {
        eco_region: Some(map.eco_region),
        terrain: terrain_of(map),
        vegetation: Some(match (forest, open) {
            (true, true) => Vegetation::Mixed,
            (true, false) => Vegetation::Dense,
            _ => Vegetation::Open,
        }),
        water_nearby: Some(count("lake") + count("waterway") > 0),
        trails: Some(match count("trail") {
            0 => TrailDensity::None,
            1..=3 => TrailDensity::Some,
            _ => TrailDensity::Many,
        }),
        structures: Some(count("structure") + count("shelter") > 0),
        features,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_lost_girl_scenario_sets_up_without_reading_the_truth() {
        let kb = KnowledgeBase::embedded().unwrap();
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../knowledge_base/scenarios/missions/lost_girl_bear_lake.toml"
        ));
        let s = MissionSetup::from_scenario_file(path, &kb, Some(3)).unwrap();
        assert_eq!(s.ctx.briefing.drones.len(), 3);
        assert_eq!(s.ctx.briefing.mission.as_str(), "lost-girl-bear-lake");
        assert!(
            s.ctx
                .map
                .features
                .iter()
                .any(|f| f.name == "Bear Lake" && f.kind == FeatureKind::Water)
        );
        assert!(s.rings.p95_m > s.rings.p50_m);
        let mc = s
            .mission_control(
                PlannerConfig::default(),
                MissionConfig::default(),
                MissionTime::ZERO,
            )
            .unwrap();
        assert_eq!(mc.active_strategy(), cairn_proto::Strategy::Region);
        let e = MissionSetup::from_scenario_file(path, &kb, Some(0)).unwrap_err();
        assert_eq!(e.field, "briefing.drones");
    }

    #[test]
    fn a_flat_map_is_flat_and_the_eco_region_comes_along() {
        let dir = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../knowledge_base/scenarios/maps/"
        );
        let quarry = MapData::load(format!("{dir}quarry_ponds.geojson")).unwrap();
        let f = map_facts(&quarry);
        assert_eq!(f.terrain, Some(crate::context::Terrain::Flat));
        assert_eq!(f.eco_region, Some(cairn_kb::EcoRegion::Temperate));
        let mut unknown = quarry.clone();
        unknown.terrain = cairn_kb::Terrain::Any;
        // Its elevation grid spans under 50 m.
        assert_eq!(
            map_facts(&unknown).terrain,
            Some(crate::context::Terrain::Flat)
        );
        let lake = MapData::load(format!("{dir}rocky_lake.geojson")).unwrap();
        assert_eq!(
            map_facts(&lake).terrain,
            Some(crate::context::Terrain::Mountainous)
        );
    }
}
