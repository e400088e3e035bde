//! Procedural maps (issue 19): round trip through the map reader, determinism, variety,
//! the documented statistics, the trail network's shape, map invariants, and missions on
//! every kind for every knowledge-base profile. `-- --nocapture` prints the statistics.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use std::collections::BTreeMap;

use cairn_kb::{EcoRegion, KnowledgeBase, Terrain};
use cairn_proto::LatLon;
use cairn_sim::world::procedural::{MapKind, MapStats, generate, to_geojson};
use cairn_sim::world::{GeneratorConfig, MapData, MapFeature, MissionGenerator, World};

const CENTER: LatLon = LatLon::new(44.27, -71.3);
const SEEDS: u64 = 20;

fn map(kind: MapKind, seed: u64) -> MapData {
    generate(kind, seed, CENTER, 3.0)
}

fn lines(m: &MapData, kind: &str) -> Vec<Vec<LatLon>> {
    m.features
        .iter()
        .filter(|f| f.kind() == kind)
        .filter_map(|f| match f {
            MapFeature::Trail { line, .. }
            | MapFeature::Road { line, .. }
            | MapFeature::Waterway { line, .. }
            | MapFeature::Shoreline { line, .. } => Some(line.clone()),
            _ => None,
        })
        .collect()
}

#[test]
fn kinds_parse_and_print_their_names() {
    for k in MapKind::ALL {
        assert_eq!(k.to_string().parse::<MapKind>().unwrap(), k);
    }
    assert_eq!(
        "park-shore".parse::<MapKind>().unwrap(),
        MapKind::UrbanParkShore
    );
    assert_eq!(
        "moon".parse::<MapKind>().unwrap_err().to_string(),
        "unknown map kind `moon`: expected mountain-forest, farmland-water or park-shore"
    );
}

#[test]
fn each_kind_round_trips_through_the_map_reader() {
    for kind in MapKind::ALL {
        for seed in [0, 1, 7] {
            let m = map(kind, seed);
            let text = to_geojson(&m);
            let back = MapData::parse(&m.file, &text).unwrap_or_else(|e| panic!("{kind}: {e}"));
            assert_eq!(back, m, "{kind} seed {seed}");
            assert_eq!(to_geojson(&back), text);
            let (eco, terrain) = match kind {
                MapKind::MountainForest => (EcoRegion::Temperate, Terrain::Mountainous),
                MapKind::FarmlandWater => (EcoRegion::Temperate, Terrain::Flat),
                MapKind::UrbanParkShore => (EcoRegion::Urban, Terrain::Flat),
            };
            assert_eq!((back.eco_region, back.terrain), (eco, terrain));
            for k in ["trail", "road", "waterway", "lake", "landcover"] {
                assert!(back.count(k) > 0, "{kind} seed {seed} has no {k}");
            }
            assert!(back.count("structure") + back.count("shelter") > 0);
            if kind == MapKind::UrbanParkShore {
                assert!(back.count("shoreline") > 0, "the sea has a shoreline");
            }
            // The whole file loads through the file reader too.
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join(&m.file);
            std::fs::write(&path, &text).unwrap();
            assert_eq!(MapData::load(&path).unwrap(), m);
        }
    }
}

