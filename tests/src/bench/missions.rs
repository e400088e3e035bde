//! The benchmark's mission set: maps (the three repository maps embedded, so the binary runs
//! anywhere; the user's map files; procedural maps), every knowledge-base profile, and seeds, through the simulator's seeded mission generator
//! (`cairn_sim::world::generator`, paper Sec. 5 method). Each mission has two views: the
//! simulator's (the scenario with its hidden truth) and the GCS's (briefing, map facts,
//! search map and ISRID rings, built with the same functions `cairn-gcs` uses).

use cairn_gcs::context::MissionContext;
use cairn_gcs::planner::{RingDistances, SearchMap};
use cairn_kb::KnowledgeBase;
use cairn_proto::LatLon;
use cairn_sim::world::procedural::{self, MapKind};
use cairn_sim::world::{GeneratorConfig, MapData, MissionGenerator, ScenarioFile, World};
use serde::Serialize;
use std::path::PathBuf;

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

/// Where the benchmark's maps come from (`cairn bench missions --maps`); recorded in the
/// results as the words that name it.
#[derive(Debug, Clone, PartialEq)]
pub enum MapSpec {
    /// The three repository maps, embedded in the binary.
    Builtin,
    /// A map file, or every `*.geojson` in a directory (sorted by name).
    Path(PathBuf),
    /// `count` procedural maps of a kind (`cairn_sim::world::procedural`), seeds 1..=count.
    Procedural { kind: MapKind, count: u64 },
}

impl std::fmt::Display for MapSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MapSpec::Builtin => f.write_str("builtin"),
            MapSpec::Path(p) => write!(f, "{}", p.display()),
            MapSpec::Procedural { kind, count } => write!(f, "procedural:{kind}:{count}"),
        }
    }
}

impl Serialize for MapSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// Why a `--maps` value is no map spec; names the value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapSpecError {
    #[error("--maps {spec}: {source}")]
    Kind {
        spec: String,
        source: cairn_sim::world::procedural::UnknownMapKind,
    },
    #[error("--maps {spec}: the count `{count}` is not in 1..=1000")]
    Count { spec: String, count: String },
}

impl std::str::FromStr for MapSpec {
    type Err = MapSpecError;
    /// `builtin`, `procedural:KIND[:N]`, or a path.
    fn from_str(s: &str) -> Result<Self, MapSpecError> {
        if s == "builtin" {
            return Ok(MapSpec::Builtin);
        }
        if let Some(rest) = s.strip_prefix("procedural:") {
            let (kind, count) = rest.split_once(':').unwrap_or((rest, "3"));
            let kind: MapKind = kind.parse().map_err(|source| MapSpecError::Kind {
                spec: s.to_owned(),
                source,
            })?;
            let count: u64 = count
                .parse()
                .ok()
                .filter(|n| (1..=1000).contains(n))
                .ok_or_else(|| MapSpecError::Count {
                    spec: s.to_owned(),
                    count: count.to_owned(),
                })?;
            return Ok(MapSpec::Procedural { kind, count });
        }
        Ok(MapSpec::Path(PathBuf::from(s)))
    }
}

/// One map, parsed for both sides.
pub struct BenchMap {
    /// File name without `.geojson` (or `procedural-KIND-SEED`): the results' `map`.
    pub name: String,
    /// The corpus part it belongs to, for the per-group table: `repository`,
    /// `procedural:KIND`, or the directory the file was in.
    pub group: String,
    pub data: MapData,
    pub search: SearchMap,
}

impl BenchMap {
    fn new(name: String, group: String, data: MapData) -> BenchMap {
        let search = SearchMap::from_map(&data);
        BenchMap {
            name,
            group,
            data,
            search,
        }
    }
}

/// Parses the embedded maps.
pub fn load_maps() -> Result<Vec<BenchMap>, BenchError> {
    load(&[MapSpec::Builtin])
}

/// Reads, generates and parses every map the specs name, in order; a map that does not load
/// is an error naming the file, feature and field.
pub fn load(specs: &[MapSpec]) -> Result<Vec<BenchMap>, BenchError> {
    let mut out = Vec::new();
    for spec in specs {
        match spec {
            MapSpec::Builtin => {
                for (file, text) in MAPS {
                    let data =
                        MapData::parse(file, text).map_err(|e| BenchError::Setup(e.to_string()))?;
                    out.push(BenchMap::new(stem(file), "repository".into(), data));
                }
            }
            MapSpec::Path(p) => {
                let files = if p.is_dir() {
                    let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                        .map_err(|e| BenchError::Setup(format!("--maps {}: {e}", p.display())))?
                        .filter_map(|e| e.ok().map(|e| e.path()))
                        .filter(|f| f.extension().is_some_and(|x| x == "geojson"))
                        .collect();
                    v.sort();
                    if v.is_empty() {
                        return Err(BenchError::Setup(format!(
                            "--maps {}: no .geojson map in the directory",
                            p.display()
                        )));
                    }
                    v
                } else {
                    vec![p.clone()]
                };
                let group = if p.is_dir() {
                    p.file_name()
                        .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
                } else {
                    "user".into()
                };
                for f in files {
                    let data = MapData::load(&f).map_err(|e| BenchError::Setup(e.to_string()))?;
                    let name = f
                        .file_name()
                        .map_or_else(|| f.display().to_string(), |n| stem(&n.to_string_lossy()));
                    out.push(BenchMap::new(name, group.clone(), data));
                }
            }
            MapSpec::Procedural { kind, count } => {
                for seed in 1..=*count {
                    let data = procedural::generate(*kind, seed, PROCEDURAL_CENTRE, PROCEDURAL_KM);
                    out.push(BenchMap::new(
                        format!("procedural-{kind}-{seed}"),
                        format!("procedural:{kind}"),
                        data,
                    ));
                }
            }
        }
    }
    if out.is_empty() {
        return Err(BenchError::Setup("--maps: no map".into()));
    }
    Ok(out)
}

/// Where procedural maps are placed and how big they are (a 3 km square, about the paper's
/// search areas).
const PROCEDURAL_CENTRE: LatLon = LatLon {
    lat: 45.0,
    lon: 7.0,
};
const PROCEDURAL_KM: f64 = 3.0;

fn stem(file: &str) -> String {
    file.trim_end_matches(".geojson").to_string()
}

/// One generated mission.
#[derive(Debug, Clone)]
pub struct BenchMission {
    /// Position in the mission list (0-based).
    pub index: usize,
    /// Index into the run's maps.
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

/// `n` missions: mission `i` uses map `i % maps.len()`, the profiles in turn and seed `seed + i`.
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
        // Profiles cycle once per round of maps, so every map sees every profile; with more
        // maps than profiles they also step from map to map, so one round covers them all.
        let spread = if maps.len() > profiles.len() { map } else { 0 };
        let profile = &profiles[(i / maps.len() + spread + attempt) % profiles.len()];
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
                        maps[map].name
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
