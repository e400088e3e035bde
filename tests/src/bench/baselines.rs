//! The stronger baselines of issue 19 ("a benchmark that generalises"): CAIRN must beat the
//! strongest baseline, not the weakest.
//!
//! - [`ProbMap`] + [`Greedy`] (`prob-greedy`): the probability-map greedy search of SARenv and
//!   IGT4SAR. A grid of square cells (four sweep tracks wide, about 84 m with the default
//!   camera) over the geofence carries the prior probability of area (PoA) of the person's
//!   location; each free drone takes the cell with the highest PoA per second of flight
//!   (transit + sweep), sweeps it as a small lawnmower at the planner's spacing, and the
//!   cell's PoA is then discounted by the sweep's probability of detection (negative
//!   evidence, p ← p (1 − POD)).
//! - [`rings_tasks`] (`rings`): concentric ISRID rings from the LKP, innermost first.
//!
//! # The prior
//! Distance: the ISRID rings of the mission's profile ([`RingDistances`]: 25, 50, 75 and 95 %
//! of finds within p25, p50, p75, p95 of the LKP), read as a piecewise-linear distribution of
//! the straight-line distance with the last 5 % spread out to 1.25 × p95 (the same reading
//! the simulator's mission generator uses). The distance is cut into bands one cell wide; each
//! band gets its share of the mass, spread over the band's whole annulus, so the part of an
//! annulus outside the geofence takes its share with it.
//!
//! Feature: within a band, the mass is split over the profile's find-location shares
//! (`cairn_kb` profiles, `shared/data/find_locations.csv`: Koester's ISRID subject cards, or
//! the SARenv "all" row where a category has no row), and each share is spread over the
//! band's cells in proportion to how much of that feature the cell holds: metres of trail
//! (`linear`), road (`road`), stream (`drainage`) and shoreline (`water`), the number of
//! structures (`structure`), and the fraction of the cell under each land cover (`woods`:
//! forest with canopy ≥ 0.5, `woodland`: sparser forest, `field`: open or sand, `rock`,
//! `scrub` and `brush`: shrub). A share whose feature the band does not have is spread over
//! the band's dry land. Lakes get no mass (nobody is found in the water). Mass beyond the
//! geofence is dropped and the rest renormalised, so the map sums to 1 over the area.

use std::collections::{BTreeMap, VecDeque};
use std::sync::OnceLock;

use cairn_gcs::planner::{PlannerConfig, RingDistances};
use cairn_kb::{Cover, FindFeature, KnowledgeBase, MapFeature, Profile};
use cairn_proto::{DroneId, LatLon, TaskId, TaskKind};
use cairn_sim::world::World;

use super::BenchError;
use super::methods::{Fence, fence_of};
use super::missions::{BenchMap, BenchMission};

/// The find-location features, in the order of [`Cell::content`].
pub const FEATURES: [FindFeature; 11] = [
    FindFeature::Structure,
    FindFeature::Road,
    FindFeature::Linear,
    FindFeature::Drainage,
    FindFeature::Water,
    FindFeature::Field,
    FindFeature::Woods,
    FindFeature::Woodland,
    FindFeature::Rock,
    FindFeature::Scrub,
    FindFeature::Brush,
];

fn fi(f: FindFeature) -> usize {
    FEATURES.iter().position(|g| *g == f).unwrap_or(0)
}

/// A profile of the embedded knowledge base (parsed once per process).
pub fn profile(id: &str) -> Result<Profile, BenchError> {
    static KB: OnceLock<Result<KnowledgeBase, String>> = OnceLock::new();
    let kb = KB
        .get_or_init(|| KnowledgeBase::embedded().map_err(|e| e.to_string()))
        .as_ref()
        .map_err(|e| BenchError::Setup(e.clone()))?;
    kb.profile(id)
        .cloned()
        .ok_or_else(|| BenchError::Setup(format!("no profile {id}")))
}

