//! The Global Planner's strategy tasks over the committed maps, and its allocation.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_gcs::planner::{
    GlobalPlanner, PlannerConfig, PlannerInput, QueueState, RingDistances, SearchMap,
    sweep_spacing_m,
};
use cairn_proto::{
    ApprovalId, Daylight, DroneId, GeoPoint, GeoPolygon, LatLon, MissionBriefing, MissionId,
    MissionTime, Strategy, StrategyDistribution, Subject, TaskAssignment, TaskKind, TaskState,
    TaskStatus, Weather, WeatherCondition,
};
use geo::{Contains, Distance, Euclidean};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

fn kb() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base/scenarios")
}

fn ll(v: &toml::Value) -> LatLon {
    LatLon::new(v["lat"].as_float().unwrap(), v["lon"].as_float().unwrap())
}

/// The lost-girl briefing, read from the committed mission file (the GCS never sees its
/// `[truth]` section; this test only reads `[briefing]`).
fn lost_girl() -> (SearchMap, MissionBriefing) {
    let text = std::fs::read_to_string(kb().join("missions/lost_girl_bear_lake.toml")).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let b = &v["briefing"];
    let map = SearchMap::load(kb().join("maps/rocky_lake.geojson")).unwrap();
    let lkp = ll(&b["lkp"]);
    let home = ll(&b["home"]);
    let z = map.elevation_at(lkp).unwrap();
    let briefing = MissionBriefing {
        mission: MissionId::new("lost-girl").unwrap(),
        subject: Subject {
            profile: "child_4_6".into(),
            age_years: Some(5),
            description: "girl".into(),
        },
        lkp: GeoPoint::new(lkp.lat, lkp.lon, z, 0.0),
        minutes_since_lkp: 60.0,
        weather: Weather {
            condition: WeatherCondition::Clear,
            temperature_c: 16.0,
            wind_speed_m_s: 3.0,
            wind_from_deg: 250.0,
        },
        daylight: Daylight::Day,
        map_ref: "rocky_lake.geojson".into(),
        home: GeoPoint::new(home.lat, home.lon, z, 0.0),
        drones: (1..=7)
            .map(|i| DroneId::new(format!("uav-{i}")).unwrap())
            .collect(),
        geofence: Some(GeoPolygon::new(
            b["geofence"].as_array().unwrap().iter().map(ll).collect(),
        )),
    };
    (map, briefing)
}

/// child_4_6, temperate mountainous (knowledge_base/profiles/children.toml).
const CHILD_RINGS: RingDistances = RingDistances {
    p25_m: 161.0,
    p50_m: 805.0,
    p75_m: 1448.0,
    p95_m: 3701.0,
};

fn planner() -> (GlobalPlanner, MissionBriefing) {
    let (map, b) = lost_girl();
    (
        GlobalPlanner::new(map, &b, CHILD_RINGS, PlannerConfig::default()).unwrap(),
        b,
    )
}

fn drain(p: &mut GlobalPlanner) -> Vec<TaskAssignment> {
    std::iter::from_fn(|| p.poll_assignment()).collect()
}

fn status(a: &TaskAssignment, state: TaskState) -> PlannerInput {
    PlannerInput::TaskStatus(TaskStatus {
        task: a.task.clone(),
        drone: a.drone.clone(),
        state,
        progress: 1.0,
        area_covered_m2: 0.0,
        distance_flown_m: 0.0,
    })
}

fn belief(trail: f64, shelter: f64, water: f64, contour: f64, region: f64) -> StrategyDistribution {
    StrategyDistribution::from_array([trail, shelter, water, contour, region])
}

fn inside(fence: &geo::Polygon<f64>, p: LatLon) -> bool {
    // Clipped geometry lies on the boundary; allow ~1 m.
    fence.contains(&p.to_geo()) || Euclidean.distance(&p.to_geo(), fence.exterior()) < 1e-5
}

