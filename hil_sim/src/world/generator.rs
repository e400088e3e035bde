//! Seeded random missions from a map and a lost-person profile, after the paper's method
//! (Sec. 5): "relevant clues [placed] according to viable paths that might reasonably be taken
//! by the lost person, while non-relevant clues were scattered within and around the area".
//!
//! 1. LKP: a trailhead or parking lot (else a trail point near the map's centre).
//! 2. Straight-line distance from the LKP: drawn from the profile's ISRID rings (Koester 2008,
//!    via `cairn_kb::Profile::distance_ring`; `shared/data/isrid_distance_rings.csv`) by
//!    inverting the piecewise-linear CDF through (0, 0), (.25, p25), (.5, p50), (.75, p75),
//!    (.95, p95), (1, 1.25 × p95).
//! 3. Find feature: drawn from the profile's find-location shares (`find_locations.csv`); the
//!    destination is a point of that feature type near the drawn distance.
//! 4. Path: the line to the destination through a few waypoints, each pulled onto a nearby
//!    trail with the profile's trail attraction (High/Medium/Low = 0.8/0.4/0.1), nudged downhill
//!    or uphill by its elevation tendency, and kept out of lakes. The person walks it at a
//!    profile speed and stops where the elapsed time runs out.
//! 5. Clues: 2-5 relevant ones (the person's age class, not old) along the path; 2-5
//!    irrelevant ones (another owner, or long weathered) scattered around it.

use cairn_kb::{
    AgeClass, ClueKind, Condition, ElevationTendency, FindFeature, KnowledgeBase, Mobility, Profile,
};
use cairn_proto::{Daylight, LatLon, MissionId, Weather, WeatherCondition};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::map::{Cover, MapFeature, StructureCategory};
use super::model::World;
use super::scenario::{BriefingSpec, ClueTruth, GroundTruth, ScenarioFile, TrajectoryPoint};

/// How far inside the geofence the LKP (and the home beside it) must be: the envelope's
/// fence margin (20 m) plus the home's offset from the LKP (21 m) plus the fleet's spread
/// on the ground, with room to spare. Closer, the drones start inside the margin and the
/// envelope refuses every first leg.
pub const HOME_INSET_M: f64 = 80.0;

/// Generator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratorConfig {
    pub minutes_since_lkp: f64,
    pub drones: u8,
    /// Geofence inset from the map's extent, metres.
    pub fence_margin_m: f64,
    /// Inclusive range of relevant clues.
    pub relevant_clues: (usize, usize),
    /// Inclusive range of irrelevant clues.
    pub irrelevant_clues: (usize, usize),
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        GeneratorConfig {
            minutes_since_lkp: 60.0,
            drones: 7,
            fence_margin_m: 100.0,
            relevant_clues: (2, 5),
            irrelevant_clues: (2, 5),
        }
    }
}

/// Why a mission could not be generated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GenError {
    #[error("profile `{0}` has no distance ring for this map's eco-region and terrain")]
    NoRing(String),
    #[error("the map has no trail, trailhead or parking lot to put the LKP on")]
    NoLkp,
    #[error("the clue library has no person entry")]
    NoPerson,
    #[error("invalid mission id: {0}")]
    Id(String),
}

/// A generated mission and what was drawn for it.
#[derive(Debug, Clone, PartialEq)]
pub struct GeneratedMission {
    pub scenario: ScenarioFile,
    /// The straight-line distance drawn from the ISRID rings, metres.
    pub ring_distance_m: f64,
    /// The find feature drawn, and whether a destination of that type was found near the
    /// drawn distance (otherwise a point at that distance in a random direction is used).
    pub find_feature: FindFeature,
    pub feature_matched: bool,
}

/// Walking speed including rests, m/s: CAIRN's assumption by mobility class.
pub fn walking_speed_m_s(m: Mobility) -> f64 {
    match m {
        Mobility::Low => 0.45,
        Mobility::Medium => 0.75,
        Mobility::High => 1.05,
    }
}

/// A generator bound to one world; candidate destinations are indexed once.
pub struct MissionGenerator<'a> {
    world: &'a World,
    kb: &'a KnowledgeBase,
    candidates: Vec<(FindFeature, [f64; 2])>,
    lkps: Vec<[f64; 2]>,
    /// Inner rectangle (geofence) in ENU: min e, min n, max e, max n.
    fence: [f64; 4],
}

