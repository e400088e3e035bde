//! `cairn-kb import-osm` as a user runs it: a real OSM extract (Fontvieille, Monaco; see
//! tests/data/osm/README.md) → a map the one reader loads; and the library's element-level API
//! for cases the extract lacks.

use cairn_kb::osm::{Bbox, ImportOptions, MemberType, OsmData, convert, tags};
use cairn_kb::{MapData, MapFeature};
use std::path::{Path, PathBuf};
use std::process::Command;

const FIXTURE: &str = "tests/data/osm/monaco_fontvieille.osm.pbf";
const FIXTURE_BBOX: &str = "43.7265,7.4135,43.7330,7.4215";

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(FIXTURE)
}

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-kb"))
        .args(args)
        .output()
        .expect("cairn-kb runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Every coordinate of every feature.
fn all_points(map: &MapData) -> Vec<cairn_proto::LatLon> {
    let mut v = Vec::new();
    for f in &map.features {
        match f {
            MapFeature::Trail { line, .. }
            | MapFeature::Road { line, .. }
            | MapFeature::Waterway { line, .. }
            | MapFeature::Shoreline { line, .. }
            | MapFeature::Contour { line, .. } => v.extend(line.iter().copied()),
            MapFeature::Lake { outline, .. } | MapFeature::Landcover { area: outline, .. } => {
                v.extend(outline.exterior.iter().copied());
                v.extend(outline.holes.iter().flatten().copied());
            }
            MapFeature::Structure {
                location, outline, ..
            } => {
                v.push(*location);
                if let Some(o) = outline {
                    v.extend(o.exterior.iter().copied());
                }
            }
        }
    }
    v
}

#[test]
fn the_fixture_imports_and_loads_with_what_the_source_has() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fontvieille.geojson");
    let (ok, stderr) = run(&[
        "import-osm",
        fixture().to_str().unwrap(),
        "--bbox",
        FIXTURE_BBOX,
        "--out",
        out.to_str().unwrap(),
        "--name",
        "Fontvieille",
        "--eco-region",
        "urban",
    ]);
    assert!(ok, "{stderr}");
    for kind in [
        "trail:",
        "road:",
        "lake:",
        "structure:",
        "shelter:",
        "landcover:",
    ] {
        assert!(
            stderr.lines().any(|l| l.starts_with(kind)),
            "a summary line for {kind}: {stderr}"
        );
    }
    let map = MapData::load(&out).expect("the reader loads the imported map");
    assert_eq!(map.name, "Fontvieille");
    assert!(map.source.contains("OpenStreetMap contributors, ODbL"));
    assert!(map.source.contains("monaco_fontvieille.osm.pbf"));
    assert_eq!(map.eco_region, cairn_kb::EcoRegion::Urban);
    assert_eq!(map.terrain, cairn_kb::Terrain::Flat, "no DEM: flat");
    assert!(map.elevation.is_none());
    // The Fontvieille footpaths, streets, the park's pond, the buildings, the harbour coast.
    assert!(map.count("trail") > 100, "{}", map.count("trail"));
    assert!(map.count("road") > 50);
    assert!(map.count("structure") > 100);
    assert!(map.count("shelter") >= 1);
    assert!(map.count("landcover") >= 5);
    assert!(map.count("shoreline") >= 1);
    let sea = map.features.iter().any(|f| f.name() == Some("sea"));
    assert!(sea, "the harbour's sea closed from the coastline");
    let trails_with_surface = map
        .features
        .iter()
        .filter(|f| {
            matches!(
                f,
                MapFeature::Trail {
                    surface: Some(_),
                    ..
                }
            )
        })
        .count();
    assert!(trails_with_surface > 0);
    // The pond in the Parc paysager (relation 16261416) keeps its two islands as holes.
    let holed_ponds = map
        .features
        .iter()
        .filter(|f| {
            matches!(f, MapFeature::Lake { outline, name, .. }
                if outline.holes.len() == 2 && name.as_deref() != Some("sea"))
        })
        .count();
    assert_eq!(holed_ponds, 1, "the pond with two islands");
}