#[test]
fn same_seed_same_bytes_and_seeds_change_the_layout() {
    for kind in MapKind::ALL {
        assert_eq!(to_geojson(&map(kind, 7)), to_geojson(&map(kind, 7)));
        assert_ne!(to_geojson(&map(kind, 7)), to_geojson(&map(kind, 8)));
        // Not jitter on a template: the trails of one seed are mostly far from another's.
        let maps: Vec<MapData> = (0..6).map(|s| map(kind, s)).collect();
        let worlds: Vec<World> = maps.iter().map(|m| World::new(m.clone())).collect();
        for (a, map_a) in maps.iter().enumerate() {
            for (b, world_b) in worlds.iter().enumerate() {
                if a == b {
                    continue;
                }
                let pts: Vec<LatLon> = lines(map_a, "trail")
                    .into_iter()
                    .flatten()
                    .step_by(7)
                    .collect();
                let close = pts
                    .iter()
                    .filter(|p| world_b.distance_to_trail_m(**p).is_some_and(|d| d < 15.0))
                    .count();
                let share = close as f64 / pts.len() as f64;
                // Park footways are dense (every point is within ~60 m of one), so any two
                // networks share more there by chance.
                let limit = if kind == MapKind::UrbanParkShore {
                    0.5
                } else {
                    0.35
                };
                assert!(
                    share < limit,
                    "{kind}: {:.0} % of seed {a}'s trail points lie on seed {b}'s trails",
                    100.0 * share
                );
            }
        }
        // The car parks (the generated missions' LKPs) move around too.
        let lots: Vec<LatLon> = maps
            .iter()
            .map(|m| {
                m.features
                    .iter()
                    .find_map(|f| match f {
                        MapFeature::Structure {
                            category: cairn_sim::world::StructureCategory::Parking,
                            location,
                            ..
                        } => Some(*location),
                        _ => None,
                    })
                    .unwrap()
            })
            .collect();
        for i in 0..lots.len() {
            for j in i + 1..lots.len() {
                assert!(
                    lots[i].distance_m(&lots[j]) > 50.0,
                    "{kind}: seeds {i} and {j} put the first car park at the same place"
                );
            }
        }
    }
}

struct Summary {
    values: BTreeMap<&'static str, Vec<f64>>,
}

impl Summary {
    fn add(&mut self, k: &'static str, v: f64) {
        self.values.entry(k).or_default().push(v);
    }
}

#[test]
fn statistics_fall_in_the_documented_ranges() {
    println!(
        "statistics over {SEEDS} seeds, 3 km maps: metric min / mean / max (documented range)"
    );
    for kind in MapKind::ALL {
        let r = kind.ranges();
        let mut sum = Summary {
            values: BTreeMap::new(),
        };
        for seed in 0..SEEDS {
            let m = map(kind, seed);
            let s = MapStats::of(&m);
            let per_km2 = (s.structures as f64) / s.area_km2;
            let checks = [
                ("trail km/km²", s.trail_km_per_km2, r.trail_km_per_km2),
                ("mean way m", s.mean_way_m, r.mean_way_m),
                ("stream km/km²", s.stream_km_per_km2, r.stream_km_per_km2),
                ("water share", s.water_share, r.water_share),
                ("structures/km²", per_km2, r.structures_per_km2),
                ("relief m", s.relief_m, r.relief_m),
            ];
            for (name, v, (lo, hi)) in checks {
                assert!(
                    (lo..=hi).contains(&v),
                    "{kind} seed {seed}: {name} {v:.3} outside {lo}..{hi}"
                );
                sum.add(name, v);
            }
            assert!(
                s.largest_component_share >= 0.8,
                "{kind} seed {seed}: the largest trail component holds only {:.0} %",
                100.0 * s.largest_component_share
            );
            sum.add("largest component", s.largest_component_share);
            sum.add("trail km", s.trail_km);
            sum.add("trail ways", s.trails as f64);
            sum.add("junctions", s.junctions as f64);
            sum.add("dead ends", s.dead_ends as f64);
            sum.add("lakes", s.lakes as f64);
            sum.add("structures", s.structures as f64);
            sum.add("shelters", s.shelters as f64);
            sum.add("road km", s.road_km);
            sum.add("features", s.features as f64);
        }
        println!("{kind}:");
        for (k, v) in &sum.values {
            let (lo, hi) = v
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            println!("  {k:<18} {lo:>9.3} / {mean:>9.3} / {hi:>9.3}");
        }
    }
}