#[test]
fn every_strategy_gets_tasks_inside_the_geofence() {
    let (p, b) = planner();
    let fence = b.geofence.as_ref().unwrap().to_geo();
    for s in Strategy::ALL {
        let tasks = p.strategy_tasks(s);
        assert!(!tasks.is_empty(), "{s}: no tasks");
        for k in &tasks {
            let pts: Vec<LatLon> = match k {
                TaskKind::FollowLine { line, .. } => line.clone(),
                TaskKind::AreaSweep { area, .. } => area.exterior.clone(),
                TaskKind::Orbit {
                    center, radius_m, ..
                } => (0..8)
                    .map(|i| center.destination(i as f64 * 45.0, *radius_m))
                    .collect(),
                other => panic!("{s}: unexpected {other:?}"),
            };
            for q in pts {
                assert!(inside(&fence, q), "{s}: {q:?} outside the geofence");
                // Every point keeps the planner's inset (15 m) from the fence, so the onboard
                // envelope's 10 m fence margin never refuses a task.
                for bearing in [0.0, 90.0, 180.0, 270.0] {
                    let near = q.destination(bearing, 14.0);
                    assert!(
                        fence.contains(&near.to_geo()),
                        "{s}: {q:?} is within 14 m of the geofence"
                    );
                }
            }
        }
    }
    // Waterways includes the shoreline, the streams and a sweep of the lake.
    let w = p.strategy_tasks(Strategy::Waterways);
    assert!(w.iter().any(|k| matches!(k, TaskKind::AreaSweep { .. })));
    assert!(
        w.iter()
            .filter(|k| matches!(k, TaskKind::FollowLine { .. }))
            .count()
            >= 4
    );
    // Shelter orbits the eight structures on the map.
    assert_eq!(p.strategy_tasks(Strategy::Shelter).len(), 8);
}

#[test]
fn sweep_spacing_follows_koopman_and_the_camera_footprint() {
    let cfg = PlannerConfig::default();
    let w = cfg.footprint_width_m() * cfg.sweep_width_factor;
    let s = cfg.spacing_m();
    // POD = 1 - exp(-W/S) for a lawnmower of spacing S.
    assert!(((1.0 - (-w / s).exp()) - cfg.target_pod).abs() < 1e-9);
    assert!(sweep_spacing_m(w, 0.95) < sweep_spacing_m(w, 0.6));
    let higher = PlannerConfig {
        altitude_rel_m: 80.0,
        ..cfg.clone()
    };
    assert!(higher.spacing_m() > cfg.spacing_m());
    let (p, _) = planner();
    for k in p.strategy_tasks(Strategy::Region) {
        let TaskKind::AreaSweep {
            pattern: cairn_proto::SweepPattern::Lawnmower { spacing_m, .. },
            ..
        } = k
        else {
            panic!("region tasks are lawnmower sweeps")
        };
        assert!((spacing_m - s).abs() < 1e-9);
    }
}

#[test]
fn region_cells_follow_the_rings_and_the_nearest_go_first() {
    let (mut p, b) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
        MissionTime::ZERO,
    );
    let a = drain(&mut p);
    assert_eq!(a.len(), 7);
    // The first cells assigned are in the two inner rings (within the 50 % distance).
    for t in &a {
        let TaskKind::AreaSweep { area, .. } = &t.kind else {
            panic!()
        };
        let nearest = area
            .exterior
            .iter()
            .map(|v| v.distance_m(&b.lkp.latlon()))
            .fold(f64::MAX, f64::min);
        assert!(
            nearest < CHILD_RINGS.p50_m + 50.0,
            "{}: {nearest} m",
            t.rationale
        );
        assert_eq!(t.strategy, Some(Strategy::Region));
    }
}

#[test]
fn trail_tasks_start_at_the_lkp_and_go_both_ways() {
    let (mut p, b) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(1.0, 0.0, 0.0, 0.0, 0.0)),
        MissionTime::ZERO,
    );
    let a = drain(&mut p);
    assert_eq!(a.len(), 7);
    let near: Vec<&TaskAssignment> = a
        .iter()
        .filter(|t| match &t.kind {
            TaskKind::FollowLine { line, .. } => line[0].distance_m(&b.lkp.latlon()) < 300.0,
            _ => false,
        })
        .collect();
    assert!(
        near.len() >= 4,
        "{} of 7 trail tasks start near the LKP",
        near.len()
    );
    // Some go downhill from the LKP, as the planner prefers.
    assert!(
        a.iter().any(|t| t.rationale.contains("downhill")),
        "{:?}",
        a.iter().map(|t| &t.rationale).collect::<Vec<_>>()
    );
}

