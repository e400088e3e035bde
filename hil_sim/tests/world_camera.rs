//! World queries and the camera model.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_kb::KnowledgeBase;
use cairn_proto::{GeoPoint, LatLon};
use cairn_sim::world::{
    CameraModel, CameraPose, CameraSpec, DetectionSource, MapData, ScenarioFile, World,
    WorldObjectKind,
};
use std::path::PathBuf;

fn kb_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../knowledge_base")
}

fn lost_girl() -> (World, ScenarioFile) {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let (s, map) = ScenarioFile::load(
        kb_dir().join("scenarios/missions/lost_girl_bear_lake.toml"),
        &kb,
    )
    .unwrap();
    (World::with_truth(map, &s.truth, &kb).unwrap(), s)
}

fn above(world: &World, p: LatLon, height: f64) -> GeoPoint {
    let g = world.elevation_at(p);
    GeoPoint::new(p.lat, p.lon, g + height, height)
}

#[test]
fn world_answers_elevation_canopy_and_water() {
    let (w, s) = lost_girl();
    let hat = s
        .truth
        .clues
        .iter()
        .find(|c| c.clue == "red_hat_in_water")
        .unwrap()
        .latlon();
    assert!(w.in_water(hat));
    assert!(!w.in_water(s.briefing.lkp));
    // The trailhead clearing is open; the forest further out is not.
    assert!(w.canopy_at(s.briefing.lkp) < 0.1);
    let deep_forest = w.to_latlon([-1000.0, -2300.0]);
    assert!(
        w.canopy_at(deep_forest) > 0.5,
        "{}",
        w.canopy_at(deep_forest)
    );
    // Terrain rises to the south-west (towards Hallett Peak) and falls to the north-east.
    let sw = w.elevation_at(w.to_latlon([-2000.0, -2000.0]));
    let ne = w.elevation_at(w.to_latlon([2000.0, 2000.0]));
    assert!(sw > 3100.0 && ne < 2800.0, "sw {sw} ne {ne}");
    // The LKP is on a trail network; the girl within metres of the shore.
    assert!(w.distance_to_trail_m(s.briefing.lkp).unwrap() < 120.0);
    assert!(w.distance_to_shore_m(s.truth.final_location).unwrap() < 15.0);
}

#[test]
fn camera_sees_an_object_directly_below_and_not_one_behind() {
    let (w, _) = lost_girl();
    let cam = CameraModel::new(CameraSpec::default(), 1);
    let (i, doll) = w
        .objects()
        .iter()
        .enumerate()
        .find(|(_, o)| o.clue_id == "doll")
        .unwrap();
    let nadir = CameraPose {
        position: above(&w, doll.position, 30.0),
        heading_deg: 0.0,
        gimbal_pitch_deg: -90.0,
    };
    let seen = cam.in_view(&w, &nadir);
    let v = seen
        .iter()
        .find(|v| v.object == i)
        .expect("doll below is in view");
    // Centred in the image.
    let cx = v.bbox.x + v.bbox.width / 2.0;
    let cy = v.bbox.y + v.bbox.height / 2.0;
    assert!(
        (cx - 640.0).abs() < 3.0 && (cy - 360.0).abs() < 3.0,
        "{:?}",
        v.bbox
    );
    assert!(v.p_detect > 0.5);

    // 60 m north of the doll, looking north with a forward-tilted gimbal: the doll is behind.
    let xy = w.to_xy(doll.position);
    let north = w.to_latlon([xy[0], xy[1] + 60.0]);
    let forward = CameraPose {
        position: above(&w, north, 30.0),
        heading_deg: 0.0,
        gimbal_pitch_deg: -30.0,
    };
    assert!(!cam.in_view(&w, &forward).iter().any(|v| v.object == i));
    // Turned round, it sees it.
    let back = CameraPose {
        heading_deg: 180.0,
        ..forward
    };
    assert!(cam.in_view(&w, &back).iter().any(|v| v.object == i));
}