impl<'a> MissionGenerator<'a> {
    pub fn new(
        world: &'a World,
        kb: &'a KnowledgeBase,
        fence_margin_m: f64,
    ) -> MissionGenerator<'a> {
        let (s, w, n, e) = world.map().bounds();
        let sw = world.to_xy(LatLon::new(s, w));
        let ne = world.to_xy(LatLon::new(n, e));
        let fence = [
            sw[0] + fence_margin_m,
            sw[1] + fence_margin_m,
            ne[0] - fence_margin_m,
            ne[1] - fence_margin_m,
        ];
        let inside_by = |p: [f64; 2], inset: f64| {
            p[0] > fence[0] + inset
                && p[0] < fence[2] - inset
                && p[1] > fence[1] + inset
                && p[1] < fence[3] - inset
        };
        let inside = |p: [f64; 2]| inside_by(p, 0.0);
        let mut candidates = Vec::new();
        let mut lkps = Vec::new();
        let push_line = |f: FindFeature, line: &[LatLon], c: &mut Vec<(FindFeature, [f64; 2])>| {
            for p in line.iter().step_by(2) {
                let xy = world.to_xy(*p);
                if inside(xy) {
                    c.push((f, xy));
                }
            }
        };
        for feat in &world.map().features {
            match feat {
                MapFeature::Trail { line, .. } => {
                    push_line(FindFeature::Linear, line, &mut candidates)
                }
                MapFeature::Road { line, .. } => {
                    push_line(FindFeature::Road, line, &mut candidates)
                }
                MapFeature::Waterway { line, .. } => {
                    push_line(FindFeature::Drainage, line, &mut candidates)
                }
                MapFeature::Structure {
                    location, category, ..
                } => {
                    let xy = world.to_xy(*location);
                    if inside(xy) {
                        candidates.push((FindFeature::Structure, xy));
                        if matches!(
                            category,
                            StructureCategory::Parking | StructureCategory::Trailhead
                        ) && inside_by(xy, HOME_INSET_M)
                        {
                            lkps.push(xy);
                        }
                    }
                }
                _ => {}
            }
        }
        for shore in world.map().shorelines() {
            push_line(FindFeature::Water, &shore, &mut candidates);
        }
        // Area features on a grid of about 150 × 150 samples.
        let step = ((fence[2] - fence[0]).max(fence[3] - fence[1]) / 150.0).max(25.0);
        let mut y = fence[1];
        while y < fence[3] {
            let mut x = fence[0];
            while x < fence[2] {
                let ll = world.to_latlon([x, y]);
                if !world.in_water_xy([x, y])
                    && let Some((cover, canopy)) = world.cover_at(ll)
                {
                    let f = match cover {
                        Cover::Forest if canopy >= 0.5 => FindFeature::Woods,
                        Cover::Forest => FindFeature::Woodland,
                        Cover::Open | Cover::Sand => FindFeature::Field,
                        Cover::Rock => FindFeature::Rock,
                        Cover::Shrub => FindFeature::Scrub,
                    };
                    candidates.push((f, [x, y]));
                    if f == FindFeature::Scrub {
                        candidates.push((FindFeature::Brush, [x, y]));
                    }
                }
                x += step;
            }
            y += step;
        }
        if lkps.is_empty() {
            let centre = [(fence[0] + fence[2]) / 2.0, (fence[1] + fence[3]) / 2.0];
            match world.nearest_trail_xy(centre) {
                Some((_, p)) if inside_by(p, HOME_INSET_M) => lkps.push(p),
                _ => lkps.push(centre),
            }
        }
        MissionGenerator {
            world,
            kb,
            candidates,
            lkps,
            fence,
        }
    }

    fn inside(&self, p: [f64; 2]) -> bool {
        p[0] > self.fence[0] && p[0] < self.fence[2] && p[1] > self.fence[1] && p[1] < self.fence[3]
    }

    /// One mission for `profile` from `seed`.
    pub fn generate(
        &self,
        profile: &Profile,
        cfg: &GeneratorConfig,
        seed: u64,
    ) -> Result<GeneratedMission, GenError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let map = self.world.map();
        let age = Some(profile.age_min.midpoint(profile.age_max));
        let ring = profile
            .distance_ring(map.eco_region, map.terrain, age)
            .ok_or_else(|| GenError::NoRing(profile.id.clone()))?;
        let lkp = *self
            .lkps
            .get(rng.random_range(0..self.lkps.len().max(1)))
            .ok_or(GenError::NoLkp)?;

        // Distance from the ISRID rings, limited by what the person can walk and the fence.
        let p75 = ring.p75_km.unwrap_or((ring.p50_km + ring.p95_km) / 2.0);
        let knots = [
            (0.0, 0.0),
            (0.25, ring.p25_km),
            (0.5, ring.p50_km),
            (0.75, p75),
            (0.95, ring.p95_km),
            (1.0, 1.25 * ring.p95_km),
        ];
        let speed = walking_speed_m_s(profile.mobility);
        let reach = speed * cfg.minutes_since_lkp * 60.0 * 0.8;
        let fence_reach = (lkp[0] - self.fence[0])
            .max(self.fence[2] - lkp[0])
            .max(lkp[1] - self.fence[1])
            .max(self.fence[3] - lkp[1]);
        let mut d = 0.0;
        for _ in 0..20 {
            d = inverse_cdf(&knots, rng.random::<f64>()) * 1000.0;
            if d <= reach.min(fence_reach) {
                break;
            }
        }
        d = d.min(reach).min(fence_reach);

        // Find feature and a destination of that type near the distance.
        let total: f64 = profile
            .find_locations
            .shares
            .iter()
            .map(|s| s.percent)
            .sum();
        let mut pick = rng.random::<f64>() * total;
        let mut feature = FindFeature::Woods;
        for s in &profile.find_locations.shares {
            feature = s.feature;
            if pick < s.percent {
                break;
            }
            pick -= s.percent;
        }
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let near: Vec<[f64; 2]> = self
            .candidates
            .iter()
            .filter(|(f, p)| *f == feature && (dist(*p, lkp) - d).abs() <= 0.1 * d + 30.0)
            .map(|c| c.1)
            .collect();
        let (dest, matched) = if near.is_empty() {
            let mut p = lkp;
            for _ in 0..50 {
                let a = rng.random::<f64>() * std::f64::consts::TAU;
                p = [lkp[0] + d * a.cos(), lkp[1] + d * a.sin()];
                if self.inside(p) && !self.world.in_water_xy(p) {
                    break;
                }
            }
            (p, false)
        } else {
            (near[rng.random_range(0..near.len())], true)
        };

        // Path: waypoints pulled to trails, nudged by the elevation tendency, out of lakes.
        let trail_pull = profile.attraction.trails.value();
        let n_wp = 6;
        let mut path = vec![lkp];
        let (dx, dy) = (dest[0] - lkp[0], dest[1] - lkp[1]);
        let len = dx.hypot(dy).max(1.0);
        let perp = [-dy / len, dx / len];
        for k in 1..n_wp {
            let t = k as f64 / n_wp as f64;
            let side = (rng.random::<f64>() - 0.5) * 0.3 * len * (1.0 - (2.0 * t - 1.0).abs());
            let mut p = [
                lkp[0] + dx * t + perp[0] * side,
                lkp[1] + dy * t + perp[1] * side,
            ];
            let probe = 0.1 * len;
            let (za, zb) = (
                self.world.elevation_at(
                    self.world
                        .to_latlon([p[0] + perp[0] * probe, p[1] + perp[1] * probe]),
                ),
                self.world.elevation_at(
                    self.world
                        .to_latlon([p[0] - perp[0] * probe, p[1] - perp[1] * probe]),
                ),
            );
            let toward_a = match profile.elevation_tendency {
                ElevationTendency::Downhill => Some(za < zb),
                ElevationTendency::Uphill => Some(za > zb),
                _ => None,
            };
            if let Some(a) = toward_a {
                let s = if a { 0.5 } else { -0.5 } * probe;
                p = [p[0] + perp[0] * s, p[1] + perp[1] * s];
            }
            if rng.random::<f64>() < trail_pull
                && let Some((td, tp)) = self.world.nearest_trail_xy(p)
                && td < 0.25 * len + 50.0
            {
                p = tp;
            }
            if self.world.in_water_xy(p)
                && let Some((_, sp)) = self.world.nearest_shore_xy(p)
            {
                p = sp;
            }
            if self.inside(p) {
                path.push(p);
            }
        }
        path.push(dest);

        // Walk it for the elapsed time.
        let budget = speed * cfg.minutes_since_lkp * 60.0;
        let mut traj = vec![(0.0, lkp)];
        let mut walked = 0.0;
        for w in path.windows(2) {
            let seg = dist(w[0], w[1]);
            if walked + seg >= budget {
                let f = ((budget - walked) / seg.max(1e-9)).clamp(0.0, 1.0);
                let p = [
                    w[0][0] + (w[1][0] - w[0][0]) * f,
                    w[0][1] + (w[1][1] - w[0][1]) * f,
                ];
                walked = budget;
                traj.push((walked, p));
                break;
            }
            walked += seg;
            traj.push((walked, w[1]));
        }
        let walked_total = walked;
        let final_xy = traj.last().map(|t| t.1).unwrap_or(lkp);

        // Clues.
        let person_age = profile.age_class;
        let library = self.kb.clues();
        let relevant_pool: Vec<_> = library
            .iter()
            .filter(|c| {
                c.kind != ClueKind::Person
                    && c.owner_age.is_some_and(|a| owner_matches(a, person_age))
                    && c.condition != Condition::Old
            })
            .collect();
        let irrelevant_pool: Vec<_> = library
            .iter()
            .filter(|c| {
                c.kind != ClueKind::Person
                    && (c.owner_age.is_some_and(|a| !owner_matches(a, person_age))
                        || c.condition == Condition::Old)
            })
            .collect();
        let mut clues = Vec::new();
        let n_rel = rng
            .random_range(cfg.relevant_clues.0..=cfg.relevant_clues.1)
            .min(relevant_pool.len());
        for i in sample_indices(&mut rng, relevant_pool.len(), n_rel) {
            let at = point_along(&traj, walked_total * rng.random_range(0.1..0.95));
            let jitter = [
                at[0] + rng.random_range(-8.0..8.0),
                at[1] + rng.random_range(-8.0..8.0),
            ];
            clues.push(self.clue(relevant_pool[i].id.clone(), jitter, true));
        }
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for (_, p) in &traj {
            lo = [lo[0].min(p[0]), lo[1].min(p[1])];
            hi = [hi[0].max(p[0]), hi[1].max(p[1])];
        }
        let n_irr = rng
            .random_range(cfg.irrelevant_clues.0..=cfg.irrelevant_clues.1)
            .min(irrelevant_pool.len());
        for i in sample_indices(&mut rng, irrelevant_pool.len(), n_irr) {
            let mut p = lkp;
            for _ in 0..20 {
                p = [
                    rng.random_range(lo[0] - 200.0..hi[0] + 200.0),
                    rng.random_range(lo[1] - 200.0..hi[1] + 200.0),
                ];
                if self.inside(p) {
                    break;
                }
            }
            clues.push(self.clue(irrelevant_pool[i].id.clone(), p, false));
        }

        let person = library
            .iter()
            .filter(|c| c.kind == ClueKind::Person)
            .max_by_key(|c| c.owner_age == Some(person_age))
            .ok_or(GenError::NoPerson)?;
        let person_description = (person.owner_age != Some(person_age)).then(|| {
            format!(
                "A person ({}) at ground level, {}.",
                age_word(person_age),
                if walked_total < budget {
                    "stationary"
                } else {
                    "moving slowly"
                }
            )
        });
        let ll = |p: [f64; 2]| self.world.to_latlon(p);
        let fence = [
            [self.fence[0], self.fence[1]],
            [self.fence[2], self.fence[1]],
            [self.fence[2], self.fence[3]],
            [self.fence[0], self.fence[3]],
        ]
        .map(ll)
        .to_vec();
        let conditions = [
            WeatherCondition::Clear,
            WeatherCondition::Cloudy,
            WeatherCondition::Clear,
            WeatherCondition::Rain,
        ];
        let mission =
            MissionId::new(format!("gen-{seed}")).map_err(|e| GenError::Id(e.to_string()))?;
        let scenario = ScenarioFile {
            id: format!(
                "gen_{}_{}_{seed}",
                map.name
                    .split_whitespace()
                    .next()
                    .unwrap_or("map")
                    .to_lowercase(),
                profile.id
            ),
            title: format!("Generated: {} on {}", profile.name, map.name),
            map: map.file.clone(),
            kb_scenario: None,
            source: "cairn_sim::world::generator (paper Sec. 5 method)".into(),
            briefing: BriefingSpec {
                mission,
                profile: profile.id.clone(),
                age_years: age.map(|a| a.min(99)),
                description: format!(
                    "{}; last seen {:.0} minutes ago at the trailhead.",
                    profile.name, cfg.minutes_since_lkp
                ),
                lkp: ll(lkp),
                minutes_since_lkp: cfg.minutes_since_lkp,
                weather: Weather {
                    condition: conditions[rng.random_range(0..conditions.len())],
                    temperature_c: rng.random_range(5.0..25.0),
                    wind_speed_m_s: rng.random_range(0.0..8.0),
                    wind_from_deg: rng.random_range(0.0..360.0),
                },
                daylight: Daylight::Day,
                drones: cfg.drones,
                home: ll([lkp[0] + 15.0, lkp[1] + 15.0]),
                geofence: fence,
            },
            truth: GroundTruth {
                person_clue: person.id.clone(),
                person_description,
                final_location: ll(final_xy),
                trajectory: traj
                    .iter()
                    .map(|(s, p)| {
                        let q = ll(*p);
                        TrajectoryPoint {
                            t_min: s / speed / 60.0,
                            lat: q.lat,
                            lon: q.lon,
                        }
                    })
                    .collect(),
                clues,
            },
        };
        Ok(GeneratedMission {
            scenario,
            ring_distance_m: d,
            find_feature: feature,
            feature_matched: matched,
        })
    }

    fn clue(&self, id: String, p: [f64; 2], relevant: bool) -> ClueTruth {
        let q = self.world.to_latlon(p);
        ClueTruth {
            clue: id,
            lat: q.lat,
            lon: q.lon,
            relevant,
            c_cv: None,
            extra_occlusion: None,
            note: None,
        }
    }
}