#[test]
fn contour_tasks_stay_near_the_lkp_elevation() {
    let (map, b) = lost_girl();
    let cfg = PlannerConfig::default();
    let p = GlobalPlanner::new(map.clone(), &b, CHILD_RINGS, cfg.clone()).unwrap();
    let z0 = b.lkp.alt_amsl_m;
    for k in p.strategy_tasks(Strategy::Contour) {
        let TaskKind::FollowLine { line, .. } = k else {
            panic!()
        };
        let z = map.elevation_at(line[line.len() / 2]).unwrap();
        assert!(
            (z - z0).abs() < cfg.contour_band_m + 5.0,
            "contour at {z} m, LKP {z0} m"
        );
    }
}

#[test]
fn every_drone_is_assigned_in_proportion_to_the_belief() {
    let (mut p, _) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.1, 0.05, 0.2, 0.05, 0.6)),
        MissionTime::ZERO,
    );
    let a = drain(&mut p);
    let drones: BTreeSet<_> = a.iter().map(|t| t.drone.clone()).collect();
    assert_eq!(drones.len(), 7, "every drone gets a task");
    let mut per: BTreeMap<Strategy, usize> = BTreeMap::new();
    for t in &a {
        *per.entry(t.strategy.unwrap()).or_default() += 1;
    }
    // 7 × (0.6, 0.2, 0.1, ...) by largest remainder: 4 region, 2 waterways, 1 trail.
    assert_eq!(per.get(&Strategy::Region), Some(&4));
    assert_eq!(per.get(&Strategy::Waterways), Some(&2));
    assert_eq!(per.get(&Strategy::Trail), Some(&1));

    // The red hat: belief moves to Waterways (paper Sec. 5); drones move over.
    p.handle(
        PlannerInput::BeliefChanged(belief(0.05, 0.05, 0.6, 0.05, 0.25)),
        MissionTime::from_millis(600_000),
    );
    let moved = drain(&mut p);
    assert!(
        !moved.is_empty()
            && moved
                .iter()
                .all(|t| t.preempt && t.strategy == Some(Strategy::Waterways))
    );
    let cancelled: Vec<_> = std::iter::from_fn(|| p.poll_cancellation()).collect();
    assert_eq!(cancelled.len(), moved.len());
    let on_water = (1..=7)
        .filter(|i| {
            let d = DroneId::new(format!("uav-{i}")).unwrap();
            let cur = p.current_task(&d).cloned();
            a.iter()
                .chain(moved.iter())
                .rev()
                .find(|t| Some(&t.task) == cur.as_ref())
                .and_then(|t| t.strategy)
                == Some(Strategy::Waterways)
        })
        .count();
    assert_eq!(on_water, 4, "7 × 0.6 → 4 drones on Waterways");
}

#[test]
fn a_lost_drones_task_is_reassigned() {
    let (mut p, _) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
        MissionTime::ZERO,
    );
    let a = drain(&mut p);
    let lost = a
        .iter()
        .find(|t| t.drone.as_str() == "uav-3")
        .unwrap()
        .clone();
    p.handle(
        PlannerInput::DroneOffline(lost.drone.clone()),
        MissionTime::from_millis(60_000),
    );
    let c = p
        .poll_cancellation()
        .expect("cancellation for the lost drone");
    assert_eq!(
        (c.task.clone(), c.drone.clone()),
        (lost.task.clone(), lost.drone.clone())
    );
    assert!(p.queue().iter().any(|q| q.task == lost.task));
    // The next drone that finishes takes over the lost task.
    let done = a.iter().find(|t| t.drone.as_str() == "uav-1").unwrap();
    p.handle(
        status(done, TaskState::Completed),
        MissionTime::from_millis(120_000),
    );
    let next = drain(&mut p);
    assert_eq!(next.len(), 1);
    assert_eq!(next[0].task, lost.task);
    assert_eq!(next[0].drone.as_str(), "uav-1");
    // The lost drone gets nothing more.
    for t in a.iter().filter(|t| t.drone.as_str() != "uav-3") {
        p.handle(
            status(t, TaskState::Completed),
            MissionTime::from_millis(200_000),
        );
    }
    assert!(drain(&mut p).iter().all(|t| t.drone.as_str() != "uav-3"));
}