/// The greedy's cell: four sweep tracks wide (about 84 m with the default camera), so a cell
/// is swept in one short lawnmower at the planner's spacing.
pub fn cell_size_m(cfg: &PlannerConfig) -> f64 {
    TRACKS_PER_CELL as f64 * cfg.spacing_m()
}

const TRACKS_PER_CELL: usize = 4;

/// One cell of the probability map.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Centre, metres East/North of the LKP.
    pub xy: [f64; 2],
    /// Probability of area (the whole map sums to 1 at the start).
    pub p: f64,
    /// How much of each of [`FEATURES`] the cell holds (metres of line, structures, or
    /// fraction of the cell's area).
    pub content: [f64; 11],
    /// Fraction of the cell that is dry land inside the geofence.
    pub land: f64,
    /// Its whole lawnmower keeps the waypoint margin inside the geofence.
    pub sweepable: bool,
}

impl Cell {
    pub fn has(&self, f: FindFeature) -> bool {
        self.content[fi(f)] > 0.0
    }
}

/// The probability map over the geofence.
pub struct ProbMap {
    pub cell_m: f64,
    pub cells: Vec<Cell>,
    fence: Fence,
}

/// The distance CDF of the rings: piecewise linear through the quartiles, 100 % at 1.25 ×
/// p95.
pub fn ring_cdf(r: &RingDistances, d: f64) -> f64 {
    let knots = [
        (0.0, 0.0),
        (r.p25_m, 0.25),
        (r.p50_m, 0.5),
        (r.p75_m, 0.75),
        (r.p95_m, 0.95),
        (1.25 * r.p95_m, 1.0),
    ];
    if d <= 0.0 {
        return 0.0;
    }
    for w in knots.windows(2) {
        let ((d0, f0), (d1, f1)) = (w[0], w[1]);
        if d <= d1 {
            return if d1 > d0 {
                f0 + (f1 - f0) * (d - d0) / (d1 - d0)
            } else {
                f1
            };
        }
    }
    1.0
}

