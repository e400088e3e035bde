//! proptest strategies producing valid instances of every wire type.
#![allow(dead_code)]
#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_proto::*;
use proptest::collection::vec;
use proptest::option;
use proptest::prelude::*;
use proptest::strategy::Strategy;

pub fn id_str() -> impl Strategy<Value = String> {
    "[a-z0-9][a-z0-9_-]{0,15}".prop_filter("reserved", |s| s != "gcs")
}
pub fn drone() -> impl Strategy<Value = DroneId> {
    id_str().prop_map(|s| DroneId::new(s).unwrap())
}
pub fn mission() -> impl Strategy<Value = MissionId> {
    id_str().prop_map(|s| MissionId::new(s).unwrap())
}
pub fn clue_id() -> impl Strategy<Value = ClueId> {
    (drone(), any::<u32>()).prop_map(|(d, n)| ClueId::from_drone(&d, n.into()))
}
pub fn task_id() -> impl Strategy<Value = TaskId> {
    any::<u32>().prop_map(|n| TaskId::from_counter(n.into()))
}
pub fn approval_id() -> impl Strategy<Value = ApprovalId> {
    any::<u32>().prop_map(|n| ApprovalId::from_counter(n.into()))
}
pub fn time() -> impl Strategy<Value = MissionTime> {
    (0u64..10_000_000_000).prop_map(MissionTime::from_millis)
}
pub fn text() -> impl Strategy<Value = String> {
    // Any Unicode, including quotes, backslashes and control characters.
    ".{0,40}"
}
pub fn strat() -> impl Strategy<Value = cairn_proto::strategy::Strategy> {
    prop::sample::select(cairn_proto::strategy::Strategy::ALL.to_vec())
}
pub fn latlon() -> impl Strategy<Value = LatLon> {
    (-90.0..=90.0f64, -180.0..=180.0f64).prop_map(|(a, b)| LatLon::new(a, b))
}
pub fn geopoint() -> impl Strategy<Value = GeoPoint> {
    (latlon(), -400.0..9000.0f64, -100.0..2000.0f64)
        .prop_map(|(p, a, r)| GeoPoint::new(p.lat, p.lon, a, r))
}
pub fn polygon() -> impl Strategy<Value = GeoPolygon> {
    vec(latlon(), 3..12).prop_map(GeoPolygon::new)
}
pub fn distribution() -> impl Strategy<Value = StrategyDistribution> {
    prop::array::uniform5(0.001..1.0f64)
        .prop_map(|a| StrategyDistribution::from_array(a).normalized().unwrap())
}

pub fn telemetry() -> impl Strategy<Value = Telemetry> {
    (
        geopoint(),
        prop::array::uniform3(-30.0..30.0f64),
        0.0..360.0f64,
        0.0..=100.0f64,
        0.0..60.0f64,
        any::<bool>(),
        "[A-Z_]{1,12}",
        "[a-z_]{1,16}",
        option::of(task_id()),
        prop::sample::select(vec![
            GpsFix::NoFix,
            GpsFix::Fix2d,
            GpsFix::Fix3d,
            GpsFix::Rtk,
        ]),
        any::<bool>(),
    )
        .prop_map(
            |(position, v, h, b, volt, armed, fm, ms, task, fix, fs)| Telemetry {
                position,
                velocity_ned_m_s: v,
                heading_deg: h,
                battery_pct: b,
                battery_voltage_v: volt,
                armed,
                flight_mode: fm,
                mission_state: ms,
                current_task: task,
                gps_fix: fix,
                failsafe_active: fs,
            },
        )
}

pub fn clue_report() -> impl Strategy<Value = ClueReport> {
    (
        (clue_id(), drone(), time(), "[a-z_]{1,20}"),
        (prop::array::uniform4(0.0..640.0f64), 1u32..4096, 1u32..4096),
        (0.0..=1.0f64, geopoint(), 0.0..500.0f64),
        (
            option::of(text()),
            proptest::collection::btree_map(text(), text(), 0..4),
        ),
        option::of((vec(any::<u8>(), 0..256), 1u32..512, 1u32..512)),
        1u32..100,
    )
        .prop_map(
            |(
                (clue, drone, t, label),
                (b, iw, ih),
                (c_cv, position, err),
                (description, attributes),
                thumb,
                frames,
            )| ClueReport {
                clue,
                drone,
                detected_at: t,
                label,
                bbox: BoundingBox {
                    x: b[0],
                    y: b[1],
                    width: b[2],
                    height: b[3],
                    image_width: iw,
                    image_height: ih,
                },
                c_cv,
                position,
                error_radius_m: err,
                description,
                attributes,
                thumbnail: thumb.map(|(jpeg, width, height)| Thumbnail {
                    jpeg,
                    width,
                    height,
                }),
                frames,
            },
        )
}