#[test]
fn clipping_keeps_everything_inside_the_bbox() {
    // A smaller bbox than the extract: much is cut.
    let bbox = Bbox::parse("43.7280,7.4150,43.7310,7.4190").unwrap();
    let data = OsmData::read(&fixture()).unwrap();
    let import = convert(&data, &ImportOptions::new(bbox), "fixture", None).unwrap();
    assert!(import.counts.values().any(|t| t.clipped > 0));
    let map = MapData::parse("clip.geojson", &import.to_json()).expect("loads");
    let eps = 1e-7;
    for p in all_points(&map) {
        assert!(
            p.lat >= bbox.south - eps
                && p.lat <= bbox.north + eps
                && p.lon >= bbox.west - eps
                && p.lon <= bbox.east + eps,
            "{p:?} outside {bbox}"
        );
    }
}

/// Square ring of node ids `first..first+4` around (lat, lon) with half-size `r`.
fn square(data: &mut OsmData, first: i64, lat: f64, lon: f64, r: f64) -> Vec<i64> {
    let corners = [(-r, -r), (-r, r), (r, r), (r, -r)];
    for (i, (dy, dx)) in corners.iter().enumerate() {
        data.add_node(first + i as i64, lat + dy, lon + dx, tags(&[]));
    }
    vec![first, first + 1, first + 2, first + 3, first]
}

#[test]
fn a_multipolygon_lake_keeps_its_island_and_is_closed_along_the_bbox() {
    let mut data = OsmData::new();
    // Outer ring in two ways joined end to end (the second reversed), island inside.
    let outer = square(&mut data, 1, 45.0, 7.0, 0.01);
    data.add_way(10, outer[..3].to_vec(), tags(&[]));
    let mut rest = outer[2..].to_vec();
    rest.reverse();
    data.add_way(11, rest, tags(&[]));
    let island = square(&mut data, 20, 45.0, 7.0, 0.002);
    data.add_way(12, island, tags(&[("natural", "wood")]));
    data.add_relation(
        100,
        &[
            (MemberType::Way, 10, "outer"),
            (MemberType::Way, 11, "outer"),
            (MemberType::Way, 12, "inner"),
        ],
        tags(&[
            ("type", "multipolygon"),
            ("natural", "water"),
            ("name", "Lac"),
        ]),
    );
    // A trail crossing the bbox's east edge.
    data.add_node(30, 45.0, 6.995, tags(&[]));
    data.add_node(31, 45.0, 7.02, tags(&[]));
    data.add_way(
        13,
        vec![30, 31],
        tags(&[("highway", "path"), ("surface", "ground")]),
    );

    let whole = Bbox::parse("44.98,6.98,45.02,7.02").unwrap();
    let import = convert(&data, &ImportOptions::new(whole), "synthetic", None).unwrap();
    let map = MapData::parse("synthetic.geojson", &import.to_json()).unwrap();
    let lake = map
        .features
        .iter()
        .find_map(|f| match f {
            MapFeature::Lake { name, outline } if name.as_deref() == Some("Lac") => Some(outline),
            _ => None,
        })
        .expect("the lake");
    assert_eq!(lake.holes.len(), 1, "the island stays a hole");
    assert_eq!(
        map.count("landcover"),
        1,
        "the island's wood is its own feature"
    );
    let surface = map.features.iter().find_map(|f| match f {
        MapFeature::Trail { surface, .. } => surface.clone(),
        _ => None,
    });
    assert_eq!(surface.as_deref(), Some("dirt"));

    // Cut through the lake east of the island: the lake is closed along the bbox.
    let east = 7.005;
    let cut = Bbox::new(44.98, 6.98, 45.02, east).unwrap();
    let import = convert(&data, &ImportOptions::new(cut), "synthetic", None).unwrap();
    assert_eq!(import.counts["lake"].clipped, 1);
    let map = MapData::parse("cut.geojson", &import.to_json()).unwrap();
    let lake = map
        .features
        .iter()
        .find_map(|f| match f {
            MapFeature::Lake { outline, .. } => Some(outline.clone()),
            _ => None,
        })
        .unwrap();
    assert_eq!(lake.holes.len(), 1);
    let on_edge = lake
        .exterior
        .iter()
        .filter(|p| (p.lon - east).abs() < 1e-9)
        .count();
    assert!(
        on_edge >= 2,
        "closed along the east edge: {:?}",
        lake.exterior
    );
    let trail_east = map
        .features
        .iter()
        .filter_map(|f| match f {
            MapFeature::Trail { line, .. } => line.iter().map(|p| p.lon).reduce(f64::max),
            _ => None,
        })
        .fold(f64::MIN, f64::max);
    assert!((trail_east - east).abs() < 1e-9, "trail cut at the edge");
    // And the shoreline rule: no coastline, so no explicit shorelines; the lake gives them.
    assert_eq!(map.count("shoreline"), 0);
}