#[test]
fn detection_probability_falls_with_altitude_and_canopy() {
    let spec = CameraSpec::default();
    let mut last = 1.0;
    for h in [20.0, 40.0, 60.0, 90.0, 150.0] {
        let p = spec.detection_probability(0.35, h, 0.0);
        assert!(p < last, "{h} m: {p} not below {last}");
        last = p;
    }
    assert!(
        spec.detection_probability(0.35, 30.0, 0.7)
            < 0.5 * spec.detection_probability(0.35, 30.0, 0.0)
    );

    // The same through the full model: fraction of frames detecting the doll.
    let (w, _) = lost_girl();
    let doll = w
        .objects()
        .iter()
        .position(|o| o.clue_id == "doll")
        .unwrap();
    let rate = |h: f64| {
        let mut cam = CameraModel::new(
            CameraSpec {
                false_positive_rate: 0.0,
                ..spec
            },
            7,
        );
        let pose = CameraPose {
            position: above(&w, w.objects()[doll].position, h),
            heading_deg: 90.0,
            gimbal_pitch_deg: -90.0,
        };
        (0..400)
            .filter(|_| {
                cam.observe(&w, &pose)
                    .iter()
                    .any(|d| d.source == DetectionSource::Object(doll))
            })
            .count()
    };
    let (low, high) = (rate(25.0), rate(80.0));
    assert!(
        low > 200 && high < low / 3,
        "25 m: {low}/400, 80 m: {high}/400"
    );
}

#[test]
fn detections_carry_library_descriptions_and_are_seeded() {
    let (w, _) = lost_girl();
    let person = w
        .objects()
        .iter()
        .position(|o| o.kind == WorldObjectKind::Person)
        .unwrap();
    let pose = CameraPose {
        position: above(&w, w.objects()[person].position, 30.0),
        heading_deg: 0.0,
        gimbal_pitch_deg: -90.0,
    };
    let run = |seed| {
        let mut cam = CameraModel::new(
            CameraSpec {
                false_positive_rate: 0.3,
                ..CameraSpec::default()
            },
            seed,
        );
        (0..50)
            .flat_map(|_| cam.observe(&w, &pose))
            .collect::<Vec<_>>()
    };
    let a = run(3);
    assert_eq!(a, run(3));
    assert_ne!(a, run(4));
    let d = a
        .iter()
        .find(|d| d.source == DetectionSource::Object(person))
        .expect("person detected");
    assert_eq!(d.label, "person");
    assert!(d.description.contains("child"));
    assert_eq!(
        d.attributes.get("colour").map(String::as_str),
        Some("yellow")
    );
    assert!(
        d.position
            .latlon()
            .distance_m(&w.objects()[person].position)
            < d.error_radius_m * 2.0
    );
    let fps = a
        .iter()
        .filter(|d| d.source == DetectionSource::FalsePositive)
        .count();
    assert!(
        (5..=30).contains(&fps),
        "false positives at 0.3/frame over 50 frames: {fps}"
    );
    let report = d.to_clue_report(
        cairn_proto::ClueId::new("uav-1:c1").unwrap(),
        cairn_proto::DroneId::new("uav-1").unwrap(),
        cairn_proto::MissionTime::from_millis(1000),
    );
    assert_eq!(report.label, "person");
}

#[test]
fn world_without_truth_has_no_objects() {
    let map = MapData::load(kb_dir().join("scenarios/maps/rocky_lake.geojson")).unwrap();
    let w = World::new(map);
    assert!(w.objects().is_empty());
}

/// The scenario's own description of its person replaces the library's picture (a child),
/// so the camera does not report a 78-year-old man as "a small child in a yellow shirt".
#[test]
fn the_person_is_described_as_the_scenario_says() {
    let kb = KnowledgeBase::load(kb_dir()).unwrap();
    let (mut s, map) = ScenarioFile::load(
        kb_dir().join("scenarios/missions/lost_girl_bear_lake.toml"),
        &kb,
    )
    .unwrap();
    let person = |w: &World| {
        w.objects()
            .iter()
            .find(|o| matches!(o.kind, cairn_sim::world::WorldObjectKind::Person))
            .cloned()
            .unwrap()
    };
    let girl = person(&World::with_truth(map.clone(), &s.truth, &kb).unwrap());
    assert!(girl.description.contains("child"), "{}", girl.description);
    s.truth.person_description =
        Some("An elderly man in a grey tweed coat sitting against a boulder.".into());
    let man = person(&World::with_truth(map, &s.truth, &kb).unwrap());
    assert_eq!(man.description, s.truth.person_description.clone().unwrap());
    assert!(
        !man.attributes.contains_key("owner_age"),
        "{:?}",
        man.attributes
    );
}