impl ProbMap {
    /// The prior for `m` flown over `map` for `profile` (module docs).
    pub fn prior(
        m: &BenchMission,
        map: &BenchMap,
        profile: &Profile,
        cell_m: f64,
    ) -> Result<ProbMap, BenchError> {
        if !(cell_m.is_finite() && cell_m > 1.0) {
            return Err(BenchError::Config(format!("cell size {cell_m} m")));
        }
        let fence = fence_of(m)?;
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for p in &fence.pts {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if fence.pts.len() < 3 {
            return Err(BenchError::Setup("the geofence has no area".into()));
        }
        let c = cell_m;
        let (i0, j0) = ((lo[0] / c).floor() as i64, (lo[1] / c).floor() as i64);
        let nx = ((hi[0] / c).ceil() as i64 - i0).max(1) as usize;
        let ny = ((hi[1] / c).ceil() as i64 - j0).max(1) as usize;
        let world = World::new(map.data.clone());
        let sub = 4usize;
        let mut cells = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let x0 = (i0 + i as i64) as f64 * c;
                let y0 = (j0 + j as i64) as f64 * c;
                let mut cell = Cell {
                    xy: [x0 + c / 2.0, y0 + c / 2.0],
                    p: 0.0,
                    content: [0.0; 11],
                    land: 0.0,
                    sweepable: false,
                };
                let w = 1.0 / (sub * sub) as f64;
                for a in 0..sub {
                    for b in 0..sub {
                        let q = [
                            x0 + (a as f64 + 0.5) * c / sub as f64,
                            y0 + (b as f64 + 0.5) * c / sub as f64,
                        ];
                        if !fence.within(q, 0.0) {
                            continue;
                        }
                        let ll = fence.ll(q);
                        if world.in_water(ll) {
                            continue;
                        }
                        cell.land += w;
                        let covers: &[FindFeature] = match world.cover_at(ll) {
                            Some((Cover::Forest, canopy)) if canopy >= 0.5 => &[FindFeature::Woods],
                            Some((Cover::Forest, _)) => &[FindFeature::Woodland],
                            Some((Cover::Open | Cover::Sand, _)) => &[FindFeature::Field],
                            Some((Cover::Rock, _)) => &[FindFeature::Rock],
                            Some((Cover::Shrub, _)) => &[FindFeature::Scrub, FindFeature::Brush],
                            None => &[],
                        };
                        for f in covers {
                            cell.content[fi(*f)] += w;
                        }
                    }
                }
                cells.push(cell);
            }
        }
        let index = |p: [f64; 2]| -> Option<usize> {
            let i = (p[0] / c).floor() as i64 - i0;
            let j = (p[1] / c).floor() as i64 - j0;
            (i >= 0 && j >= 0 && (i as usize) < nx && (j as usize) < ny)
                .then(|| j as usize * nx + i as usize)
        };
        // Lines: metres of each line feature per cell, sampled every 5 m.
        let add_line = |f: FindFeature, line: &[LatLon], cells: &mut Vec<Cell>| {
            let pts: Vec<[f64; 2]> = line.iter().map(|p| fence.xy(*p)).collect();
            for w in pts.windows(2) {
                let len = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
                let n = (len / 5.0).ceil().max(1.0) as usize;
                for k in 0..n {
                    let t = (k as f64 + 0.5) / n as f64;
                    let q = [
                        w[0][0] + t * (w[1][0] - w[0][0]),
                        w[0][1] + t * (w[1][1] - w[0][1]),
                    ];
                    if fence.within(q, 0.0)
                        && let Some(ix) = index(q)
                    {
                        cells[ix].content[fi(f)] += len / n as f64;
                    }
                }
            }
        };
        for feat in &map.data.features {
            match feat {
                MapFeature::Trail { line, .. } => add_line(FindFeature::Linear, line, &mut cells),
                MapFeature::Road { line, .. } => add_line(FindFeature::Road, line, &mut cells),
                MapFeature::Waterway { line, .. } => {
                    add_line(FindFeature::Drainage, line, &mut cells)
                }
                _ => {}
            }
        }
        for shore in map.data.shorelines() {
            add_line(FindFeature::Water, &shore, &mut cells);
        }
        for feat in &map.data.features {
            if let MapFeature::Structure { location, .. } = feat {
                let q = fence.xy(*location);
                if fence.within(q, 0.0)
                    && let Some(ix) = index(q)
                {
                    cells[ix].content[fi(FindFeature::Structure)] += 1.0;
                }
            }
        }
        // The profile's find-location shares, normalised.
        let mut share = [0.0; 11];
        for s in &profile.find_locations.shares {
            share[fi(s.feature)] += s.percent.max(0.0);
        }
        let total: f64 = share.iter().sum();
        // Bands of distance one cell wide.
        let mut bands: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        let mut in_fence: BTreeMap<usize, usize> = BTreeMap::new();
        for (k, cell) in cells.iter().enumerate() {
            let b = (cell.xy[0].hypot(cell.xy[1]) / c).floor() as usize;
            if fence.within(cell.xy, 0.0) {
                *in_fence.entry(b).or_default() += 1;
            }
            if cell.land > 0.0 || cell.content.iter().any(|v| *v > 0.0) {
                bands.entry(b).or_default().push(k);
            }
        }
        for (b, ks) in &bands {
            let (r0, r1) = (*b as f64 * c, (*b as f64 + 1.0) * c);
            // The band's mass, less the part of its annulus outside the geofence.
            let inside = in_fence.get(b).copied().unwrap_or(0) as f64 * c * c
                / (std::f64::consts::PI * (r1 * r1 - r0 * r0));
            let mass = (ring_cdf(&m.rings, r1) - ring_cdf(&m.rings, r0)) * inside.clamp(0.0, 1.0);
            if mass <= 0.0 {
                continue;
            }
            let land: f64 = ks.iter().map(|k| cells[*k].land).sum();
            if total <= 0.0 {
                spread(&mut cells, ks, mass, |c| c.land, land);
                continue;
            }
            for (f, sh) in share.iter().enumerate() {
                if *sh <= 0.0 {
                    continue;
                }
                let m_f = mass * sh / total;
                let sum: f64 = ks.iter().map(|k| cells[*k].content[f]).sum();
                if sum > 0.0 {
                    spread(&mut cells, ks, m_f, |c| c.content[f], sum);
                } else {
                    spread(&mut cells, ks, m_f, |c| c.land, land);
                }
            }
        }
        let sum: f64 = cells.iter().map(|c| c.p).sum();
        if sum <= 0.0 {
            return Err(BenchError::Setup(
                "the rings put no probability inside the geofence".into(),
            ));
        }
        let spacing = c / TRACKS_PER_CELL as f64;
        for cell in &mut cells {
            cell.p /= sum;
            cell.sweepable = sweep_path(cell.xy, c, spacing, cell.xy)
                .iter()
                .all(|p| fence.ok(*p));
        }
        Ok(ProbMap {
            cell_m: c,
            cells,
            fence,
        })
    }

    /// The cell holding `xy`, if any.
    pub fn cell_at(&self, xy: [f64; 2]) -> Option<usize> {
        self.cells.iter().position(|c| {
            (xy[0] - c.xy[0]).abs() <= self.cell_m / 2.0
                && (xy[1] - c.xy[1]).abs() <= self.cell_m / 2.0
        })
    }

    pub fn total(&self) -> f64 {
        self.cells.iter().map(|c| c.p).sum()
    }
}