#[test]
fn the_sea_lies_right_of_the_coastline() {
    // A coastline running west → east across the bbox: land to its left (north).
    let mut data = OsmData::new();
    data.add_node(1, 45.0, 6.9, tags(&[]));
    data.add_node(2, 45.001, 7.0, tags(&[]));
    data.add_node(3, 45.0, 7.1, tags(&[]));
    data.add_way(1, vec![1, 2], tags(&[("natural", "coastline")]));
    data.add_way(2, vec![2, 3], tags(&[("natural", "coastline")]));
    let bbox = Bbox::parse("44.99,6.95,45.01,7.05").unwrap();
    let import = convert(&data, &ImportOptions::new(bbox), "coast", None).unwrap();
    let map = MapData::parse("coast.geojson", &import.to_json()).unwrap();
    let sea = map
        .features
        .iter()
        .find_map(|f| match f {
            MapFeature::Lake { name, outline } if name.as_deref() == Some("sea") => Some(outline),
            _ => None,
        })
        .expect("a sea");
    let lats: Vec<f64> = sea.exterior.iter().map(|p| p.lat).collect();
    let max_lat = lats.iter().copied().fold(f64::MIN, f64::max);
    let min_lat = lats.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        (min_lat - 44.99).abs() < 1e-9,
        "the sea reaches the south edge"
    );
    assert!(max_lat <= 45.001 + 1e-9, "and not the land to the north");
    assert_eq!(map.count("shoreline"), 1, "one coastline piece, joined");
}