/// Whether a belonging of an `owner`-aged person could be the subject's: their own class, and
/// adult-looking items for teenagers and the elderly (the library has no elderly-only items).
fn owner_matches(owner: AgeClass, subject: AgeClass) -> bool {
    owner == subject
        || (owner == AgeClass::Adult && matches!(subject, AgeClass::Teen | AgeClass::Elderly))
}

fn age_word(a: AgeClass) -> &'static str {
    match a {
        AgeClass::Child => "a child",
        AgeClass::Teen => "a teenager",
        AgeClass::Adult => "an adult",
        AgeClass::Elderly => "an elderly adult",
    }
}

/// Inverse of a piecewise-linear CDF given as (probability, value) knots.
pub fn inverse_cdf(knots: &[(f64, f64)], u: f64) -> f64 {
    for w in knots.windows(2) {
        let ((p0, v0), (p1, v1)) = (w[0], w[1]);
        if u <= p1 {
            return v0 + (v1 - v0) * (u - p0) / (p1 - p0).max(1e-12);
        }
    }
    knots.last().map(|k| k.1).unwrap_or(0.0)
}

fn sample_indices(rng: &mut ChaCha8Rng, n: usize, k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..n).collect();
    for i in 0..k.min(n) {
        let j = rng.random_range(i..n);
        idx.swap(i, j);
    }
    idx.truncate(k.min(n));
    idx
}

fn point_along(traj: &[(f64, [f64; 2])], s: f64) -> [f64; 2] {
    for w in traj.windows(2) {
        let ((s0, a), (s1, b)) = (w[0], w[1]);
        if s <= s1 {
            let f = ((s - s0) / (s1 - s0).max(1e-9)).clamp(0.0, 1.0);
            return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f];
        }
    }
    traj.last().map(|t| t.1).unwrap_or([0.0, 0.0])
}