/// Adds `mass` to the cells `ks` in proportion to `weight` (which sums to `sum` over them).
fn spread(cells: &mut [Cell], ks: &[usize], mass: f64, weight: impl Fn(&Cell) -> f64, sum: f64) {
    if sum <= 0.0 {
        return;
    }
    for k in ks {
        let w = weight(&cells[*k]);
        cells[*k].p += mass * w / sum;
    }
}

/// The lawnmower over the square cell at `centre` (side `side`): north-south tracks
/// `spacing` apart, started at the corner nearest `from`.
fn sweep_path(centre: [f64; 2], side: f64, spacing: f64, from: [f64; 2]) -> Vec<[f64; 2]> {
    let n = (side / spacing).round().max(1.0) as usize;
    let h = side / 2.0;
    let mut xs: Vec<f64> = (0..n)
        .map(|k| centre[0] - h + (k as f64 + 0.5) * side / n as f64)
        .collect();
    if from[0] > centre[0] {
        xs.reverse();
    }
    let mut up = from[1] <= centre[1];
    let mut pts = Vec::with_capacity(2 * n);
    for x in xs {
        let (a, b) = if up {
            (centre[1] - h, centre[1] + h)
        } else {
            (centre[1] + h, centre[1] - h)
        };
        pts.push([x, a]);
        pts.push([x, b]);
        up = !up;
    }
    pts
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn path_len(p: &[[f64; 2]]) -> f64 {
    p.windows(2).map(|w| dist(w[0], w[1])).sum()
}

#[derive(Debug, Clone)]
struct DroneState {
    /// Where the drone is (or will be when its task ends), metres from the LKP.
    pos: [f64; 2],
    /// The latest telemetry position.
    fix: Option<[f64; 2]>,
    battery_pct: f64,
    /// The task it flies and the cell it sweeps (`None`: the way home).
    current: Option<(TaskId, Option<usize>)>,
    /// A cell chosen for the task about to be assigned.
    chosen: Option<(usize, [f64; 2])>,
    end: [f64; 2],
    failures: u32,
    home_sent: bool,
}

/// The greedy ground station's plan.
pub struct Greedy {
    pub map: ProbMap,
    /// Cells some drone is sweeping now.
    claimed: Vec<bool>,
    drones: BTreeMap<DroneId, DroneState>,
    home: [f64; 2],
    pod: f64,
    speed_m_s: f64,
    altitude_rel_m: f64,
    spacing_m: f64,
    /// Battery percent per second of flight.
    drain_pct_s: f64,
    /// Battery percent to land with (the planner's reserve and 5 % margin).
    reserve_pct: f64,
}

/// Seconds added to each cell for turns and acceleration.
const TASK_OVERHEAD_S: f64 = 10.0;

impl Greedy {
    pub fn new(m: &BenchMission, map: ProbMap, cfg: &PlannerConfig) -> Result<Greedy, BenchError> {
        let home = map.fence.xy(m.ctx.briefing.home.latlon());
        let drones = m
            .ctx
            .briefing
            .drones
            .iter()
            .map(|d| {
                (
                    d.clone(),
                    DroneState {
                        pos: home,
                        fix: None,
                        battery_pct: 100.0,
                        current: None,
                        chosen: None,
                        end: home,
                        failures: 0,
                        home_sent: false,
                    },
                )
            })
            .collect();
        Ok(Greedy {
            claimed: vec![false; map.cells.len()],
            drones,
            home,
            // One lawnmower at the planner's spacing reaches its target POD (Koopman).
            pod: cfg.target_pod,
            speed_m_s: cfg.speed_m_s,
            altitude_rel_m: cfg.altitude_rel_m,
            spacing_m: map.cell_m / TRACKS_PER_CELL as f64,
            drain_pct_s: 100.0 / (cfg.endurance_min * 60.0),
            reserve_pct: cfg.battery_reserve_pct + 5.0,
            map,
        })
    }

    /// The probability of detection a sweep of one cell is credited with.
    pub fn pod(&self) -> f64 {
        self.pod
    }

    /// The next task for a free `drone`: the best cell it can still fly with the way home,
    /// else the way home once; `None` while it is busy or after it was sent home.
    pub fn next(&mut self, drone: &DroneId) -> Option<TaskKind> {
        let s = self.drones.get(drone)?;
        if s.home_sent || s.current.is_some() {
            return None;
        }
        let (pos, battery, failures) = (s.pos, s.battery_pct, s.failures);
        let budget_s = (battery - self.reserve_pct) / self.drain_pct_s;
        let mut best: Option<(f64, usize, Vec<[f64; 2]>)> = None;
        if failures < 3 {
            for (k, c) in self.map.cells.iter().enumerate() {
                if !c.sweepable || self.claimed[k] || c.p <= 0.0 {
                    continue;
                }
                let path = sweep_path(c.xy, self.map.cell_m, self.spacing_m, pos);
                let (Some(first), Some(last)) = (path.first(), path.last()) else {
                    continue;
                };
                let t = (dist(pos, *first) + path_len(&path)) / self.speed_m_s + TASK_OVERHEAD_S;
                if t + dist(*last, self.home) / self.speed_m_s > budget_s {
                    continue;
                }
                let score = c.p / t;
                if best.as_ref().is_none_or(|(b, ..)| score > *b) {
                    best = Some((score, k, path));
                }
            }
        }
        let s = self.drones.get_mut(drone)?;
        let Some((_, k, path)) = best else {
            s.home_sent = true;
            s.chosen = None;
            return Some(TaskKind::ReturnHome);
        };
        self.claimed[k] = true;
        s.chosen = Some((k, path.last().copied().unwrap_or(pos)));
        Some(
            self.map
                .fence
                .path(&path, self.altitude_rel_m, self.speed_m_s),
        )
    }

    /// The task just sent to `drone` for what [`Greedy::next`] chose.
    pub fn assigned(&mut self, drone: &DroneId, task: TaskId) {
        if let Some(s) = self.drones.get_mut(drone) {
            let chosen = s.chosen.take();
            s.end = chosen.map_or(self.home, |c| c.1);
            s.current = Some((task, chosen.map(|c| c.0)));
        }
    }

    /// A drone back in the air on a fresh battery (the crew swapped it at home): it starts
    /// from home again and may be sent out.
    pub fn relaunched(&mut self, drone: &DroneId) {
        let home = self.home;
        if let Some(s) = self.drones.get_mut(drone) {
            s.home_sent = false;
            s.failures = 0;
            s.pos = home;
            s.end = home;
        }
    }

    /// `drone`'s `task` ended (completed or not). True when it was a cell's sweep, so the
    /// drone is free for the next.
    pub fn finished(&mut self, drone: &DroneId, task: &TaskId, completed: bool) -> bool {
        let Some(s) = self.drones.get_mut(drone) else {
            return false;
        };
        if s.current.as_ref().is_none_or(|(t, _)| t != task) {
            return false;
        }
        let Some((_, cell)) = s.current.take() else {
            return false;
        };
        let Some(k) = cell else {
            return false; // the way home
        };
        self.claimed[k] = false;
        if completed {
            let p = &mut self.map.cells[k].p;
            *p *= 1.0 - self.pod;
            s.pos = s.end;
            s.failures = 0;
        } else {
            s.failures += 1;
            if let Some(f) = s.fix {
                s.pos = f;
            }
        }
        true
    }

    pub fn telemetry(&mut self, drone: &DroneId, at: LatLon, battery_pct: f64) {
        let xy = self.map.fence.xy(at);
        if let Some(s) = self.drones.get_mut(drone) {
            s.fix = Some(xy);
            s.battery_pct = battery_pct;
        }
    }
}

/// Concentric rings from the LKP: the 25 % disc first, then the 25-50, 50-75 and 75-95 %
/// annuli. Drone `k` of `N` takes the sector from `k/N` to `(k+1)/N` of a turn and flies it
/// as arcs the planner's spacing apart, outward, alternating direction; one waypoint task
/// per ring, cut at one battery's flight (as the grid and spiral are), waypoints outside the
/// geofence dropped (it is convex, so the legs between kept waypoints stay inside).
pub fn rings_tasks(
    m: &BenchMission,
    cfg: &PlannerConfig,
) -> Result<BTreeMap<DroneId, VecDeque<TaskKind>>, BenchError> {
    let fence = fence_of(m)?;
    let drones = &m.ctx.briefing.drones;
    let n = drones.len().max(1) as f64;
    let s = cfg.spacing_m();
    let r = &m.rings;
    let edges = [0.0, r.p25_m, r.p50_m, r.p75_m, r.p95_m];
    let max_len = cfg.endurance_min * 60.0 * cfg.speed_m_s;
    let tau = std::f64::consts::TAU;
    let mut out = BTreeMap::new();
    for (k, d) in drones.iter().enumerate() {
        let (a0, a1) = (k as f64 / n * tau, (k as f64 + 1.0) / n * tau);
        let mut q = VecDeque::new();
        let mut len = 0.0;
        let mut last: Option<[f64; 2]> = None;
        let mut forward = true;
        let mut j = 0usize;
        let mut done = false;
        for ring in 0..4 {
            let hi = edges[ring + 1];
            let mut pts: Vec<[f64; 2]> = Vec::new();
            while !done {
                let rad = s / 2.0 + j as f64 * s;
                if rad >= hi {
                    break;
                }
                j += 1;
                // Waypoints about 25 m apart along the arc.
                let steps = (rad * (a1 - a0) / 25.0).ceil().max(1.0) as usize;
                for i in 0..=steps {
                    let t = i as f64 / steps as f64;
                    let a = if forward {
                        a0 + t * (a1 - a0)
                    } else {
                        a1 - t * (a1 - a0)
                    };
                    let p = [rad * a.cos(), rad * a.sin()];
                    if let Some(l) = last {
                        len += dist(l, p);
                    }
                    last = Some(p);
                    if fence.ok(p) {
                        pts.push(p);
                    }
                }
                forward = !forward;
                if len > max_len {
                    done = true;
                }
            }
            if !pts.is_empty() {
                q.push_back(fence.path(&pts, cfg.altitude_rel_m, cfg.speed_m_s));
            }
            if done {
                break;
            }
        }
        out.insert(d.clone(), q);
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::bench::methods::Method;
    use crate::bench::{self, BenchConfig, missions};
    use cairn_proto::Level;

    fn setup(n: usize) -> (Vec<BenchMap>, Vec<BenchMission>) {
        let kb = KnowledgeBase::embedded().unwrap();
        let maps = missions::load_maps().unwrap();
        let cfg = BenchConfig::default();
        let list = missions::generate(&maps, &kb, n, 1, &cfg.generator()).unwrap();
        (maps, list)
    }

    fn prior(maps: &[BenchMap], m: &BenchMission) -> ProbMap {
        let p = profile(&m.profile).unwrap();
        ProbMap::prior(m, &maps[m.map], &p, cell_size_m(&PlannerConfig::default())).unwrap()
    }

    #[test]
    fn the_ring_cdf_passes_through_the_quartiles() {
        let r = RingDistances {
            p25_m: 100.0,
            p50_m: 300.0,
            p75_m: 600.0,
            p95_m: 1000.0,
        };
        assert_eq!(ring_cdf(&r, 0.0), 0.0);
        assert!((ring_cdf(&r, 100.0) - 0.25).abs() < 1e-12);
        assert!((ring_cdf(&r, 200.0) - 0.375).abs() < 1e-12);
        assert!((ring_cdf(&r, 1000.0) - 0.95).abs() < 1e-12);
        assert_eq!(ring_cdf(&r, 2000.0), 1.0);
    }

    #[test]
    fn the_prior_sums_to_one_and_is_highest_near_the_lkp_along_trails() {
        let (maps, list) = setup(33);
        let mut trail_bound = 0;
        for m in &list {
            let pm = prior(&maps, m);
            assert!(
                (pm.total() - 1.0).abs() < 1e-9,
                "{}: {}",
                m.profile,
                pm.total()
            );
            assert!(pm.cells.iter().all(|c| c.p >= 0.0 && c.p.is_finite()));
            // Nobody is in a lake: a cell with no dry land and no feature has no mass.
            assert!(
                pm.cells
                    .iter()
                    .filter(|c| c.land == 0.0 && c.content.iter().all(|v| *v == 0.0))
                    .all(|c| c.p == 0.0)
            );
            let p = profile(&m.profile).unwrap();
            if p.attraction.trails != Level::High
                || p.find_percent(FindFeature::Linear).unwrap_or(0.0) <= 0.0
            {
                continue;
            }
            trail_bound += 1;
            // The best cell is near the LKP and on a trail.
            let best = pm.cells.iter().max_by(|a, b| a.p.total_cmp(&b.p)).unwrap();
            let d = best.xy[0].hypot(best.xy[1]);
            assert!(
                d <= m.rings.p25_m.max(2.0 * pm.cell_m),
                "{}: best cell {d:.0} m from the LKP (p25 {:.0} m)",
                m.profile,
                m.rings.p25_m
            );
            // Within the 50 % ring, trail cells carry more than the others on average.
            let near: Vec<&Cell> = pm
                .cells
                .iter()
                .filter(|c| c.xy[0].hypot(c.xy[1]) <= m.rings.p50_m && c.land > 0.5)
                .collect();
            let mean = |f: &dyn Fn(&&Cell) -> bool| {
                let v: Vec<f64> = near.iter().filter(|c| f(c)).map(|c| c.p).collect();
                v.iter().sum::<f64>() / v.len().max(1) as f64
            };
            let on = mean(&|c| c.has(FindFeature::Linear));
            let off = mean(&|c| {
                !c.has(FindFeature::Linear)
                    && !c.has(FindFeature::Road)
                    && !c.has(FindFeature::Structure)
            });
            assert!(
                on > 2.0 * off,
                "{}: trail {on:.2e} vs other {off:.2e}",
                m.profile
            );
        }
        assert!(trail_bound > 0, "no trail-bound profile among the missions");
    }

    /// The middle of a cell sweep's first track (inside the cell, off its edges).
    fn centre_of_first_track(g: &Greedy, w: &[cairn_proto::GeoPoint]) -> [f64; 2] {
        let (a, b) = (g.map.fence.xy(w[0].latlon()), g.map.fence.xy(w[1].latlon()));
        [(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]
    }

    #[test]
    fn a_swept_cell_is_discounted_by_the_pod() {
        let (maps, list) = setup(1);
        let m = &list[0];
        let mut g = Greedy::new(m, prior(&maps, m), &PlannerConfig::default()).unwrap();
        let d = m.ctx.briefing.drones[0].clone();
        let TaskKind::WaypointPath { waypoints, .. } = g.next(&d).unwrap() else {
            panic!("a sweep first");
        };
        let mid = centre_of_first_track(&g, &waypoints);
        let k = g.map.cell_at(mid).unwrap();
        let before = g.map.cells[k].p;
        assert!(before > 0.0);
        // The drone is busy until its task ends.
        let id = TaskId::from_counter(1);
        g.assigned(&d, id.clone());
        assert!(g.next(&d).is_none());
        assert!(
            !g.finished(&d, &TaskId::from_counter(2), true),
            "not its task"
        );
        assert_eq!(g.map.cells[k].p, before);
        assert!(g.finished(&d, &id, true));
        let after = g.map.cells[k].p;
        assert!(
            (after - before * (1.0 - g.pod())).abs() < 1e-15,
            "{before} → {after}"
        );
        // The next cell is another one.
        let TaskKind::WaypointPath { waypoints, .. } = g.next(&d).unwrap() else {
            panic!("another sweep");
        };
        let mid = centre_of_first_track(&g, &waypoints);
        assert_ne!(g.map.cell_at(mid), Some(k));
        // A drone whose battery is at the reserve goes home.
        let e = m.ctx.briefing.drones[1].clone();
        g.telemetry(&e, m.ctx.briefing.home.latlon(), 28.0);
        assert_eq!(g.next(&e), Some(TaskKind::ReturnHome));
        assert_eq!(g.next(&e), None);
    }

    #[test]
    fn the_rings_start_inside_the_25_percent_ring() {
        let (_, list) = setup(6);
        let cfg = PlannerConfig::default();
        for m in &list {
            let tasks = rings_tasks(m, &cfg).unwrap();
            let fence = fence_of(m).unwrap();
            assert_eq!(tasks.len(), m.ctx.briefing.drones.len());
            for q in tasks.values() {
                let Some(TaskKind::WaypointPath { waypoints, .. }) = q.front() else {
                    panic!("{}: every drone gets a first ring", m.profile);
                };
                for w in waypoints {
                    let p = fence.xy(w.latlon());
                    assert!(
                        p[0].hypot(p[1]) < m.rings.p25_m + 1.0,
                        "{}: {:.0} m, p25 {:.0} m",
                        m.profile,
                        p[0].hypot(p[1]),
                        m.rings.p25_m
                    );
                }
            }
        }
    }

    #[test]
    fn the_new_methods_fly_a_short_mission_safely() {
        let cfg = BenchConfig {
            missions: 2,
            seed: 3,
            drones: 3,
            time_limit_min: 6.0,
            methods: vec![
                Method::ProbGreedy,
                Method::Rings,
                Method::CairnNoClues,
                Method::CairnNoNegative,
            ],
            ..BenchConfig::default()
        };
        let run = bench::run(&cfg, |_, _| {}).unwrap();
        assert_eq!(run.results.len(), 8);
        for r in &run.results {
            assert_eq!(r.safety_violations, 0, "{r:?}");
            assert!(r.sim_s <= cfg.time_limit_min * 60.0 + 1.0, "{r:?}");
            assert!(r.distance_km > 0.5, "the drones search: {r:?}");
            if r.found {
                assert!(r.person_first_seen_s.unwrap() <= r.time_to_find_s.unwrap());
            }
        }
    }

    #[test]
    fn every_method_parses_by_name_and_an_unknown_one_lists_them_all() {
        for m in Method::ALL {
            assert_eq!(m.name().parse::<Method>(), Ok(m));
            assert!(!m.describe().is_empty());
        }
        let e = "greedy".parse::<Method>().unwrap_err().to_string();
        for m in Method::ALL {
            assert!(e.contains(m.name()), "{e}");
        }
    }
}
