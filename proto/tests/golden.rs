//! Golden wire examples: one checked-in JSON file per message kind under `tests/golden/`.
//! A schema change makes these fail, so it shows in review. Regenerate deliberately with
//! `CAIRN_UPDATE_GOLDEN=1 cargo test -p cairn-proto --test golden`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_proto::*;
use std::path::PathBuf;

fn lkp() -> GeoPoint {
    GeoPoint::new(40.3428, -105.6836, 2900.0, 0.0)
}

fn uav(n: u32) -> DroneId {
    DroneId::new(format!("uav-{n}")).unwrap()
}

fn lake_shore() -> GeoPolygon {
    GeoPolygon::new(vec![
        LatLon::new(40.3440, -105.6850),
        LatLon::new(40.3452, -105.6850),
        LatLon::new(40.3452, -105.6825),
        LatLon::new(40.3440, -105.6825),
    ])
}

fn examples() -> Vec<Message> {
    let hat = ClueId::from_drone(&uav(3), 7);
    let sweep = TaskAssignment {
        task: TaskId::from_counter(12),
        drone: uav(3),
        kind: TaskKind::AreaSweep {
            area: lake_shore(),
            pattern: SweepPattern::Lawnmower {
                spacing_m: 30.0,
                heading_deg: 90.0,
            },
            altitude_rel_m: 40.0,
            speed_m_s: Some(8.0),
        },
        priority: 5,
        strategy: Some(Strategy::Waterways),
        rationale: "red hat in the water: search the water and the shoreline".into(),
        preempt: true,
    };
    vec![
        Message::Telemetry(Telemetry {
            position: GeoPoint::new(40.3431, -105.6840, 2940.5, 40.5),
            velocity_ned_m_s: [3.5, -1.25, 0.0],
            heading_deg: 340.0,
            battery_pct: 81.5,
            battery_voltage_v: 24.1,
            armed: true,
            flight_mode: "GUIDED".into(),
            mission_state: "executing_task".into(),
            current_task: Some(TaskId::from_counter(12)),
            gps_fix: GpsFix::Fix3d,
            failsafe_active: false,
        }),
        Message::ClueReport(ClueReport {
            clue: hat.clone(),
            drone: uav(3),
            detected_at: MissionTime::from_millis(1_254_300),
            label: "hat".into(),
            bbox: BoundingBox {
                x: 301.0,
                y: 222.5,
                width: 18.0,
                height: 14.0,
                image_width: 640,
                image_height: 640,
            },
            c_cv: 0.82,
            position: GeoPoint::new(40.3446, -105.6838, 2890.0, -10.0),
            error_radius_m: 4.5,
            description: Some("a small red knitted hat floating near the shore".into()),
            attributes: [
                ("colour".into(), "red".into()),
                ("owner_age_class".into(), "child".into()),
            ]
            .into(),
            thumbnail: Some(Thumbnail {
                jpeg: vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10, 0xFF, 0xD9],
                width: 32,
                height: 32,
            }),
            frames: 3,
        }),
        Message::TaskAssignment(sweep.clone()),
        Message::TaskStatus(TaskStatus {
            task: TaskId::from_counter(12),
            drone: uav(3),
            state: TaskState::Aborted {
                reason: "battery reserve: 22 % needed to return home".into(),
            },
            progress: 0.625,
            area_covered_m2: 41_250.0,
            distance_flown_m: 2_310.0,
        }),
        Message::ApprovalRequest(ApprovalRequest {
            approval: ApprovalId::from_counter(2),
            clue: Some(hat.clone()),
            subject: ApprovalSubject::StrategySwitch {
                from: Strategy::Region,
                to: Strategy::Waterways,
            },
            question: "Switch the search from Region to Waterways?".into(),
            rationale:
                "low belief entropy (0.61): switching away from the dominant strategy needs a human"
                    .into(),
            requested_at: MissionTime::from_millis(1_260_000),
            deadline: Some(MissionTime::from_millis(1_380_000)),
        }),
        Message::OperatorDecision(OperatorDecision {
            approval: ApprovalId::from_counter(2),
            verdict: Verdict::Approve,
            operator: "ic-jones".into(),
            note: Some("agreed, shoreline first".into()),
            decided_at: MissionTime::from_millis(1_301_000),
        }),
        Message::BeliefSnapshot(BeliefSnapshot {
            probabilities: StrategyDistribution::from_array([0.125, 0.125, 0.25, 0.125, 0.375]),
            entropy: StrategyDistribution::from_array([0.125, 0.125, 0.25, 0.125, 0.375])
                .normalized_entropy(),
            cause: "clue uav-3:c7 (γ = 0.80 on waterways)".into(),
            revision: 4,
        }),
        Message::Alert(Alert {
            severity: Severity::Warning,
            source: "safety_envelope".into(),
            text: "task t13 refused: path crosses exclusion zone `campground`".into(),
            clue: None,
            task: Some(TaskId::from_counter(13)),
        }),
        Message::MissionBriefing(MissionBriefing {
            mission: MissionId::new("lost-girl").unwrap(),
            subject: Subject {
                profile: "child_4_6".into(),
                age_years: Some(5),
                description: "girl, red hat, pink jacket, carrying a doll".into(),
            },
            lkp: lkp(),
            minutes_since_lkp: 60.0,
            weather: Weather {
                condition: WeatherCondition::Clear,
                temperature_c: 12.0,
                wind_speed_m_s: 4.0,
                wind_from_deg: 270.0,
            },
            daylight: Daylight::Day,
            map_ref: "rocky_mountain_lake".into(),
            home: lkp(),
            drones: (1..=7).map(uav).collect(),
            geofence: Some(lake_shore()),
        }),
        Message::MissionCommand(MissionCommand::ReturnHome),
        Message::Presence(Presence {
            drone: uav(5),
            online: false,
            reason: "last will: connection lost".into(),
        }),
        Message::Ack(Ack {
            messages: vec![MessageId::from_u128(
                0x0123_4567_89ab_cdef_0123_4567_89ab_cdef,
            )],
        }),
    ]
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