pub fn speed() -> impl Strategy<Value = Option<f64>> {
    option::of(0.5..20.0f64)
}

pub fn task_kind() -> impl Strategy<Value = TaskKind> {
    let alt = 5.0..120.0f64;
    prop_oneof![
        (vec(geopoint(), 1..8), speed()).prop_map(|(waypoints, speed_m_s)| {
            TaskKind::WaypointPath {
                waypoints,
                speed_m_s,
            }
        }),
        (
            polygon(),
            1.0..200.0f64,
            0.0..360.0f64,
            any::<bool>(),
            alt.clone(),
            speed()
        )
            .prop_map(|(area, s, h, lawn, a, speed_m_s)| TaskKind::AreaSweep {
                area,
                pattern: if lawn {
                    SweepPattern::Lawnmower {
                        spacing_m: s,
                        heading_deg: h,
                    }
                } else {
                    SweepPattern::ExpandingSquare { spacing_m: s }
                },
                altitude_rel_m: a,
                speed_m_s,
            }),
        (latlon(), 1.0..500.0f64, alt.clone(), 0.0..10.0f64).prop_map(
            |(center, radius_m, altitude_rel_m, turns)| TaskKind::Orbit {
                center,
                radius_m,
                altitude_rel_m,
                turns
            }
        ),
        (
            vec(latlon(), 2..10),
            alt,
            vec(-50.0..50.0f64, 0..3),
            speed()
        )
            .prop_map(|(line, altitude_rel_m, offsets_m, speed_m_s)| {
                TaskKind::FollowLine {
                    line,
                    altitude_rel_m,
                    offsets_m,
                    speed_m_s,
                }
            }),
        option::of(0.0..3600.0f64).prop_map(|duration_s| TaskKind::Hold { duration_s }),
        Just(TaskKind::ReturnHome),
    ]
}

pub fn task_assignment() -> impl Strategy<Value = TaskAssignment> {
    (
        task_id(),
        drone(),
        task_kind(),
        any::<u8>(),
        option::of(strat()),
        text(),
        any::<bool>(),
    )
        .prop_map(
            |(task, drone, kind, priority, strategy, rationale, preempt)| TaskAssignment {
                task,
                drone,
                kind,
                priority,
                strategy,
                rationale,
                preempt,
            },
        )
}

pub fn task_status() -> impl Strategy<Value = TaskStatus> {
    let state = prop_oneof![
        Just(TaskState::Accepted),
        text().prop_map(|reason| TaskState::Rejected { reason }),
        Just(TaskState::Active),
        Just(TaskState::Completed),
        text().prop_map(|reason| TaskState::Aborted { reason }),
    ];
    (
        task_id(),
        drone(),
        state,
        0.0..=1.0f64,
        0.0..1e8f64,
        0.0..1e6f64,
    )
        .prop_map(|(task, drone, state, progress, area, dist)| TaskStatus {
            task,
            drone,
            state,
            progress,
            area_covered_m2: area,
            distance_flown_m: dist,
        })
}

pub fn approval_request() -> impl Strategy<Value = ApprovalRequest> {
    let subject = prop_oneof![
        (strat(), strat()).prop_map(|(from, to)| ApprovalSubject::StrategySwitch { from, to }),
        (vec(task_assignment(), 0..3), 0.0..600.0f64).prop_map(|(tasks, cost_minutes)| {
            ApprovalSubject::CostlyTasks {
                tasks,
                cost_minutes,
            }
        }),
        vec(text(), 0..4).prop_map(|concerns| ApprovalSubject::AdvocateConcern { concerns }),
        Just(ApprovalSubject::ConfirmClue),
    ];
    (
        approval_id(),
        option::of(clue_id()),
        subject,
        text(),
        text(),
        time(),
        option::of(time()),
    )
        .prop_map(
            |(approval, clue, subject, question, rationale, requested_at, deadline)| {
                ApprovalRequest {
                    approval,
                    clue,
                    subject,
                    question,
                    rationale,
                    requested_at,
                    deadline,
                }
            },
        )
}