/// Ways joined where they share a vertex: components, junctions, dead ends, loops.
#[test]
fn trail_networks_are_connected_graphs_with_junctions_loops_and_dead_ends() {
    for kind in MapKind::ALL {
        for seed in 0..SEEDS {
            let m = map(kind, seed);
            let trails = lines(&m, "trail");
            let mut id: BTreeMap<(u64, u64), usize> = BTreeMap::new();
            let mut key = |p: &LatLon| {
                let n = id.len();
                *id.entry((p.lat.to_bits(), p.lon.to_bits())).or_insert(n)
            };
            let ways: Vec<(Vec<usize>, f64)> = trails
                .iter()
                .map(|l| {
                    let len = l.windows(2).map(|w| w[0].distance_m(&w[1])).sum();
                    (l.iter().map(&mut key).collect(), len)
                })
                .collect();
            let nv = id.len();
            let mut parent: Vec<usize> = (0..nv).collect();
            fn root(p: &mut [usize], mut i: usize) -> usize {
                while p[i] != i {
                    p[i] = p[p[i]];
                    i = p[i];
                }
                i
            }
            let mut ends = vec![0usize; nv];
            let mut uses = vec![0usize; nv];
            for (ids, _) in &ways {
                for w in ids.windows(2) {
                    let (a, b) = (root(&mut parent, w[0]), root(&mut parent, w[1]));
                    parent[a.max(b)] = a.min(b);
                }
                for &v in ids {
                    uses[v] += 1;
                }
                ends[ids[0]] += 1;
                ends[*ids.last().unwrap()] += 1;
            }
            let mut comp_len: BTreeMap<usize, f64> = BTreeMap::new();
            for (ids, len) in &ways {
                *comp_len.entry(root(&mut parent, ids[0])).or_default() += len;
            }
            let total: f64 = comp_len.values().sum();
            let largest = comp_len.values().fold(0.0f64, |a, &b| a.max(b));
            assert!(
                largest / total >= 0.8,
                "{kind} seed {seed}: largest component {:.0} % of the trail length",
                100.0 * largest / total
            );
            // Junctions: three or more way ends at one vertex; dead ends: a way end that
            // meets nothing; ways meet only at their end vertices.
            let junctions = ends.iter().filter(|&&e| e >= 3).count();
            let dead = (0..nv).filter(|&v| ends[v] == 1 && uses[v] == 1).count();
            assert!(junctions >= 5, "{kind} seed {seed}: {junctions} junctions");
            assert!(dead >= 1, "{kind} seed {seed}: no dead end");
            for v in 0..nv {
                assert!(
                    uses[v] == 1 || ends[v] == uses[v],
                    "{kind} seed {seed}: a way passes through another's vertex"
                );
            }
            // Loops: cycle rank of the graph of ways between their end vertices.
            let mut nodes: BTreeMap<usize, ()> = BTreeMap::new();
            for (ids, _) in &ways {
                nodes.insert(ids[0], ());
                nodes.insert(*ids.last().unwrap(), ());
            }
            let comps: BTreeMap<usize, ()> =
                nodes.keys().map(|&v| (root(&mut parent, v), ())).collect();
            let rank = ways.len() as i64 - nodes.len() as i64 + comps.len() as i64;
            assert!(rank >= 2, "{kind} seed {seed}: {rank} independent loops");
        }
    }
}

#[test]
fn features_lie_on_the_map_lakes_hold_no_structure_trails_avoid_water_streams_run_downhill() {
    for kind in MapKind::ALL {
        for seed in 0..SEEDS {
            let m = map(kind, seed);
            let g = m.elevation.clone().unwrap();
            let world = World::new(m.clone());
            let on_map = |p: &LatLon| g.contains(*p);
            let mut trail_pts = 0;
            for f in &m.features {
                match f {
                    MapFeature::Trail { line, .. } => {
                        for p in line {
                            trail_pts += 1;
                            assert!(on_map(p), "{kind} seed {seed}: a trail leaves the map");
                            assert!(
                                !world.in_water(*p),
                                "{kind} seed {seed}: a trail enters water at {p:?}"
                            );
                        }
                    }
                    MapFeature::Road { line, .. }
                    | MapFeature::Shoreline { line, .. }
                    | MapFeature::Contour { line, .. } => {
                        assert!(line.iter().all(on_map), "{kind} seed {seed}: off the map");
                    }
                    MapFeature::Waterway { line, .. } => {
                        assert!(line.iter().all(on_map), "{kind} seed {seed}: off the map");
                        let z = |p: &LatLon| g.elevation_at(*p).unwrap();
                        let (a, b) = (z(&line[0]), z(line.last().unwrap()));
                        // (1e-7° coordinates put a vertex up to ~1 cm off its grid node.)
                        assert!(
                            a >= b - 0.05,
                            "{kind} seed {seed}: a stream runs uphill {a} -> {b}"
                        );
                    }
                    MapFeature::Lake { outline, .. } => {
                        assert!(outline.exterior.iter().all(on_map));
                    }
                    MapFeature::Landcover { area, canopy, .. } => {
                        assert!(area.exterior.iter().all(on_map));
                        assert!((0.0..=1.0).contains(canopy));
                    }
                    MapFeature::Structure {
                        location, outline, ..
                    } => {
                        assert!(
                            on_map(location),
                            "{kind} seed {seed}: a structure off the map"
                        );
                        assert!(
                            !world.in_water(*location),
                            "{kind} seed {seed}: a lake covers the structure {:?}",
                            f.name()
                        );
                        if let Some(o) = outline {
                            assert!(o.exterior.iter().all(|p| on_map(p) && !world.in_water(*p)));
                        }
                    }
                }
            }
            assert!(trail_pts > 0);
            let s = MapStats::of(&m);
            match kind {
                MapKind::MountainForest => assert!(s.relief_m >= 300.0, "{}", s.relief_m),
                _ => assert!(s.relief_m < 50.0, "{kind}: {} m is not flat", s.relief_m),
            }
        }
    }
}