#[test]
fn golden_examples_match_the_wire_format() {
    let update = std::env::var_os("CAIRN_UPDATE_GOLDEN").is_some();
    let mut kinds = Vec::new();
    for (i, message) in examples().into_iter().enumerate() {
        let kind = message.kind();
        kinds.push(kind);
        let sender = if kind == "telemetry" || kind == "clue_report" {
            NodeId::Drone(uav(3))
        } else {
            NodeId::Gcs
        };
        let mut env = Envelope::new(
            MessageId::from_u128(1000 + i as u128),
            sender,
            40 + i as u64,
            MissionTime::from_millis(1_300_000),
            message,
        );
        env.wall_time_unix_ms = Some(1_797_000_000_000);
        let path = golden_dir().join(format!("{kind}.json"));
        let pretty = serde_json::to_string_pretty(&env).unwrap() + "\n";
        if update {
            std::fs::write(&path, &pretty).unwrap();
        }
        let stored =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(
            stored, pretty,
            "{kind}: wire format changed; review and regenerate"
        );
        assert_eq!(
            decode(stored.as_bytes()).unwrap(),
            env,
            "{kind}: golden file does not decode to the example"
        );
    }
    // One golden file per message kind, and no stale ones.
    let mut files: Vec<String> = std::fs::read_dir(golden_dir())
        .unwrap()
        .map(|e| {
            e.unwrap()
                .file_name()
                .to_string_lossy()
                .trim_end_matches(".json")
                .to_owned()
        })
        .collect();
    files.sort();
    kinds.sort();
    assert_eq!(files, kinds);
}

#[test]
fn decode_errors_name_the_field() {
    let stored = std::fs::read_to_string(golden_dir().join("clue_report.json")).unwrap();

    let bad_conf = stored.replace("\"c_cv\": 0.82", "\"c_cv\": 7.0");
    let err = decode(bad_conf.as_bytes()).unwrap_err();
    assert_eq!(err.field(), Some("message.body.c_cv"), "{err}");

    let bad_type = stored.replace("\"c_cv\": 0.82", "\"c_cv\": \"high\"");
    let err = decode(bad_type.as_bytes()).unwrap_err();
    assert!(matches!(err, DecodeError::Malformed { .. }), "{err}");
    assert_eq!(err.field(), Some("message.body.c_cv"), "{err}");

    let future = stored.replace("\"schema\": 1", "\"schema\": 2");
    assert!(matches!(
        decode(future.as_bytes()),
        Err(DecodeError::UnsupportedSchema { found: 2, .. })
    ));

    let bad_id = stored.replace("\"drone\": \"uav-3\"", "\"drone\": \"uav/3\"");
    let err = decode(bad_id.as_bytes()).unwrap_err();
    assert!(err.to_string().contains("drone"), "{err}");

    let extra = stored.replace("\"frames\": 3", "\"frames\": 3, \"shell\": \"rm -rf\"");
    let err = decode(extra.as_bytes()).unwrap_err();
    assert!(err.to_string().contains("shell"), "{err}");
}