#[test]
fn coverage_reaches_one_when_a_strategys_tasks_all_complete() {
    let (mut p, _) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 1.0, 0.0, 0.0, 0.0)),
        MissionTime::ZERO,
    );
    let n = p.strategy_tasks(Strategy::Shelter).len();
    let mut done = 0;
    let mut t = 0;
    while let Some(a) = p.poll_assignment() {
        assert_eq!(a.strategy, Some(Strategy::Shelter));
        let before = p.coverage().per_strategy.shelter;
        t += 60_000;
        p.handle(
            status(&a, TaskState::Completed),
            MissionTime::from_millis(t),
        );
        done += 1;
        assert!(p.coverage().per_strategy.shelter > before);
    }
    assert_eq!(done, n);
    let c = p.coverage();
    assert!((c.per_strategy.shelter - 1.0).abs() < 1e-9, "{c:?}");
    assert!((c.pod.shelter - PlannerConfig::default().target_pod).abs() < 1e-9);
    assert_eq!(c.per_strategy.region, 0.0);
    assert!(c.area_m2.region > 1e6);
}

#[test]
fn human_pending_tasks_wait_for_the_operator() {
    let (mut p, b) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.1, 0.05, 0.2, 0.05, 0.6)),
        MissionTime::ZERO,
    );
    let first = drain(&mut p);
    let lake_sweep = TaskAssignment {
        task: cairn_proto::TaskId::new("t900").unwrap(),
        drone: DroneId::new("uav-5").unwrap(),
        kind: TaskKind::Orbit {
            center: b.lkp.latlon().destination(270.0, 300.0),
            radius_m: 20.0,
            altitude_rel_m: 30.0,
            turns: 1.0,
        },
        priority: 5,
        strategy: Some(Strategy::Waterways),
        rationale: "inspect the red object".into(),
        preempt: true,
    };
    let approval = ApprovalId::new("a1").unwrap();
    p.handle(
        PlannerInput::PendingApproval {
            approval: approval.clone(),
            tasks: vec![lake_sweep.clone()],
        },
        MissionTime::from_millis(1000),
    );
    assert!(drain(&mut p).is_empty());
    assert!(p.queue().iter().any(
        |q| q.task == lake_sweep.task && q.state == QueueState::AwaitingHuman(approval.clone())
    ));
    p.handle(
        PlannerInput::ApprovalResolved {
            approval,
            approved: true,
        },
        MissionTime::from_millis(2000),
    );
    let a = drain(&mut p);
    assert_eq!(a.len(), 1);
    assert_eq!(
        (a[0].task.clone(), a[0].drone.as_str(), a[0].preempt),
        (lake_sweep.task.clone(), "uav-5", true)
    );
    // uav-5's strategy task went back to the queue.
    let old = first.iter().find(|t| t.drone.as_str() == "uav-5").unwrap();
    assert_eq!(p.poll_cancellation().unwrap().task, old.task);
}

#[test]
fn a_low_battery_drone_is_sent_home() {
    let (mut p, b) = planner();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
        MissionTime::ZERO,
    );
    let a = drain(&mut p);
    let t = a.iter().find(|t| t.drone.as_str() == "uav-2").unwrap();
    p.handle(
        PlannerInput::DroneTelemetry {
            drone: t.drone.clone(),
            position: b.home,
            battery_pct: 27.0,
        },
        MissionTime::from_millis(1000),
    );
    p.handle(
        status(t, TaskState::Completed),
        MissionTime::from_millis(2000),
    );
    let next = drain(&mut p);
    assert_eq!(next.len(), 1);
    assert_eq!(next[0].kind, TaskKind::ReturnHome);
    assert_eq!(next[0].drone.as_str(), "uav-2");
}

