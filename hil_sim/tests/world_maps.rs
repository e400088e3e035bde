//! The committed maps and scenarios load and validate; broken files give errors that name the
//! feature (or entry) and the field.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_kb::KnowledgeBase;
use cairn_sim::world::{MapData, MapFeature, ScenarioFile};
use std::path::PathBuf;

fn kb_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base")
}

fn maps() -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(kb_dir().join("scenarios/maps"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "geojson"))
        .collect();
    v.sort();
    v
}

#[test]
fn every_committed_map_loads_with_realistic_feature_counts() {
    let paths = maps();
    assert!(!paths.is_empty());
    for p in paths {
        let m = MapData::load(&p).unwrap_or_else(|e| panic!("{e}"));
        let name = p.display();
        assert!(m.count("trail") >= 3, "{name}: trails");
        assert!(m.count("lake") >= 1, "{name}: lakes");
        assert!(m.count("waterway") >= 1, "{name}: streams");
        assert!(
            m.count("structure") + m.count("shelter") >= 4,
            "{name}: structures"
        );
        assert!(m.count("landcover") >= 4, "{name}: land cover");
        assert!(m.count("contour") >= 5, "{name}: contours");
        let longest_trail = m
            .features
            .iter()
            .filter_map(|f| match f {
                MapFeature::Trail { line, .. } => Some(line.len()),
                _ => None,
            })
            .max()
            .unwrap();
        assert!(longest_trail >= 100, "{name}: trails are real polylines");
        let g = m.elevation.as_ref().expect("elevation grid");
        let (s, w, n, e) = (g.south, g.west, g.north, g.east);
        let width_km =
            cairn_proto::LatLon::new(s, w).distance_m(&cairn_proto::LatLon::new(s, e)) / 1000.0;
        let height_km =
            cairn_proto::LatLon::new(s, w).distance_m(&cairn_proto::LatLon::new(n, w)) / 1000.0;
        assert!(
            (2.0..10.0).contains(&width_km) && (2.0..10.0).contains(&height_km),
            "{name}: {width_km} x {height_km} km"
        );
        // Contours agree with the grid they were traced from.
        for f in &m.features {
            if let MapFeature::Contour { elevation_m, line } = f {
                let z = g.elevation_at(line[line.len() / 2]).unwrap();
                assert!(
                    (z - elevation_m).abs() < 3.0,
                    "{name}: contour {elevation_m} at grid {z}"
                );
            }
        }
    }
}

#[test]
fn a_broken_feature_is_named_with_its_field() {
    let text = std::fs::read_to_string(kb_dir().join("scenarios/maps/rocky_lake.geojson")).unwrap();
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let i = json["features"]
        .as_array()
        .unwrap()
        .iter()
        .position(|f| f["properties"]["name"] == "Willow carr on the inlet")
        .unwrap();
    json["features"][i]["properties"]["canopy"] = serde_json::json!(1.7);
    let err = MapData::parse("rocky_lake.geojson", &json.to_string()).unwrap_err();
    assert_eq!(err.feature, Some(i));
    assert_eq!(err.field, "properties.canopy");
    let msg = err.to_string();
    assert!(
        msg.contains("rocky_lake.geojson")
            && msg.contains(&format!("features[{i}]"))
            && msg.contains("Willow carr"),
        "{msg}"
    );

    json["features"][i]["properties"]["canopy"] = serde_json::json!(0.1);
    json["features"][3]["properties"]["kind"] = serde_json::json!("volcano");
    let err = MapData::parse("m.geojson", &json.to_string()).unwrap_err();
    assert_eq!(
        (err.feature, err.field.as_str()),
        (Some(3), "properties.kind")
    );

    json["features"][3]["properties"]["kind"] = serde_json::json!("trail");
    json["features"][3]["geometry"] =
        serde_json::json!({"type": "Point", "coordinates": [-105.6, 40.3]});
    let err = MapData::parse("m.geojson", &json.to_string()).unwrap_err();
    assert_eq!((err.feature, err.field.as_str()), (Some(3), "geometry"));
}