#[test]
fn a_dem_gives_an_elevation_grid_and_the_terrain() {
    let dir = tempfile::tempdir().unwrap();
    let hgt = dir.path().join("N43E007.hgt");
    // A 3″ tile rising 1 m per sample eastward: 1200 m across the tile.
    let mut bytes = Vec::with_capacity(1201 * 1201 * 2);
    for _row in 0..1201 {
        for col in 0..1201i16 {
            bytes.extend_from_slice(&col.to_be_bytes());
        }
    }
    std::fs::write(&hgt, &bytes).unwrap();
    let out = dir.path().join("dem.geojson");
    let (ok, stderr) = run(&[
        "import-osm",
        fixture().to_str().unwrap(),
        "--bbox",
        FIXTURE_BBOX,
        "--out",
        out.to_str().unwrap(),
        "--dem",
        hgt.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let map = MapData::load(&out).unwrap();
    let grid = map.elevation.as_ref().expect("an elevation grid");
    // Longitude 7.4135 is 0.4135° into the tile: 496.2 m on the ramp.
    let z = grid
        .elevation_at(cairn_proto::LatLon::new(43.73, 7.4135))
        .unwrap();
    assert!((z - 496.2).abs() < 0.5, "{z}");
    // 0.008° of longitude is ~10 m of relief: flat.
    assert_eq!(map.terrain, cairn_kb::Terrain::Flat);
    // A wide bbox over the ramp is mountainous (≥ 300 m relief).
    let mut data = OsmData::new();
    data.add_node(1, 43.5, 7.5, tags(&[("amenity", "shelter")]));
    let bbox = Bbox::parse("43.4,7.1,43.6,7.9").unwrap();
    let grid = cairn_kb::osm::Hgt::read(&hgt)
        .unwrap()
        .grid(&bbox, &hgt)
        .unwrap();
    let import = convert(&data, &ImportOptions::new(bbox), "x", Some(grid)).unwrap();
    assert_eq!(import.terrain, cairn_kb::Terrain::Mountainous);
    // A tile that does not cover the bbox is refused, naming the file.
    let far = Bbox::parse("44.1,7.1,44.2,7.2").unwrap();
    let err = cairn_kb::osm::Hgt::read(&hgt)
        .unwrap()
        .grid(&far, &hgt)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("N43E007.hgt") && err.contains("not the whole bbox"),
        "{err}"
    );
}

#[test]
fn osm_xml_reads_like_pbf() {
    let xml = r#"<?xml version="1.0"?>
<osm version="0.6">
  <node id="1" lat="45.0" lon="7.0"/>
  <node id="2" lat="45.001" lon="7.001"><tag k="amenity" v="shelter"/><tag k="name" v="Abri &amp; banc"/></node>
  <node id="3" lat="45.002" lon="7.0"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><tag k="highway" v="footway"/></way>
</osm>"#;
    let data = OsmData::parse_xml(xml).unwrap();
    let bbox = Bbox::parse("44.99,6.99,45.01,7.01").unwrap();
    let import = convert(&data, &ImportOptions::new(bbox), "x.osm", None).unwrap();
    let map = MapData::parse("x.geojson", &import.to_json()).unwrap();
    assert_eq!(map.count("trail"), 1);
    assert_eq!(map.count("shelter"), 1);
    assert!(map.features.iter().any(|f| f.name() == Some("Abri & banc")));
    let err = OsmData::parse_xml("<osm><node id=\"x\" lat=\"1\" lon=\"2\"/></osm>").unwrap_err();
    assert!(err.1.contains("id"), "{err:?}");
}

#[test]
fn bad_input_gives_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.geojson");
    let out = out.to_str().unwrap();
    let fx = fixture();
    let fx = fx.to_str().unwrap();
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["import-osm", fx, "--bbox", "43.7,7.4,43.8", "--out", out],
            &["--bbox `43.7,7.4,43.8`", "3 numbers, need 4"],
        ),
        (
            &[
                "import-osm",
                fx,
                "--bbox",
                "43.8,7.4,43.7,7.5",
                "--out",
                out,
            ],
            &["south 43.8 must be below north 43.7"],
        ),
        (
            &[
                "import-osm",
                fx,
                "--bbox",
                "43.7,west,43.8,7.5",
                "--out",
                out,
            ],
            &["west `west` is not a number"],
        ),
        (
            &["import-osm", fx, "--bbox", "95,7.4,96,7.5", "--out", out],
            &["south 95 is not a latitude"],
        ),
        (
            &[
                "import-osm",
                "no/such/area.osm.pbf",
                "--bbox",
                FIXTURE_BBOX,
                "--out",
                out,
            ],
            &["no/such/area.osm.pbf", "no such file"],
        ),
        (
            &[
                "import-osm",
                fx,
                "--bbox",
                "-33.9,151.2,-33.8,151.3",
                "--out",
                out,
            ],
            &["nothing to map inside bbox -33.9,151.2,-33.8,151.3"],
        ),
        (
            &[
                "import-osm",
                fx,
                "--bbox",
                FIXTURE_BBOX,
                "--out",
                out,
                "--dem",
                "N43E007.tif",
            ],
            &["N43E007.tif", "only SRTM .hgt"],
        ),
    ];
    for (args, wanted) in cases {
        let (ok, stderr) = run(args);
        assert!(!ok, "{args:?} should fail");
        for w in *wanted {
            assert!(stderr.contains(w), "{args:?}: `{w}` not in: {stderr}");
        }
    }
    // Not a PBF file at all.
    let junk = dir.path().join("junk.osm.pbf");
    std::fs::write(&junk, b"this is not protobuf").unwrap();
    let (ok, stderr) = run(&[
        "import-osm",
        junk.to_str().unwrap(),
        "--bbox",
        FIXTURE_BBOX,
        "--out",
        out,
    ]);
    assert!(!ok);
    assert!(
        stderr.contains("junk.osm.pbf") && stderr.contains("not a readable OSM PBF"),
        "{stderr}"
    );
    assert!(!Path::new(out).exists(), "nothing written on error");
}

#[test]
fn the_imported_osm_maps_load() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/maps/osm");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "geojson") {
            let map = MapData::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(map.source.contains("OpenStreetMap contributors, ODbL"));
            assert!(map.count("trail") > 0, "{}: trails", path.display());
            n += 1;
        }
    }
    assert!(n >= 1, "no map in {}", dir.display());
}