#[test]
fn all_committed_maps_plan_and_broken_maps_name_the_feature() {
    for name in ["rocky_lake", "quarry_ponds", "wooded_hills"] {
        let map = SearchMap::load(kb().join(format!("maps/{name}.geojson"))).unwrap();
        let (_, mut b) = lost_girl();
        // Put the LKP at the map's first structure, the fence round the map.
        let s = map.structures[0].location;
        b.lkp = GeoPoint::new(s.lat, s.lon, map.elevation_at(s).unwrap(), 0.0);
        b.home = b.lkp;
        let e = map.elevation.as_ref().unwrap();
        let m = 0.001;
        b.geofence = Some(GeoPolygon::new(vec![
            LatLon::new(e.south + m, e.west + m),
            LatLon::new(e.south + m, e.east - m),
            LatLon::new(e.north - m, e.east - m),
            LatLon::new(e.north - m, e.west + m),
        ]));
        let mut p = GlobalPlanner::new(map, &b, CHILD_RINGS, PlannerConfig::default()).unwrap();
        for s in Strategy::ALL {
            assert!(!p.strategy_tasks(s).is_empty(), "{name}: {s}");
        }
        p.handle(
            PlannerInput::BeliefChanged(StrategyDistribution::uniform()),
            MissionTime::ZERO,
        );
        assert_eq!(drain(&mut p).len(), 7, "{name}");
    }
    let text = std::fs::read_to_string(kb().join("maps/quarry_ponds.geojson")).unwrap();
    let bad = text.replacen("\"elevation_m\":", "\"elevation\":", 1);
    let Err(err) = SearchMap::parse("quarry_ponds.geojson", &bad) else {
        panic!("broken map accepted")
    };
    assert_eq!(err.field, "properties.elevation_m");
    assert!(
        err.to_string().contains("quarry_ponds.geojson: features["),
        "{err}"
    );
}

/// Issue 19: on a shore map the Region rings leave open water out (a person on foot is not
/// out in the bay); the cells along the shore still reach it.
#[test]
fn region_cells_leave_open_water_out() {
    use geo::{Area, BooleanOps};
    // 4 km square at 45 N; the sea covers the east half, the LKP is 150 m inland.
    let (w, s, e, n) = (
        7.0,
        45.0,
        7.0 + 4000.0 / 78_700.0,
        45.0 + 4000.0 / 111_100.0,
    );
    let mid = (w + e) / 2.0;
    let text = serde_json::json!({
        "type": "FeatureCollection", "name": "shore", "source": "test",
        "eco_region": "temperate", "terrain": "flat",
        "features": [
            {"type": "Feature", "properties": {"kind": "landcover", "cover": "open", "canopy": 0.0},
             "geometry": {"type": "Polygon", "coordinates": [[[w, s], [mid, s], [mid, n], [w, n], [w, s]]]}},
            {"type": "Feature", "properties": {"kind": "lake", "name": "bay"},
             "geometry": {"type": "Polygon", "coordinates": [[[mid, s], [e, s], [e, n], [mid, n], [mid, s]]]}}
        ]
    })
    .to_string();
    let data = cairn_kb::MapData::parse("shore.geojson", &text).unwrap();
    let map = SearchMap::from_map(&data);
    let (_, mut b) = lost_girl();
    let lkp = LatLon::new((s + n) / 2.0, mid - 150.0 / 78_700.0);
    b.lkp = GeoPoint::new(lkp.lat, lkp.lon, 0.0, 0.0);
    b.home = b.lkp;
    b.geofence = Some(GeoPolygon::new(vec![
        LatLon::new(s + 0.001, w + 0.001),
        LatLon::new(s + 0.001, e - 0.001),
        LatLon::new(n - 0.001, e - 0.001),
        LatLon::new(n - 0.001, w + 0.001),
    ]));
    let rings = RingDistances {
        p25_m: 300.0,
        p50_m: 700.0,
        p75_m: 1200.0,
        p95_m: 1800.0,
    };
    let mut p = GlobalPlanner::new(map, &b, rings, PlannerConfig::default()).unwrap();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
        MissionTime::ZERO,
    );
    let sea = geo::Polygon::new(
        geo::LineString::from(vec![(mid, s), (e, s), (e, n), (mid, n), (mid, s)]),
        vec![],
    );
    let a = drain(&mut p);
    assert!(!a.is_empty());
    let (mut total, mut wet) = (0.0, 0.0);
    for t in &a {
        let TaskKind::AreaSweep { area, .. } = &t.kind else {
            panic!("{t:?}")
        };
        let g = area.to_geo();
        total += g.unsigned_area();
        wet += g.intersection(&sea).unsigned_area();
    }
    assert!(
        wet < 0.02 * total,
        "{:.1} % of the swept area is open water",
        100.0 * wet / total
    );
}