#[test]
fn lost_girl_scenario_loads_and_briefs_the_paper_mission() {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let path = kb_dir().join("scenarios/missions/lost_girl_bear_lake.toml");
    let (s, map) = ScenarioFile::load(&path, &kb).unwrap_or_else(|e| panic!("{e}"));
    let b = s.briefing(&map);
    assert_eq!(b.subject.profile, "child_4_6");
    assert_eq!(b.drones.len(), 7);
    assert_eq!(b.minutes_since_lkp, 60.0);
    assert!(
        (2850.0..2950.0).contains(&b.lkp.alt_amsl_m),
        "LKP near the lake's 2880 m: {}",
        b.lkp.alt_amsl_m
    );
    let clues: Vec<&str> = s.truth.clues.iter().map(|c| c.clue.as_str()).collect();
    for c in [
        "doll",
        "spectacles",
        "red_cloth_in_tree",
        "old_adult_boots",
        "bicycle_adult",
        "red_hat_in_water",
    ] {
        assert!(clues.contains(&c), "{c}");
    }
    let relevant: Vec<&str> = s
        .truth
        .clues
        .iter()
        .filter(|c| c.relevant)
        .map(|c| c.clue.as_str())
        .collect();
    assert_eq!(relevant, ["doll", "red_hat_in_water"]);
    // The doll and the spectacles lie near the LKP.
    for c in s
        .truth
        .clues
        .iter()
        .filter(|c| c.clue == "doll" || c.clue == "spectacles")
    {
        assert!(c.latlon().distance_m(&s.briefing.lkp) < 150.0);
    }
    // The hat is in the lake; the girl within 15 m of its shore.
    let world_lake = map
        .features
        .iter()
        .find_map(|f| match f {
            MapFeature::Lake {
                name: Some(n),
                outline,
            } if n == "Bear Lake" => Some(outline.clone()),
            _ => None,
        })
        .unwrap();
    use geo::{Contains, Distance, Euclidean};
    let lake = world_lake.to_geo();
    let hat = s
        .truth
        .clues
        .iter()
        .find(|c| c.clue == "red_hat_in_water")
        .unwrap();
    assert!(lake.contains(&hat.latlon().to_geo()));
    let girl = s.truth.final_location;
    assert!(!lake.contains(&girl.to_geo()));
    let deg = Euclidean.distance(&girl.to_geo(), lake.exterior());
    assert!(
        deg * 111_000.0 < 15.0,
        "girl {} m from the shore",
        deg * 111_000.0
    );
}

#[test]
fn scenario_errors_name_the_entry_and_field() {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let path = kb_dir().join("scenarios/missions/lost_girl_bear_lake.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let map = MapData::load(kb_dir().join("scenarios/maps/rocky_lake.geojson")).unwrap();
    let bad = text.replacen("clue = \"bicycle_adult\"", "clue = \"unicycle\"", 1);
    let s = ScenarioFile::parse("x.toml", &bad).unwrap();
    let err = s.validate("x.toml", &map, &kb).unwrap_err();
    assert_eq!(err.field, "truth.clues[4].clue");
    assert!(err.to_string().contains("unicycle"));
    let bad = text.replacen("profile = \"child_4_6\"", "profile = \"astronaut\"", 1);
    let err = ScenarioFile::parse("x.toml", &bad)
        .unwrap()
        .validate("x.toml", &map, &kb)
        .unwrap_err();
    assert_eq!(err.field, "briefing.profile");
}

/// Real map data has lakes with islands and areas in several parts (OSM multipolygons): the
/// reader keeps holes, splits MultiPolygons into features, and the world honours both.
#[test]
fn lakes_with_islands_and_multipolygon_areas_load_and_are_honoured() {
    let sq = |w: f64, s: f64, e: f64, n: f64| {
        serde_json::json!([[w, s], [e, s], [e, n], [w, n], [w, s]])
    };
    let text = serde_json::json!({
        "type": "FeatureCollection", "name": "Island lake", "source": "test",
        "eco_region": "temperate", "terrain": "flat",
        "features": [
            {"type": "Feature", "properties": {"kind": "landcover", "cover": "forest", "canopy": 0.7, "name": "Two woods"},
             "geometry": {"type": "MultiPolygon", "coordinates": [
                [sq(-105.70, 40.30, -105.69, 40.31)], [sq(-105.67, 40.30, -105.66, 40.31)]]}},
            {"type": "Feature", "properties": {"kind": "lake", "name": "Island lake"},
             "geometry": {"type": "Polygon", "coordinates": [
                sq(-105.69, 40.30, -105.67, 40.32), sq(-105.682, 40.308, -105.678, 40.312)]}}
        ]
    })
    .to_string();
    let map = MapData::parse("island.geojson", &text).unwrap();
    assert_eq!((map.count("landcover"), map.count("lake")), (2, 1));
    // The outer shore and the island's shore.
    assert_eq!(map.shorelines().len(), 2);
    let world = cairn_sim::world::World::new(map);
    use cairn_proto::LatLon;
    assert!(world.in_water(LatLon::new(40.302, -105.688)), "open water");
    assert!(
        !world.in_water(LatLon::new(40.310, -105.680)),
        "the island is land"
    );
    for p in [LatLon::new(40.305, -105.695), LatLon::new(40.305, -105.665)] {
        assert_eq!(
            world.cover_at(p).map(|c| c.0),
            Some(cairn_sim::world::Cover::Forest),
            "both parts of the wood at {p:?}"
        );
    }

    // A broken hole is named by its ring.
    let bad = text.replace("[-105.682,40.308]", "[-105.682,140.308]");
    let err = MapData::parse("island.geojson", &bad).unwrap_err();
    assert_eq!(err.field, "geometry.coordinates[1][0]", "{err}");
}