pub fn operator_decision() -> impl Strategy<Value = OperatorDecision> {
    let verdict = prop_oneof![
        Just(Verdict::Approve),
        Just(Verdict::Reject),
        strat().prop_map(|strategy| Verdict::Modify { strategy })
    ];
    (approval_id(), verdict, text(), option::of(text()), time()).prop_map(
        |(approval, verdict, operator, note, decided_at)| OperatorDecision {
            approval,
            verdict,
            operator,
            note,
            decided_at,
        },
    )
}

pub fn belief_snapshot() -> impl Strategy<Value = BeliefSnapshot> {
    (distribution(), text(), any::<u64>()).prop_map(|(p, cause, revision)| BeliefSnapshot {
        entropy: p.normalized_entropy().min(1.0),
        probabilities: p,
        cause,
        revision,
    })
}

pub fn alert() -> impl Strategy<Value = Alert> {
    (
        prop::sample::select(vec![Severity::Info, Severity::Warning, Severity::Critical]),
        text(),
        text(),
        option::of(clue_id()),
        option::of(task_id()),
    )
        .prop_map(|(severity, source, text, clue, task)| Alert {
            severity,
            source,
            text,
            clue,
            task,
        })
}

pub fn briefing() -> impl Strategy<Value = MissionBriefing> {
    let weather = (
        prop::sample::select(vec![
            WeatherCondition::Clear,
            WeatherCondition::Cloudy,
            WeatherCondition::Rain,
            WeatherCondition::Snow,
            WeatherCondition::Fog,
            WeatherCondition::Storm,
        ]),
        -40.0..45.0f64,
        0.0..30.0f64,
        0.0..360.0f64,
    )
        .prop_map(
            |(condition, temperature_c, wind_speed_m_s, wind_from_deg)| Weather {
                condition,
                temperature_c,
                wind_speed_m_s,
                wind_from_deg,
            },
        );
    (
        mission(),
        ("[a-z_0-9]{1,16}", option::of(any::<u8>()), text()),
        geopoint(),
        0.0..10_000.0f64,
        weather,
        prop::sample::select(vec![
            Daylight::Day,
            Daylight::CivilTwilight,
            Daylight::Night,
        ]),
        text(),
        geopoint(),
        vec(drone(), 0..8),
        option::of(polygon()),
    )
        .prop_map(
            |(
                mission,
                (profile, age_years, description),
                lkp,
                minutes_since_lkp,
                weather,
                daylight,
                map_ref,
                home,
                drones,
                geofence,
            )| MissionBriefing {
                mission,
                subject: Subject {
                    profile,
                    age_years,
                    description,
                },
                lkp,
                minutes_since_lkp,
                weather,
                daylight,
                map_ref,
                home,
                drones,
                geofence,
            },
        )
}

pub fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        telemetry().prop_map(Message::Telemetry),
        clue_report().prop_map(Message::ClueReport),
        task_assignment().prop_map(Message::TaskAssignment),
        task_status().prop_map(Message::TaskStatus),
        approval_request().prop_map(Message::ApprovalRequest),
        operator_decision().prop_map(Message::OperatorDecision),
        belief_snapshot().prop_map(Message::BeliefSnapshot),
        alert().prop_map(Message::Alert),
        briefing().prop_map(Message::MissionBriefing),
        prop::sample::select(vec![
            MissionCommand::Start,
            MissionCommand::Pause,
            MissionCommand::Resume,
            MissionCommand::ReturnHome,
            MissionCommand::Land,
            MissionCommand::Abort
        ])
        .prop_map(Message::MissionCommand),
        (drone(), any::<bool>(), text()).prop_map(|(drone, online, reason)| Message::Presence(
            Presence {
                drone,
                online,
                reason
            }
        )),
        vec(any::<u128>().prop_map(MessageId::from_u128), 0..8)
            .prop_map(|messages| Message::Ack(Ack { messages })),
    ]
}

pub fn sender() -> impl Strategy<Value = NodeId> {
    prop_oneof![Just(NodeId::Gcs), drone().prop_map(NodeId::Drone)]
}

pub fn envelope() -> impl Strategy<Value = Envelope> {
    (
        any::<u128>(),
        sender(),
        any::<u64>(),
        time(),
        option::of(any::<u64>()),
        message(),
    )
        .prop_map(|(id, sender, seq, t, wall, message)| {
            let mut e = Envelope::new(MessageId::from_u128(id), sender, seq, t, message);
            e.wall_time_unix_ms = wall;
            e
        })
}