/// Issue 19: a village of buildings is orbited as groups, not one overlapping orbit per
/// building; a lone hut keeps its own orbit.
#[test]
fn close_structures_are_orbited_as_one_group() {
    let (w, s) = (7.0, 45.0);
    let (e, n) = (w + 3000.0 / 78_700.0, s + 3000.0 / 111_100.0);
    let (cx, cy) = ((w + e) / 2.0, (s + n) / 2.0);
    let mut features = vec![serde_json::json!({
        "type": "Feature", "properties": {"kind": "landcover", "cover": "open", "canopy": 0.0},
        "geometry": {"type": "Polygon", "coordinates": [[[w, s], [e, s], [e, n], [w, n], [w, s]]]}
    })];
    // Twelve houses within 20 m of a point 300 m east of the centre, and a hut 500 m west.
    for k in 0..12 {
        let a = k as f64 * 0.52;
        let (x, y) = (
            cx + (300.0 + 20.0 * a.cos()) / 78_700.0,
            cy + 20.0 * a.sin() / 111_100.0,
        );
        features.push(serde_json::json!({"type": "Feature",
            "properties": {"kind": "structure", "category": "building", "name": format!("house {k}")},
            "geometry": {"type": "Point", "coordinates": [x, y]}}));
    }
    features.push(serde_json::json!({"type": "Feature",
        "properties": {"kind": "shelter", "category": "cabin", "name": "hut"},
        "geometry": {"type": "Point", "coordinates": [cx - 500.0 / 78_700.0, cy]}}));
    let text = serde_json::json!({"type": "FeatureCollection", "name": "village", "source": "test",
        "eco_region": "temperate", "terrain": "flat", "features": features})
    .to_string();
    let map = SearchMap::from_map(&cairn_kb::MapData::parse("village.geojson", &text).unwrap());
    let (_, mut b) = lost_girl();
    b.lkp = GeoPoint::new(cy, cx, 0.0, 0.0);
    b.home = b.lkp;
    b.geofence = Some(GeoPolygon::new(vec![
        LatLon::new(s + 0.002, w + 0.002),
        LatLon::new(s + 0.002, e - 0.002),
        LatLon::new(n - 0.002, e - 0.002),
        LatLon::new(n - 0.002, w + 0.002),
    ]));
    let rings = RingDistances {
        p25_m: 300.0,
        p50_m: 700.0,
        p75_m: 1000.0,
        p95_m: 1300.0,
    };
    let mut p = GlobalPlanner::new(map, &b, rings, PlannerConfig::default()).unwrap();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 1.0, 0.0, 0.0, 0.0)),
        MissionTime::ZERO,
    );
    let orbits: Vec<(LatLon, f64, String)> = drain(&mut p)
        .into_iter()
        .filter_map(|t| match t.kind {
            TaskKind::Orbit {
                center, radius_m, ..
            } => Some((center, radius_m, t.rationale)),
            _ => None,
        })
        .collect();
    assert_eq!(orbits.len(), 2, "{orbits:?}");
    let village = orbits
        .iter()
        .find(|o| o.2.contains("12 structures"))
        .expect("one orbit round the village");
    assert!(village.1 >= 30.0 && village.1 <= 90.0, "{village:?}");
    assert!(orbits.iter().any(|o| o.2.contains("hut")), "{orbits:?}");
}

/// A relevant clue shows the direction of travel: with one 600 m east of the LKP, more of the
/// first Region cells lie east, beyond or round the clue, and their rationale says why.
#[test]
fn a_relevant_clue_draws_the_search_in_its_direction_of_travel() {
    let east_share = |clue: bool| {
        let (mut p, b) = planner();
        let lkp = b.lkp.latlon();
        if clue {
            p.handle(
                PlannerInput::ClueAt {
                    at: lkp.destination(90.0, 600.0),
                    strength: 1.0,
                    label: "pink hat (uav-1-c3)".into(),
                },
                MissionTime::ZERO,
            );
        }
        p.handle(
            PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
            MissionTime::ZERO,
        );
        let a = drain(&mut p);
        let east = a
            .iter()
            .filter(|t| {
                let TaskKind::AreaSweep { area, .. } = &t.kind else {
                    return false;
                };
                let n = area.exterior.len() as f64;
                let lon = area.exterior.iter().map(|q| q.lon).sum::<f64>() / n;
                lon > lkp.lon
            })
            .count();
        let why = a.iter().any(|t| {
            t.rationale
                .contains("direction of travel shown by pink hat")
        });
        (east as f64 / a.len() as f64, why)
    };
    let (without, why0) = east_share(false);
    let (with, why1) = east_share(true);
    assert!(
        with > without,
        "east share {with:.2} with the clue, {without:.2} without"
    );
    assert!(why1 && !why0);
}

