//! The scenario generator: deterministic per seed, people placed by the ISRID rings, clues
//! along and around the path.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_kb::KnowledgeBase;
use cairn_sim::world::{GeneratorConfig, MapData, MissionGenerator, World};
use std::path::PathBuf;

fn kb_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base")
}

/// A flat 30 km square of forest with one trail and a trailhead: large enough that no drawn
/// distance is cut by the fence.
fn big_flat_map() -> MapData {
    let (lat0, lon0) = (40.0, -105.0);
    let (dlat, dlon) = (0.135, 0.176);
    let sq = |k: f64| {
        serde_json::json!([[
            [lon0 - k * dlon, lat0 - k * dlat],
            [lon0 + k * dlon, lat0 - k * dlat],
            [lon0 + k * dlon, lat0 + k * dlat],
            [lon0 - k * dlon, lat0 + k * dlat],
            [lon0 - k * dlon, lat0 - k * dlat]
        ]])
    };
    let trail: Vec<[f64; 2]> = (0..200)
        .map(|i| {
            [
                lon0 - 0.1 + i as f64 * 0.001,
                lat0 + 0.0002 * (i as f64 / 7.0).sin(),
            ]
        })
        .collect();
    let fc = serde_json::json!({
        "type": "FeatureCollection", "name": "flat test", "source": "test", "eco_region": "temperate", "terrain": "mountainous",
        "features": [
            {"type": "Feature", "properties": {"kind": "landcover", "cover": "forest", "canopy": 0.6}, "geometry": {"type": "Polygon", "coordinates": sq(1.0)}},
            {"type": "Feature", "properties": {"kind": "trail", "name": "t"}, "geometry": {"type": "LineString", "coordinates": trail}},
            {"type": "Feature", "properties": {"kind": "structure", "category": "trailhead", "name": "th"}, "geometry": {"type": "Point", "coordinates": [lon0, lat0]}},
            {"type": "Feature", "properties": {"kind": "elevation_grid", "rows": 2, "cols": 2, "elevations_m": [2500.0, 2500.0, 2500.0, 2500.0]}, "geometry": {"type": "Polygon", "coordinates": sq(1.0)}}
        ]
    });
    MapData::parse("flat.geojson", &fc.to_string()).unwrap()
}

#[test]
fn same_seed_same_mission_and_different_seeds_differ() {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let map = MapData::load(kb_dir().join("scenarios/maps/rocky_lake.geojson")).unwrap();
    let world = World::new(map.clone());
    let g = MissionGenerator::new(&world, &kb, 100.0);
    let child = kb.profile("child_4_6").unwrap();
    let cfg = GeneratorConfig::default();
    let a = g.generate(child, &cfg, 42).unwrap();
    assert_eq!(a, g.generate(child, &cfg, 42).unwrap());
    assert_ne!(
        a.scenario.truth,
        g.generate(child, &cfg, 43).unwrap().scenario.truth
    );
    // Every generated mission validates like a committed scenario, for every profile.
    for p in kb.profiles() {
        for seed in 0..5 {
            let m = g.generate(p, &cfg, seed).unwrap();
            m.scenario
                .validate("generated", &map, &kb)
                .unwrap_or_else(|e| panic!("{} seed {seed}: {e}", p.id));
            let t = &m.scenario.truth;
            let rel = t.clues.iter().filter(|c| c.relevant).count();
            let irr = t.clues.len() - rel;
            assert!(
                (2..=5).contains(&rel) && (2..=5).contains(&irr),
                "{}: {rel} relevant, {irr} irrelevant",
                p.id
            );
            assert!(
                !world.in_water(t.final_location),
                "{} seed {seed} ends in a lake",
                p.id
            );
            // The walk fits the elapsed time at the profile's speed.
            let speed = cairn_sim::world::generator::walking_speed_m_s(p.mobility);
            let walked: f64 = t
                .trajectory
                .windows(2)
                .map(|w| w[0].latlon().distance_m(&w[1].latlon()))
                .sum();
            assert!(
                walked <= speed * 3600.0 * 1.01 + 1.0,
                "{}: walked {walked} m",
                p.id
            );
            // Relevant clues lie on the path (within 15 m).
            for c in t.clues.iter().filter(|c| c.relevant) {
                let on_path = t.trajectory.windows(2).any(|w| {
                    let (a, b) = (world.to_xy(w[0].latlon()), world.to_xy(w[1].latlon()));
                    let q = world.to_xy(c.latlon());
                    seg_dist(a, b, q) < 15.0
                });
                assert!(on_path, "{}: relevant {} off the path", p.id, c.clue);
            }
        }
    }
}

fn seg_dist(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy).max(1e-12))
        .clamp(0.0, 1.0);
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

#[test]
fn final_distances_follow_the_isrid_rings() {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let world = World::new(big_flat_map());
    let g = MissionGenerator::new(&world, &kb, 100.0);
    let cfg = GeneratorConfig {
        minutes_since_lkp: 48.0 * 60.0,
        ..GeneratorConfig::default()
    };
    for id in ["child_4_6", "hiker"] {
        let p = kb.profile(id).unwrap();
        let ring = p
            .distance_ring(
                cairn_kb::EcoRegion::Temperate,
                cairn_kb::Terrain::Mountainous,
                Some(p.age_min.midpoint(p.age_max)),
            )
            .unwrap();
        let n = 400;
        let d: Vec<f64> = (0..n)
            .map(|seed| {
                let m = g.generate(p, &cfg, seed).unwrap();
                m.scenario
                    .truth
                    .final_location
                    .distance_m(&m.scenario.briefing.lkp)
                    / 1000.0
            })
            .collect();
        let frac = |km: f64| d.iter().filter(|&&x| x <= km).count() as f64 / n as f64;
        for (q, km) in [(0.25, ring.p25_km), (0.5, ring.p50_km), (0.95, ring.p95_km)] {
            let f = frac(km);
            assert!(
                (f - q).abs() < 0.08,
                "{id}: {f:.3} of people within the p{} ring ({km} km)",
                (q * 100.0) as u32
            );
        }
    }
}