/// Distance from `p` to the nearest edge of the polygon `ring`, m.
fn fence_distance_m(world: &World, ring: &[LatLon], p: LatLon) -> f64 {
    use geo::{Distance, Euclidean};
    let xy = |v: &LatLon| {
        let [x, y] = world.to_xy(*v);
        geo::coord! { x: x, y: y }
    };
    let edge = geo::LineString::new(ring.iter().chain(ring.first()).map(xy).collect());
    Euclidean.distance(&geo::Point::from(xy(&p)), &edge)
}

#[test]
fn missions_generate_for_every_profile_on_every_kind() {
    let kb = KnowledgeBase::embedded().unwrap();
    let cfg = GeneratorConfig::default();
    for kind in MapKind::ALL {
        for map_seed in [2, 11] {
            let m = map(kind, map_seed);
            let world = World::new(m.clone());
            let g = MissionGenerator::new(&world, &kb, cfg.fence_margin_m);
            for p in kb.profiles() {
                for seed in 0..2 {
                    let gm = g
                        .generate(p, &cfg, seed)
                        .unwrap_or_else(|e| panic!("{kind} {map_seed} {}: {e}", p.id));
                    gm.scenario
                        .validate("generated", &m, &kb)
                        .unwrap_or_else(|e| panic!("{kind} {map_seed} {}: {e}", p.id));
                    assert!(!world.in_water(gm.scenario.truth.final_location));
                    // The swarm starts well inside the fence: never within the envelope's
                    // margin, where every first leg would be refused.
                    let b = &gm.scenario.briefing;
                    let edge = fence_distance_m(&world, &b.geofence, b.home);
                    assert!(
                        edge >= 55.0,
                        "{kind} {map_seed} {}: home {edge:.0} m from the fence",
                        p.id
                    );
                }
            }
        }
    }
}

#[test]
fn sizes_and_centres_other_than_the_default() {
    for kind in MapKind::ALL {
        for (size, c) in [
            (1.0, LatLon::new(-33.9, 151.2)),
            (6.0, LatLon::new(61.2, 10.5)),
        ] {
            let m = generate(kind, 5, c, size);
            let s = MapStats::of(&m);
            assert!(
                (s.area_km2 - size * size).abs() < 0.02 * size * size,
                "{}",
                s.area_km2
            );
            assert_eq!(MapData::parse(&m.file, &to_geojson(&m)).unwrap(), m);
            assert!(
                s.trails > 0 && s.structures > 0,
                "{kind} {size} km: {}",
                s.summary()
            );
        }
    }
}

#[test]
fn gen_map_writes_a_map_and_prints_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("park.geojson");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_cairn-sim"))
        .args([
            "gen-map",
            "--kind",
            "park-shore",
            "--seed",
            "7",
            "--size-km",
            "2",
        ])
        .args(["--center", "47.6,-122.4", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let line = String::from_utf8_lossy(&o.stdout);
    assert!(line.contains("trails") && line.contains("water"), "{line}");
    let text = std::fs::read_to_string(&out).unwrap();
    let expect = generate(MapKind::UrbanParkShore, 7, LatLon::new(47.6, -122.4), 2.0);
    assert_eq!(text, to_geojson(&expect));
}
