//! The benchmark's mission set: the three maps (embedded, so the binary runs anywhere), every
//! knowledge-base profile, and seeds, through the simulator's seeded mission generator
//! (`cairn_sim::world::generator`, paper Sec. 5 method). Each mission has two views: the
//! simulator's (the scenario with its hidden truth) and the GCS's (briefing, map facts,
//! search map and ISRID rings, built with the same functions `cairn-gcs` uses).

use cairn_gcs::context::MissionContext;
use cairn_gcs::planner::{RingDistances, SearchMap};
use cairn_kb::KnowledgeBase;
use cairn_sim::world::{GeneratorConfig, MapData, MissionGenerator, ScenarioFile, World};

use super::BenchError;

/// The maps, modelled on the paper's settings (Sec. 5): file name and GeoJSON text.
pub const MAPS: [(&str, &str); 3] = [
    (
        "quarry_ponds.geojson",
        include_str!("../../../knowledge_base/scenarios/maps/quarry_ponds.geojson"),
    ),
    (
        "rocky_lake.geojson",
        include_str!("../../../knowledge_base/scenarios/maps/rocky_lake.geojson"),
    ),
    (
        "wooded_hills.geojson",
        include_str!("../../../knowledge_base/scenarios/maps/wooded_hills.geojson"),
    ),
];

/// One map, parsed for both sides.
pub struct BenchMap {
    pub file: &'static str,
    pub text: &'static str,
    pub data: MapData,
    pub search: SearchMap,
}

/// Parses the embedded maps.
pub fn load_maps() -> Result<Vec<BenchMap>, BenchError> {
    MAPS.iter()
        .map(|(file, text)| {
            let data = MapData::parse(file, text).map_err(|e| BenchError::Setup(e.to_string()))?;
            let search = SearchMap::from_map(&data);
            Ok(BenchMap {
                file,
                text,
                data,
                search,
            })
        })
        .collect()
}

/// One generated mission.
#[derive(Debug, Clone)]
pub struct BenchMission {
    /// Position in the mission list (0-based).
    pub index: usize,
    /// Index into [`MAPS`].
    pub map: usize,
    pub profile: String,
    /// Generator seed.
    pub seed: u64,
    /// The simulator's view (with the hidden truth).
    pub scenario: ScenarioFile,
    /// The GCS's view.
    pub ctx: MissionContext,
    pub rings: RingDistances,
}

impl BenchMission {
    /// The simulated world with the person and clues placed.
    pub fn world(&self, maps: &[BenchMap], kb: &KnowledgeBase) -> Result<World, BenchError> {
        let map = maps
            .get(self.map)
            .ok_or_else(|| BenchError::Setup(format!("no map {}", self.map)))?;
        World::with_truth(map.data.clone(), &self.scenario.truth, kb)
            .map_err(|e| BenchError::Setup(e.to_string()))
    }
}

/// `n` missions: mission `i` uses map `i % 3`, the profiles in turn and seed `seed + i`.
/// A (map, profile) pair the generator cannot serve (no ISRID ring for that terrain) is
/// skipped and the next profile takes its place, so exactly `n` missions come back.
pub fn generate(
    maps: &[BenchMap],
    kb: &KnowledgeBase,
    n: usize,
    seed: u64,
    cfg: &GeneratorConfig,
) -> Result<Vec<BenchMission>, BenchError> {
    let profiles = kb.profiles();
    if profiles.is_empty() || maps.is_empty() {
        return Err(BenchError::Setup("no profiles or no maps".into()));
    }
    let worlds: Vec<World> = maps.iter().map(|m| World::new(m.data.clone())).collect();
    let gens: Vec<MissionGenerator<'_>> = worlds
        .iter()
        .map(|w| MissionGenerator::new(w, kb, cfg.fence_margin_m))
        .collect();
    let mut out = Vec::with_capacity(n);
    let mut attempt = 0usize;
    while out.len() < n {
        let i = out.len();
        let map = i % maps.len();
        // Profiles cycle once per round of maps, so every map sees every profile.
        let profile = &profiles[(i / maps.len() + attempt) % profiles.len()];
        let s = seed.wrapping_add(i as u64);
        match gens[map].generate(profile, cfg, s) {
            Ok(g) => {
                let ctx = gcs_context(&g.scenario, &maps[map]);
                let age = ctx.briefing.subject.age_years;
                let rings = RingDistances::from_profile(
                    profile,
                    maps[map].data.eco_region,
                    maps[map].data.terrain,
                    age,
                )
                .ok_or_else(|| BenchError::Setup(format!("no rings for {}", profile.id)))?;
                out.push(BenchMission {
                    index: i,
                    map,
                    profile: profile.id.clone(),
                    seed: s,
                    scenario: g.scenario,
                    ctx,
                    rings,
                });
                attempt = 0;
            }
            Err(e) => {
                attempt += 1;
                if attempt > profiles.len() {
                    return Err(BenchError::Setup(format!(
                        "map {}: no profile can be generated: {e}",
                        maps[map].file
                    )));
                }
            }
        }
    }
    Ok(out)
}

/// The GCS's context for a generated scenario: the wire briefing and the map facts that
/// `cairn-gcs` derives from the same map text.
fn gcs_context(s: &ScenarioFile, map: &BenchMap) -> MissionContext {
    MissionContext {
        briefing: s.briefing(&map.data),
        map: cairn_gcs::setup::map_facts(&map.data),
        mission_area: None,
        zones: Vec::new(),
        operations: Default::default(),
        subject_facts: Default::default(),
    }
}