/// Mean bearing (degrees from north, clockwise) of an area task's vertices from the LKP.
fn bearing_of(lkp: LatLon, t: &TaskAssignment) -> Option<f64> {
    let TaskKind::AreaSweep { area, .. } = &t.kind else {
        return None;
    };
    let n = area.exterior.len() as f64;
    let lat = area.exterior.iter().map(|q| q.lat).sum::<f64>() / n;
    let lon = area.exterior.iter().map(|q| q.lon).sum::<f64>() / n;
    let (dn, de) = (lat - lkp.lat, (lon - lkp.lon) * lkp.lat.to_radians().cos());
    Some(de.atan2(dn).to_degrees().rem_euclid(360.0))
}

/// A drone flying a Region cell a new relevant clue made unlikely (off its bearing, or short
/// of it), not yet half done, is taken off it and sent to a cell beyond the clue (preempting),
/// with the reason; a drone already past half of its cell keeps it.
#[test]
fn a_relevant_clue_sends_drones_off_tasks_it_made_unlikely() {
    let (mut p, b) = planner();
    let lkp = b.lkp.latlon();
    p.handle(
        PlannerInput::BeliefChanged(belief(0.0, 0.0, 0.0, 0.0, 1.0)),
        MissionTime::ZERO,
    );
    let first = drain(&mut p);
    // The clue lies opposite the drones' first cells: due south-west of the bulk of them.
    let west = first
        .iter()
        .filter_map(|t| bearing_of(lkp, t))
        .filter(|b| (180.0..360.0).contains(b))
        .count();
    let clue_bearing = if west * 2 > first.len() { 90.0 } else { 270.0 };
    // One drone is past half of its cell; the rest have just started.
    let mut past_half = None;
    for (k, t) in first.iter().enumerate() {
        let progress = if k == 0 { 0.7 } else { 0.1 };
        if k == 0 {
            past_half = Some(t.clone());
        }
        p.handle(
            PlannerInput::TaskStatus(cairn_proto::TaskStatus {
                task: t.task.clone(),
                drone: t.drone.clone(),
                state: TaskState::Active,
                progress,
                area_covered_m2: 0.0,
                distance_flown_m: 0.0,
            }),
            MissionTime::ZERO,
        );
    }
    p.handle(
        PlannerInput::ClueAt {
            at: lkp.destination(clue_bearing, 500.0),
            strength: 1.0,
            label: "red backpack (uav-2:c1)".into(),
        },
        MissionTime::from_secs_f64(60.0),
    );
    let mut taken = Vec::new();
    while let Some(c) = p.poll_cancellation() {
        taken.push(c);
    }
    let moved = drain(&mut p);
    assert!(!taken.is_empty(), "no drone was moved");
    let kept = past_half.unwrap();
    assert!(
        taken.iter().all(|c| c.task != kept.task),
        "the drone past half of its cell was moved: {taken:?}"
    );
    for c in &taken {
        assert!(c.reason.contains("relevant clue"), "{}", c.reason);
    }
    assert_eq!(moved.len(), taken.len());
    for t in &moved {
        assert!(t.preempt, "{t:?}");
        assert!(
            t.rationale
                .contains("direction of travel shown by red backpack")
        );
        let off = (bearing_of(lkp, t).unwrap() - clue_bearing).abs();
        assert!(
            off.min(360.0 - off) < 45.0,
            "sent {off:.0}° off the clue's bearing"
        );
    }
}

/// The same object reported again (another drone, a few metres off) is one clue: the plan is
/// exactly as after the first report, not more certain.
#[test]
fn a_clue_reported_twice_counts_once() {
    let run = |reports: usize| {
        let (mut p, b) = planner();
        let lkp = b.lkp.latlon();
        for k in 0..reports {
            p.handle(
                PlannerInput::ClueAt {
                    at: lkp.destination(90.0, 600.0 + 8.0 * k as f64),
                    strength: 1.0,
                    label: format!("pink hat (uav-{}:c1)", k + 1),
                },
                MissionTime::ZERO,
            );
        }
        p.handle(
            PlannerInput::BeliefChanged(belief(0.2, 0.2, 0.2, 0.2, 0.2)),
            MissionTime::ZERO,
        );
        drain(&mut p)
            .into_iter()
            .map(|t| (t.drone, t.kind))
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(3));
}
