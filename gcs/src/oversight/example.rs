//! The paper's lost-girl mission as a ready GCS mission, for tests and examples: the
//! knowledge base's mission file (`knowledge_base/scenarios/missions/lost_girl_bear_lake.toml`
//! on `maps/rocky_lake.geojson`, compiled in) set up as `cairn-gcs serve` sets it up, and
//! the clue reports of its knowledge-base scenario, each placed where the file's `[truth]`
//! puts that clue (stage 1 as the drone that saw it would send it). Live missions with the
//! operator console run over the simulator and real agents: `cairn mission --console`, or
//! `cairn-gcs serve` against a swarm.

use std::path::PathBuf;

use cairn_kb::{KnowledgeBase, MapData, MissionFile, ScenarioFile};
use cairn_proto::{ClueReport, GeoPoint, MissionTime};

use crate::context::MissionContext;
use crate::mission::{MissionConfig, MissionControl};
use crate::planner::{PlannerConfig, RingDistances, SearchMap};
use crate::setup::MissionSetup;

use super::{MapLayers, OversightError};

/// The lost-girl mission file and its map, compiled in so the example runs anywhere.
pub const LOST_GIRL_MISSION: &str =
    include_str!("../../../knowledge_base/scenarios/missions/lost_girl_bear_lake.toml");
pub const ROCKY_LAKE_MAP: &str =
    include_str!("../../../knowledge_base/scenarios/maps/rocky_lake.geojson");

/// A scenario ready to run: the mission as the GCS knows it, its map and rings, and the
/// clue reports the drones will send.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub ctx: MissionContext,
    pub map: SearchMap,
    pub map_text: &'static str,
    pub rings: RingDistances,
    /// Clue reports in the knowledge-base scenario's order, not yet timed.
    pub clues: Vec<ClueReport>,
}

fn err(m: impl std::fmt::Display) -> OversightError {
    OversightError::Config(format!("example scenario: {m}"))
}

/// The example scenarios, by name.
pub const SCENARIOS: [&str; 1] = ["lost-girl"];

impl Scenario {
    /// A scenario by name (see [`SCENARIOS`]).
    pub fn named(name: &str) -> Result<Scenario, OversightError> {
        match name {
            "lost-girl" => Scenario::from_mission(LOST_GIRL_MISSION, ROCKY_LAKE_MAP),
            other => Err(err(format!(
                "unknown scenario `{other}`; known: {}",
                SCENARIOS.join(", ")
            ))),
        }
    }

    /// The mission as `cairn mission` sets it up ([`MissionSetup`]: the file's briefing, the
    /// map's features and facts), and the clue reports of its knowledge-base scenario, each
    /// placed where the scenario's `[truth]` puts that clue.
    pub fn from_mission(mission: &str, map_text: &'static str) -> Result<Scenario, OversightError> {
        const FILE: &str = "lost_girl_bear_lake.toml";
        let kb = KnowledgeBase::embedded().map_err(err)?;
        let scenario = ScenarioFile::parse(FILE, mission).map_err(err)?;
        let map_data = MapData::parse(&scenario.map, map_text).map_err(err)?;
        scenario.validate(FILE, &map_data, &kb).map_err(err)?;
        let setup = MissionSetup::from_mission(
            FILE,
            MissionFile::parse(FILE, mission).map_err(err)?,
            &map_data,
            PathBuf::from(&scenario.map),
            &kb,
            None,
        )
        .map_err(err)?;
        let ctx = setup.ctx;
        let kb_scenario = scenario
            .kb_scenario
            .as_deref()
            .ok_or_else(|| err("the mission names no knowledge-base scenario"))?;
        let s = kb
            .scenario(kb_scenario)
            .ok_or_else(|| err(format!("no knowledge-base scenario `{kb_scenario}`")))?;
        let truth = &scenario.truth;
        let z = ctx.briefing.lkp.alt_amsl_m;
        let mut clues = Vec::new();
        for (n, c) in s.clues.iter().enumerate() {
            let t = kb
                .clue(&c.clue)
                .ok_or_else(|| err(format!("no library clue `{}`", c.clue)))?;
            let mut r = crate::scenario::clue_report(
                &ctx,
                t,
                c.location,
                c.c_cv,
                c.inspection_minutes,
                n as u64 + 1,
            );
            let placed = truth
                .clues
                .iter()
                .find(|p| p.clue == c.clue)
                .map(|p| p.latlon());
            let person = (truth.person_clue == c.clue).then_some(truth.final_location);
            if let Some(p) = placed.or(person) {
                r.position = GeoPoint::new(p.lat, p.lon, z, 0.0);
            }
            clues.push(r);
        }
        Ok(Scenario {
            ctx,
            map: setup.map,
            map_text,
            rings: setup.rings,
            clues,
        })
    }

    /// The embedded mission core for this scenario at mission time zero.
    pub fn mission(&self, cfg: MissionConfig) -> Result<MissionControl, OversightError> {
        MissionControl::embedded(
            self.ctx.clone(),
            self.map.clone(),
            self.rings,
            PlannerConfig::default(),
            cfg,
            MissionTime::ZERO,
        )
        .map_err(err)
    }

    /// The console's map layers for this scenario.
    pub fn layers(&self) -> Result<MapLayers, OversightError> {
        let mut l = MapLayers::for_mission(&self.ctx, Some(self.map_text))?;
        l.rings = Some(self.rings);
        Ok(l)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn lost_girl_scenario_builds_and_its_clues_are_on_the_map() {
        let s = Scenario::named("lost-girl").unwrap();
        assert_eq!(s.clues.len(), 7);
        let hat = s
            .clues
            .iter()
            .find(|c| c.label == "hat")
            .or(s.clues.last())
            .unwrap();
        let fence = s.ctx.briefing.geofence.clone().unwrap();
        let lat = |f: fn(f64, f64) -> f64| {
            fence
                .exterior
                .iter()
                .map(|p| p.lat)
                .fold(fence.exterior[0].lat, f)
        };
        assert!(hat.position.lat > lat(f64::min) && hat.position.lat < lat(f64::max));
        assert!(Scenario::named("nowhere").is_err());
    }
}
