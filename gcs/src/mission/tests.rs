use cairn_kb::KnowledgeBase;
use cairn_proto::{
    DroneId, Envelope, Message, MessageId, MissionTime, NodeId, OperatorDecision, Presence,
    Strategy, TaskState, TaskStatus, Verdict,
};

use super::*;
use crate::planner::{PlannerConfig, RingDistances, SearchMap};

fn ctx() -> MissionContext {
    serde_json::from_str(include_str!("../../examples/lost_girl/briefing.json")).unwrap()
}

fn kb() -> KnowledgeBase {
    KnowledgeBase::embedded().unwrap()
}

fn mission(policy: UnattendedPolicy) -> MissionControl {
    mission_with(MissionConfig {
        unattended: policy,
        ..MissionConfig::default()
    })
}

/// The lost girl's map and the child's ISRID rings.
fn rocky_lake() -> (SearchMap, RingDistances) {
    let map = SearchMap::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../knowledge_base/scenarios/maps/rocky_lake.geojson"
    ))
    .unwrap();
    let rings = RingDistances {
        p25_m: 161.0,
        p50_m: 805.0,
        p75_m: 1448.0,
        p95_m: 3701.0,
    };
    (map, rings)
}

fn mission_with(cfg: MissionConfig) -> MissionControl {
    let (map, rings) = rocky_lake();
    MissionControl::embedded(
        ctx(),
        map,
        rings,
        PlannerConfig::default(),
        cfg,
        MissionTime::ZERO,
    )
    .unwrap()
}

/// The lost-girl scenario's clue `name` as its drone reports it.
fn clue(name: &str, n: u64) -> ClueReport {
    let kb = kb();
    let s = kb.scenario("lost_girl_rockies").unwrap();
    let c = s.clues.iter().find(|c| c.clue == name).unwrap();
    crate::scenario::clue_report(
        &ctx(),
        kb.clue(&c.clue).unwrap(),
        c.location,
        c.c_cv,
        c.inspection_minutes,
        n,
    )
}

/// A drone's sighting of a person lying on the shoreline (C_cv 0.95), its `n`-th clue.
fn person_sighting(n: u64) -> ClueReport {
    crate::scenario::clue_report(
        &ctx(),
        kb().clue("person_lying_shoreline").unwrap(),
        cairn_kb::LocationType::Shoreline,
        0.95,
        None,
        n,
    )
}

fn from_drone(id: u128, drone: &str, message: Message) -> Envelope {
    Envelope::new(
        MessageId::from_u128(id),
        NodeId::Drone(DroneId::new(drone).unwrap()),
        id as u64,
        MissionTime::ZERO,
        message,
    )
}

fn drain(mc: &mut MissionControl) -> Vec<(String, Envelope)> {
    std::iter::from_fn(|| mc.poll_outgoing()).collect()
}

fn decisions(mc: &MissionControl) -> Vec<(String, DecisionKind)> {
    mc.timeline()
        .iter()
        .filter_map(|e| match &e.kind {
            EventKind::ClueDecision {
                label, decision, ..
            } => Some((label.clone(), *decision)),
            _ => None,
        })
        .collect()
}

fn t(s: f64) -> MissionTime {
    MissionTime::from_secs_f64(s)
}

#[test]
fn start_assigns_one_region_task_per_drone_and_publishes_the_belief() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    assert_eq!(mc.active_strategy(), Strategy::Region);
    let out = drain(&mut mc);
    let tasks: Vec<&TaskAssignment> = out
        .iter()
        .filter_map(|(_, e)| match &e.message {
            Message::TaskAssignment(t) => Some(t),
            _ => None,
        })
        .collect();
    let mut drones: Vec<&DroneId> = tasks.iter().map(|t| &t.drone).collect();
    drones.sort();
    drones.dedup();
    assert_eq!(drones.len(), 7, "every drone gets a task: {tasks:?}");
    for (topic, e) in &out {
        if let Message::TaskAssignment(t) = &e.message {
            assert_eq!(topic, &format!("cairn/v1/lost-girl/{}/tasks", t.drone));
        }
    }
    assert!(
        out.iter()
            .any(|(topic, e)| topic == "cairn/v1/lost-girl/gcs/belief"
                && matches!(e.message, Message::BeliefSnapshot(_)))
    );
    // Distinct message ids: drones de-duplicate on them.
    let mut ids: Vec<MessageId> = out.iter().map(|(_, e)| e.id).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), out.len());
}

#[test]
fn doll_acts_in_region_irrelevant_clues_change_nothing() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    drain(&mut mc);
    let rev = mc.belief().revision();
    mc.handle(
        from_drone(1, "uav-1", Message::ClueReport(clue("spectacles", 1))),
        t(60.0),
    );
    assert_eq!(mc.belief().revision(), rev, "spectacles are ignored");
    mc.handle(
        from_drone(2, "uav-2", Message::ClueReport(clue("doll", 2))),
        t(120.0),
    );
    let d = decisions(&mc);
    let glasses = clue("spectacles", 1).label;
    assert!(d.contains(&(glasses, DecisionKind::Ignore)), "{d:?}");
    let doll = d.iter().find(|(l, _)| l == "doll").unwrap().1;
    assert!(
        matches!(doll, DecisionKind::Act | DecisionKind::ActAndNotify),
        "{d:?}"
    );
    assert!(mc.belief().revision() > rev, "the doll updates the belief");
    assert_eq!(mc.active_strategy(), Strategy::Region);
    assert!(mc.pending().next().is_none());
}

#[test]
fn red_hat_switch_waits_for_the_human_then_replans_to_waterways() {
    // Drones stay online without telemetry here: this test is about the approval.
    let mut mc = mission_with(MissionConfig {
        unattended: UnattendedPolicy::AlwaysWait,
        drone_timeout_s: 1e6,
        ..MissionConfig::default()
    });
    let start = drain(&mut mc);
    mc.handle(
        from_drone(1, "uav-3", Message::ClueReport(clue("red_hat_in_water", 1))),
        t(300.0),
    );
    assert!(
        mc.planner()
            .queue()
            .iter()
            .any(|t| matches!(t.state, crate::planner::QueueState::AwaitingHuman(_)))
    );
    let out = drain(&mut mc);
    let req = out
        .iter()
        .find_map(|(topic, e)| match &e.message {
            Message::ApprovalRequest(r) if topic.ends_with("/gcs/approval_requests") => Some(r),
            _ => None,
        })
        .expect("an approval request is published");
    assert_eq!(
        req.subject,
        ApprovalSubject::StrategySwitch {
            from: Strategy::Region,
            to: Strategy::Waterways
        }
    );
    assert_eq!(req.deadline, None, "always-wait sets no deadline");
    let waterways_before = mc.belief().get(Strategy::Waterways);
    // Waiting: time passes, nothing is decided for the human.
    mc.tick(t(10_000.0));
    assert_eq!(mc.pending().count(), 1);
    assert_eq!(mc.active_strategy(), Strategy::Region);
    assert_eq!(mc.belief().get(Strategy::Waterways), waterways_before);
    let id = req.approval.clone();
    drain(&mut mc);
    mc.decide(
        &id,
        OperatorDecision {
            approval: id.clone(),
            verdict: Verdict::Approve,
            operator: "ic".into(),
            note: None,
            decided_at: t(10_001.0),
        },
    )
    .unwrap();
    assert_eq!(mc.active_strategy(), Strategy::Waterways);
    assert!(mc.belief().get(Strategy::Waterways) > waterways_before);
    assert_eq!(mc.counts().human_decisions, 1);
    // The approved tasks leave the human queue and go to the next free drone.
    let q = mc.planner().queue();
    assert!(
        q.iter()
            .all(|t| !matches!(t.state, crate::planner::QueueState::AwaitingHuman(_)))
    );
    let out = drain(&mut mc);
    let first = out
        .iter()
        .chain(&start)
        .find_map(|(_, e)| match &e.message {
            Message::TaskAssignment(t) if t.drone.as_str() == "uav-3" => Some(t.clone()),
            _ => None,
        })
        .unwrap();
    mc.handle(
        from_drone(
            2,
            "uav-3",
            Message::TaskStatus(TaskStatus {
                task: first.task.clone(),
                drone: first.drone.clone(),
                state: TaskState::Completed,
                progress: 1.0,
                area_covered_m2: 10_000.0,
                distance_flown_m: 1_000.0,
            }),
        ),
        t(10_100.0),
    );
    let next = drain(&mut mc);
    assert!(
        next.iter().any(|(_, e)| matches!(&e.message,
            Message::TaskAssignment(t) if t.strategy == Some(Strategy::Waterways))),
        "the freed drone flies waterways: {next:?}"
    );
    assert!(
        mc.decide(
            &id,
            OperatorDecision {
                approval: id.clone(),
                verdict: Verdict::Approve,
                operator: "ic".into(),
                note: None,
                decided_at: t(10_002.0),
            }
        )
        .is_err(),
        "an approval is decided once"
    );
}

#[test]
fn unattended_policy_approves_after_the_deadline_only() {
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 30.0 });
    mc.handle(
        from_drone(1, "uav-3", Message::ClueReport(clue("red_hat_in_water", 1))),
        t(300.0),
    );
    assert_eq!(mc.pending().count(), 1);
    mc.tick(t(329.0));
    assert_eq!(mc.pending().count(), 1, "not before the deadline");
    mc.tick(t(330.5));
    assert_eq!(mc.pending().count(), 0);
    assert_eq!(mc.counts().unattended_decisions, 1);
    assert_eq!(mc.counts().human_decisions, 0);
    assert_eq!(mc.active_strategy(), Strategy::Waterways);
    assert!(mc.timeline().iter().any(|e| matches!(
        &e.kind,
        EventKind::ApprovalDecided { operator, .. } if operator == "unattended-policy"
    )));
}

#[test]
fn rejected_switch_keeps_the_strategy_and_drops_the_tasks() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    mc.handle(
        from_drone(1, "uav-3", Message::ClueReport(clue("red_hat_in_water", 1))),
        t(300.0),
    );
    let id = mc.pending().next().unwrap().request.approval.clone();
    let before = *mc.belief().distribution();
    mc.decide(
        &id,
        OperatorDecision {
            approval: id.clone(),
            verdict: Verdict::Reject,
            operator: "ic".into(),
            note: Some("hat blew in".into()),
            decided_at: t(301.0),
        },
    )
    .unwrap();
    assert_eq!(mc.active_strategy(), Strategy::Region);
    assert_eq!(*mc.belief().distribution(), before);
}

#[test]
fn duplicates_are_acked_again_but_handled_once() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    drain(&mut mc);
    let env = from_drone(7, "uav-2", Message::ClueReport(clue("doll", 1)));
    mc.handle(env.clone(), t(60.0));
    let first = drain(&mut mc);
    mc.handle(env.clone(), t(65.0));
    let second = drain(&mut mc);
    for out in [&first, &second] {
        assert!(
            out.iter()
                .any(|(topic, e)| topic == "cairn/v1/lost-girl/uav-2/acks"
                    && matches!(&e.message, Message::Ack(a) if a.messages == vec![env.id]))
        );
    }
    assert_eq!(second.len(), 1, "only the ack: {second:?}");
    assert_eq!(mc.counts().clues, 1);
    assert_eq!(mc.counts().duplicates, 1);
    assert_eq!(mc.clues().len(), 1);
    // The same clue id under a fresh message id (journal lost) is not assessed twice.
    mc.handle(
        from_drone(8, "uav-2", Message::ClueReport(clue("doll", 1))),
        t(70.0),
    );
    assert_eq!(decisions(&mc).len(), 1);
}

#[test]
fn lost_drone_task_is_reassigned_and_completion_replans() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    let out = drain(&mut mc);
    let assigned: Vec<TaskAssignment> = out
        .iter()
        .filter_map(|(_, e)| match &e.message {
            Message::TaskAssignment(t) => Some(t.clone()),
            _ => None,
        })
        .collect();
    let lost = assigned
        .iter()
        .find(|t| t.drone.as_str() == "uav-1")
        .unwrap();
    // uav-2 finishes its task: it gets a new one.
    let done = assigned
        .iter()
        .find(|t| t.drone.as_str() == "uav-2")
        .unwrap();
    mc.handle(
        from_drone(
            1,
            "uav-2",
            Message::TaskStatus(TaskStatus {
                task: done.task.clone(),
                drone: done.drone.clone(),
                state: TaskState::Completed,
                progress: 1.0,
                area_covered_m2: 50_000.0,
                distance_flown_m: 3_000.0,
            }),
        ),
        t(400.0),
    );
    let next = drain(&mut mc);
    assert!(
        next.iter().any(|(_, e)| matches!(&e.message,
            Message::TaskAssignment(t) if t.drone.as_str() == "uav-2" && t.task != done.task)),
        "{next:?}"
    );
    mc.handle(
        from_drone(
            2,
            "uav-1",
            Message::Presence(Presence {
                drone: DroneId::new("uav-1").unwrap(),
                online: false,
                reason: "last will".into(),
            }),
        ),
        t(410.0),
    );
    assert!(mc.timeline().iter().any(|e| matches!(
        &e.kind,
        EventKind::TaskReassigned { task, .. } if *task == lost.task
    )));
    // The lost drone's task goes to another drone once one frees up.
    let other = assigned
        .iter()
        .find(|t| t.drone.as_str() == "uav-3")
        .unwrap();
    mc.handle(
        from_drone(
            3,
            "uav-3",
            Message::TaskStatus(TaskStatus {
                task: other.task.clone(),
                drone: other.drone.clone(),
                state: TaskState::Completed,
                progress: 1.0,
                area_covered_m2: 50_000.0,
                distance_flown_m: 3_000.0,
            }),
        ),
        t(420.0),
    );
    let out = drain(&mut mc);
    let all_tasks: Vec<&TaskAssignment> = next
        .iter()
        .chain(&out)
        .filter_map(|(_, e)| match &e.message {
            Message::TaskAssignment(t) => Some(t),
            _ => None,
        })
        .collect();
    assert!(
        all_tasks
            .iter()
            .any(|t| t.task == lost.task && t.drone.as_str() != "uav-1"),
        "{all_tasks:?}"
    );
    assert!(all_tasks.iter().all(|t| t.drone.as_str() != "uav-1"));
}

#[test]
fn silent_drone_is_declared_lost_after_the_timeout() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    mc.tick(t(20.0));
    assert!(
        !mc.timeline()
            .iter()
            .any(|e| matches!(e.kind, EventKind::DroneLost { .. }))
    );
    mc.tick(t(31.0));
    let lost = mc
        .timeline()
        .iter()
        .filter(|e| matches!(e.kind, EventKind::DroneLost { .. }))
        .count();
    assert_eq!(lost, 7, "nobody has reported");
}

#[test]
fn config_errors_name_the_field() {
    let c = MissionConfig {
        coverage_interval_s: 0.0,
        ..MissionConfig::default()
    };
    assert!(
        c.validate()
            .unwrap_err()
            .to_string()
            .contains("coverage_interval_s")
    );
    let c = MissionConfig {
        unattended: UnattendedPolicy::ApproveAfter { after_s: -1.0 },
        ..MissionConfig::default()
    };
    assert!(c.validate().unwrap_err().to_string().contains("after_s"));
    let c: MissionConfig =
        toml::from_str("unattended = { policy = \"always_wait\" }\ndrone_timeout_s = 12.0")
            .unwrap();
    assert_eq!(c.unattended, UnattendedPolicy::AlwaysWait);
    assert_eq!(c.drone_timeout_s, 12.0);
}

#[test]
fn completed_coverage_lowers_the_searched_strategy() {
    let mut mc = mission_with(MissionConfig {
        unattended: UnattendedPolicy::AlwaysWait,
        drone_timeout_s: 1e6,
        ..MissionConfig::default()
    });
    let mut open: Vec<TaskAssignment> = Vec::new();
    let mut id = 100;
    let mut now = 0.0;
    let coverage = |mc: &MissionControl| {
        mc.belief().history().iter().find_map(|u| match u.cause {
            crate::belief::UpdateCause::Coverage { .. } => Some(u.clone()),
            _ => None,
        })
    };
    for _ in 0..300 {
        for (_, e) in drain(&mut mc) {
            if let Message::TaskAssignment(t) = e.message {
                open.push(t);
            }
        }
        if coverage(&mc).is_some() {
            break;
        }
        let Some(task) = open.pop() else { break };
        now += 15.0;
        id += 1;
        mc.handle(
            from_drone(
                id,
                task.drone.as_str(),
                Message::TaskStatus(TaskStatus {
                    task: task.task.clone(),
                    drone: task.drone.clone(),
                    state: TaskState::Completed,
                    progress: 1.0,
                    area_covered_m2: 100_000.0,
                    distance_flown_m: 4_000.0,
                }),
            ),
            t(now),
        );
        mc.tick(t(now + 1.0));
    }
    let u = coverage(&mc).expect("completed tasks reach the coverage threshold");
    let s = u.strategy.unwrap();
    assert!(u.gamma.unwrap() < 0.0);
    assert!(u.after.get(s) < u.before.get(s), "{u:?}");
    // The timeline report shows it with its cause.
    let md = mc.timeline_markdown();
    assert!(md.starts_with("| t (s) | event | why |"));
    assert!(
        md.contains("belief revision") && md.contains("finished task"),
        "{md}"
    );
    assert!(!md.contains('{'), "one sentence per event, no JSON: {md}");
}

#[test]
fn an_accepted_person_clue_ends_the_search() {
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 0.0 });
    assert!(mc.found().is_none());
    let report = person_sighting(1);
    let clue_id = report.clue.clone();
    mc.handle(
        from_drone(1, "uav-4", Message::ClueReport(report)),
        t(600.0),
    );
    mc.tick(t(601.0));
    assert_eq!(mc.found(), Some(&clue_id), "{:#?}", decisions(&mc));
    assert!(
        mc.timeline()
            .iter()
            .any(|e| matches!(&e.kind, EventKind::PersonFound { clue, .. } if *clue == clue_id))
    );
}

/// A person sighting ends the search only when the operator confirms it from the image: a
/// rejected sighting leaves the search running, a confirmed one ends it.
#[test]
fn the_operator_confirms_a_person_sighting_before_the_search_ends() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);

    let mut verdicts = [Verdict::Reject, Verdict::Approve].into_iter();
    for n in 1..=2u64 {
        let report = person_sighting(n);
        let clue_id = report.clue.clone();
        let at = 600.0 + 100.0 * n as f64;
        mc.handle(
            from_drone(n.into(), "uav-4", Message::ClueReport(report)),
            t(at),
        );
        mc.tick(t(at + 1_000.0));
        assert!(
            mc.found().is_none(),
            "nothing is found before the operator confirms"
        );
        let req = drain(&mut mc)
            .into_iter()
            .find_map(|(_, e)| match e.message {
                Message::ApprovalRequest(r) if r.clue.as_ref() == Some(&clue_id) => Some(r),
                _ => None,
            })
            .expect("the sighting is put to the operator");
        assert_eq!(req.subject, ApprovalSubject::ConfirmClue);
        let verdict = verdicts.next().unwrap();
        let approve = verdict == Verdict::Approve;
        mc.decide(
            &req.approval,
            OperatorDecision {
                approval: req.approval.clone(),
                verdict,
                operator: "ic".into(),
                note: None,
                decided_at: t(at + 1_001.0),
            },
        )
        .unwrap();
        if approve {
            assert_eq!(mc.found(), Some(&clue_id));
        } else {
            assert!(mc.found().is_none(), "a rejected sighting is not a find");
        }
    }
}

fn telemetry(state: &str, armed: bool, at: cairn_proto::GeoPoint) -> Message {
    Message::Telemetry(Telemetry {
        position: at,
        velocity_ned_m_s: [0.0; 3],
        heading_deg: 0.0,
        battery_pct: 61.0,
        battery_voltage_v: 15.2,
        armed,
        flight_mode: "AUTO.LAND".into(),
        mission_state: state.into(),
        current_task: None,
        gps_fix: cairn_proto::GpsFix::Fix3d,
        failsafe_active: false,
    })
}

fn events_of(mc: &MissionControl, f: impl Fn(&EventKind) -> bool) -> usize {
    mc.timeline().iter().filter(|e| f(&e.kind)).count()
}

/// A confirmed find ends the search: every drone is commanded home, the planner sends no more
/// tasks, each landing is recorded, and an agent that stops after landing stood down: a normal
/// end, not a loss.
#[test]
fn the_find_recalls_every_drone_and_a_landed_drone_that_stops_is_stood_down_not_lost() {
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 0.0 });
    let report = person_sighting(1);
    mc.handle(from_drone(1, "uav-4", Message::ClueReport(report)), t(10.0));
    drain(&mut mc);
    assert!(
        mc.recall_status().is_none(),
        "the search runs until the find"
    );
    mc.tick(t(11.0));
    assert!(mc.found().is_some());
    let out = drain(&mut mc);
    let drones = ctx().briefing.drones;
    for d in &drones {
        assert!(
            out.iter().any(
                |(topic, e)| topic == &format!("cairn/v1/lost-girl/{d}/commands")
                    && e.message == Message::MissionCommand(MissionCommand::ReturnHome)
            ),
            "{d} is recalled: {out:#?}"
        );
    }
    assert_eq!(
        events_of(&mc, |k| matches!(
            k,
            EventKind::SearchEnded {
                outcome: SearchOutcome::Found
            }
        )),
        1
    );
    let st = mc.recall_status().unwrap();
    assert_eq!(st.pending.len(), 7);
    assert!(!st.complete());

    let home = ctx().briefing.home;
    for (i, d) in drones.iter().enumerate() {
        let id = 100 + i as u128;
        // Still airborne on the way home: not landed yet.
        mc.handle(
            from_drone(id, d.as_str(), telemetry("returning_home", true, home)),
            t(20.0),
        );
        mc.handle(
            from_drone(id + 50, d.as_str(), telemetry("landed", true, home)),
            t(25.0),
        );
    }
    mc.tick(t(26.0));
    assert!(
        !drain(&mut mc)
            .iter()
            .any(|(_, e)| matches!(e.message, Message::TaskAssignment(_))),
        "no task goes out after the recall"
    );
    let st = mc.recall_status().unwrap();
    assert_eq!(st.landed.len(), 7, "{st:?}");
    assert!(st.complete());
    for (i, d) in drones.iter().enumerate() {
        let p = Presence {
            drone: d.clone(),
            online: false,
            reason: "agent stopped".into(),
        };
        mc.handle(
            from_drone(300 + i as u128, d.as_str(), Message::Presence(p)),
            t(28.0),
        );
    }
    mc.tick(t(2_000.0));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneLanded { .. })),
        7
    );
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneStoodDown { .. })),
        7
    );
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneLost { .. })),
        0,
        "{:#?}",
        mc.timeline()
    );
}

/// A drone that goes silent on its way home after the search was called off is lost, and the
/// recall is complete once the others have landed.
#[test]
fn a_drone_silent_on_the_way_home_is_lost_and_the_recall_completes_without_it() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    mc.end_search(
        SearchOutcome::CalledOff,
        "the time limit passed",
        t(3_600.0),
    );
    mc.end_search(SearchOutcome::CalledOff, "again", t(3_601.0));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::SearchEnded { .. })),
        1,
        "idempotent"
    );
    let home = ctx().briefing.home;
    let drones = ctx().briefing.drones;
    for (i, d) in drones
        .iter()
        .enumerate()
        .filter(|(_, d)| d.as_str() != "uav-2")
    {
        // Never took off (idle, disarmed) counts as down.
        let state = if i == 0 { "idle" } else { "landed" };
        mc.handle(
            from_drone(10 + i as u128, d.as_str(), telemetry(state, false, home)),
            t(3_650.0),
        );
    }
    mc.tick(t(3_660.0));
    let st = mc.recall_status().unwrap();
    assert_eq!(
        st.lost.iter().map(|d| d.as_str()).collect::<Vec<_>>(),
        ["uav-2"],
        "{st:?}"
    );
    assert_eq!(st.landed.len(), 6);
    assert!(st.complete());
}

#[test]
fn with_await_presence_a_drone_gets_no_task_until_it_is_heard() {
    let mut mc = mission_with(MissionConfig {
        await_presence: true,
        ..MissionConfig::default()
    });
    let tasks_to = |out: &[(String, Envelope)], drone: &str| {
        out.iter()
            .filter(|(t, e)| {
                t.ends_with(&format!("/{drone}/tasks"))
                    && matches!(e.message, Message::TaskAssignment(_))
            })
            .count()
    };
    mc.tick(MissionTime::from_millis(1_000));
    let out = drain(&mut mc);
    let any_task = out
        .iter()
        .any(|(_, e)| matches!(e.message, Message::TaskAssignment(_)));
    assert!(!any_task, "nobody has spoken yet: {out:?}");
    assert_eq!(
        events_of(&mc, |k| matches!(
            k,
            EventKind::TaskAssigned { .. } | EventKind::TaskReassigned { .. }
        )),
        0,
        "no task went out, none was taken back"
    );
    // Unheard drones are not "lost" by the silence timeout either.
    mc.tick(MissionTime::from_millis(120_000));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneLost { .. })),
        0
    );
    let d = DroneId::new("uav-1").unwrap();
    mc.handle(
        from_drone(
            1,
            "uav-1",
            Message::Presence(Presence {
                drone: d.clone(),
                online: true,
                reason: "agent started".into(),
            }),
        ),
        MissionTime::from_millis(121_000),
    );
    mc.tick(MissionTime::from_millis(122_000));
    let out = drain(&mut mc);
    assert!(tasks_to(&out, "uav-1") > 0, "uav-1 gets work once heard");
    assert_eq!(tasks_to(&out, "uav-2"), 0, "uav-2 is still unheard");
    let online = mc
        .timeline()
        .iter()
        .find(|e| matches!(&e.kind, EventKind::DroneOnline { drone } if drone == &d));
    assert_eq!(online.map(|e| e.rationale.as_str()), Some("first heard"));
}

#[test]
fn a_drone_still_out_after_the_recall_timeout_is_reported_overdue_once() {
    let mut mc = mission_with(MissionConfig {
        recall_timeout_s: 300.0,
        drone_timeout_s: 1e6,
        ..MissionConfig::default()
    });
    mc.end_search(
        SearchOutcome::CalledOff,
        "operator ended the mission",
        MissionTime::from_millis(60_000),
    );
    mc.tick(MissionTime::from_millis(300_000));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneOverdue { .. })),
        0
    );
    mc.tick(MissionTime::from_millis(361_000));
    let n = mc.context().briefing.drones.len();
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneOverdue { .. })),
        n,
        "every drone still out is reported"
    );
    let r = mc.recall_status().unwrap();
    assert_eq!(r.overdue.len(), n);
    assert!(!r.complete());
    mc.tick(MissionTime::from_millis(400_000));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneOverdue { .. })),
        n,
        "once each"
    );
}

#[test]
fn ablate_clue_updates_keeps_the_belief_and_plan_but_still_confirms_a_find() {
    for ablate in [false, true] {
        let mut mc = mission_with(MissionConfig {
            unattended: UnattendedPolicy::AlwaysWait,
            drone_timeout_s: 1e6,
            ablate_clue_updates: ablate,
            ..MissionConfig::default()
        });
        drain(&mut mc);
        let rev = mc.belief().revision();
        mc.handle(
            from_drone(1, "uav-2", Message::ClueReport(clue("doll", 1))),
            t(60.0),
        );
        mc.handle(
            from_drone(2, "uav-3", Message::ClueReport(clue("red_hat_in_water", 2))),
            t(120.0),
        );
        // Both clues are received and assessed either way.
        assert_eq!(mc.counts().clues, 2);
        assert_eq!(decisions(&mc).len(), 2);
        if ablate {
            assert_eq!(mc.belief().revision(), rev, "no clue moves the belief");
            assert_eq!(mc.pending().count(), 0, "no switch is put to the operator");
            assert_eq!(mc.active_strategy(), Strategy::Region);
        } else {
            assert!(mc.belief().revision() > rev, "the doll updates the belief");
            assert_eq!(mc.pending().count(), 1, "the red hat asks for a switch");
        }
        // A sighting of the person still goes to the operator, and confirming it ends the search.
        drain(&mut mc);
        mc.handle(
            from_drone(3, "uav-1", Message::ClueReport(person_sighting(3))),
            t(180.0),
        );
        let ask = mc
            .pending()
            .find(|p| matches!(p.request.subject, ApprovalSubject::ConfirmClue))
            .map(|p| p.request.approval.clone())
            .expect("the find is put to the operator");
        if ablate {
            assert_eq!(mc.belief().revision(), rev, "the sighting does not either");
        }
        mc.decide(
            &ask,
            OperatorDecision {
                approval: ask.clone(),
                verdict: Verdict::Approve,
                operator: "ic".into(),
                note: None,
                decided_at: t(200.0),
            },
        )
        .unwrap();
        assert!(
            mc.found().is_some(),
            "ablate {ablate}: the find ends the search"
        );
    }
}

/// Completes the planner's tasks one by one (as in the coverage test above) and says whether
/// coverage reached the belief as negative evidence.
fn coverage_reaches_the_belief(cfg: MissionConfig) -> bool {
    let mut mc = mission_with(cfg);
    let mut open: Vec<TaskAssignment> = Vec::new();
    let mut id = 100;
    let mut now = 0.0;
    let covered = |mc: &MissionControl| {
        mc.belief()
            .history()
            .iter()
            .any(|u| matches!(u.cause, crate::belief::UpdateCause::Coverage { .. }))
    };
    for _ in 0..300 {
        for (_, e) in drain(&mut mc) {
            if let Message::TaskAssignment(t) = e.message {
                open.push(t);
            }
        }
        if covered(&mc) {
            return true;
        }
        let Some(task) = open.pop() else { break };
        now += 15.0;
        id += 1;
        mc.handle(
            from_drone(
                id,
                task.drone.as_str(),
                Message::TaskStatus(TaskStatus {
                    task: task.task.clone(),
                    drone: task.drone.clone(),
                    state: TaskState::Completed,
                    progress: 1.0,
                    area_covered_m2: 100_000.0,
                    distance_flown_m: 4_000.0,
                }),
            ),
            t(now),
        );
        mc.tick(t(now + 1.0));
    }
    covered(&mc)
}

#[test]
fn ablate_negative_evidence_keeps_coverage_out_of_the_belief() {
    let base = MissionConfig {
        unattended: UnattendedPolicy::AlwaysWait,
        drone_timeout_s: 1e6,
        ..MissionConfig::default()
    };
    assert!(coverage_reaches_the_belief(base.clone()));
    assert!(!coverage_reaches_the_belief(MissionConfig {
        ablate_negative_evidence: true,
        ..base
    }));
}

#[test]
fn the_ablation_switches_are_off_by_default_and_not_written_unless_on() {
    let d = MissionConfig::default();
    assert!(!d.ablate_clue_updates && !d.ablate_negative_evidence);
    let toml = toml::to_string(&d).unwrap();
    assert!(!toml.contains("ablate"), "{toml}");
    let on: MissionConfig =
        toml::from_str("ablate_clue_updates = true\nablate_negative_evidence = true\n").unwrap();
    assert!(on.ablate_clue_updates && on.ablate_negative_evidence);
}

/// A model the mission core must never call itself: its calls are the shell's to make.
struct ShellOnly;

impl crate::reasoner::Reasoner for ShellOnly {
    fn name(&self) -> String {
        "scripted-model".into()
    }

    fn complete(
        &self,
        _req: &crate::reasoner::StageRequest<'_>,
    ) -> Result<String, crate::reasoner::ReasonerError> {
        panic!("the mission core called the model inline")
    }
}

fn model_mission() -> MissionControl {
    let (map, rings) = rocky_lake();
    MissionControl::embedded_with(
        ctx(),
        map,
        rings,
        PlannerConfig::default(),
        MissionConfig {
            unattended: UnattendedPolicy::AlwaysWait,
            drone_timeout_s: 1e6,
            ..MissionConfig::default()
        },
        MissionTime::ZERO,
        std::sync::Arc::new(ShellOnly),
    )
    .unwrap()
}

/// Answers every call the core hands out with `answer(call)` until the clue is decided;
/// returns the inputs applied (for a replay).
fn answer_all(
    mc: &mut MissionControl,
    at: MissionTime,
    answer: impl Fn(&crate::pipeline::job::ModelCall) -> Result<String, crate::reasoner::ReasonerError>,
) -> Vec<MissionInput> {
    let mut inputs = Vec::new();
    for _ in 0..50 {
        let calls = mc.take_model_calls();
        if calls.is_empty() {
            break;
        }
        for c in calls {
            let input = MissionInput::ModelAnswer(crate::pipeline::job::ModelAnswer {
                clue: c.clue.clone(),
                seq: c.seq,
                result: answer(&c),
                elapsed_ms: 2000,
            });
            mc.apply(&input, at).unwrap();
            inputs.push(input);
        }
    }
    inputs
}

#[test]
fn a_model_reasons_beside_the_mission_and_a_timeout_falls_back_to_the_rules() {
    let mut mc = model_mission();
    drain(&mut mc);
    let hat = clue("red_hat_in_water", 1);
    mc.handle(
        from_drone(1, "uav-3", Message::ClueReport(hat.clone())),
        t(300.0),
    );
    // Nothing is decided yet: the core made its first call and carries on.
    assert!(decisions(&mc).is_empty());
    let waiting = mc.reasoning();
    assert_eq!(waiting.len(), 1);
    assert_eq!(waiting[0].0, hat.clue);
    mc.tick(t(310.0));
    mc.handle(
        from_drone(
            2,
            "uav-1",
            Message::Presence(Presence {
                drone: DroneId::new("uav-1").unwrap(),
                online: true,
                reason: "test".into(),
            }),
        ),
        t(311.0),
    );
    assert!(decisions(&mc).is_empty(), "still reasoning");
    // An answer to no call is refused and changes nothing.
    let stray = MissionInput::ModelAnswer(crate::pipeline::job::ModelAnswer {
        clue: hat.clue.clone(),
        seq: 99,
        result: Ok("{}".into()),
        elapsed_ms: 1,
    });
    assert!(matches!(
        mc.apply(&stray, t(312.0)),
        Err(MissionError::Refused(_))
    ));
    // Every call times out: each stage is the deterministic reasoner's, and the decision is
    // the one the rules take (the operator is asked to switch Region→Waterways).
    answer_all(&mut mc, t(320.0), |_| {
        Err(crate::reasoner::ReasonerError::Timeout(2000))
    });
    assert!(mc.reasoning().is_empty());
    assert_eq!(
        decisions(&mc),
        vec![(hat.label.clone(), DecisionKind::AskHuman)]
    );
    let a = mc.assessment(&hat.clue).expect("assessed");
    let asked: Vec<_> = a.stages.iter().filter(|s| s.backend.is_some()).collect();
    assert!(asked.len() >= 6, "stages 3-6 asked the model: {asked:?}");
    for s in asked {
        assert_eq!(s.source, crate::pipeline::OutputSource::Fallback, "{s:?}");
        assert_eq!(s.backend.as_deref(), Some("scripted-model"));
        assert_eq!(s.elapsed_ms, Some(2000));
        assert!(matches!(
            &s.attempts[0].outcome,
            crate::pipeline::AttemptOutcome::Failed { error } if error.contains("timed out")
        ));
    }
    let out = drain(&mut mc);
    assert!(out.iter().any(|(_, e)| matches!(
        &e.message,
        Message::ApprovalRequest(r) if r.subject == ApprovalSubject::StrategySwitch {
            from: Strategy::Region,
            to: Strategy::Waterways
        }
    )));
}

#[test]
fn model_answers_are_taken_checked_and_replay_to_the_same_assessment() {
    // What the rules answer for each stage is a valid model answer.
    let mut rules = mission(UnattendedPolicy::AlwaysWait);
    let hat = clue("red_hat_in_water", 1);
    rules.handle(
        from_drone(1, "uav-3", Message::ClueReport(hat.clone())),
        t(300.0),
    );
    let by_rules = rules.assessment(&hat.clue).unwrap().clone();
    let rules_answer = |stage: cairn_kb::Stage| {
        by_rules
            .stages
            .iter()
            .find(|s| s.stage == stage && s.source == crate::pipeline::OutputSource::Deterministic)
            .map(|s| s.output.to_string())
    };
    let persona =
        r#"{"vote":"approve","concerns":[],"rationale":"no hazard to people below","cited":[]}"#;
    let script = |c: &crate::pipeline::job::ModelCall| {
        // The first relevance answer is not JSON: the stage is asked again.
        if c.stage == cairn_kb::Stage::Relevance && c.seq == 0 {
            return Ok("I think it is relevant.".to_owned());
        }
        Ok(rules_answer(c.stage).unwrap_or_else(|| persona.to_owned()))
    };
    let mut live = model_mission();
    let env = from_drone(1, "uav-3", Message::ClueReport(hat.clone()));
    live.handle(env.clone(), t(300.0));
    let answers = answer_all(&mut live, t(305.0), script);
    let a = live.assessment(&hat.clue).expect("assessed").clone();
    assert_eq!(a.decision.kind, by_rules.decision.kind);
    assert_eq!(a.plan.strategy, by_rules.plan.strategy);
    let relevance = a
        .stages
        .iter()
        .find(|s| s.stage == cairn_kb::Stage::Relevance)
        .unwrap();
    assert_eq!(relevance.source, crate::pipeline::OutputSource::Model);
    assert_eq!(relevance.attempts.len(), 2, "{relevance:?}");
    assert!(matches!(
        relevance.attempts[0].outcome,
        crate::pipeline::AttemptOutcome::Invalid { .. }
    ));
    assert_eq!(a.counts.regenerations, 1);
    assert_eq!(relevance.elapsed_ms, Some(4000), "both attempts' time");
    // A fresh core fed the same inputs (a restart's journal) ends in the same place
    // without asking anyone.
    let mut again = model_mission();
    again.handle(env, t(300.0));
    for i in &answers {
        again.apply(i, t(305.0)).unwrap();
    }
    assert_eq!(again.assessment(&hat.clue), Some(&a));
    assert!(again.reasoning().is_empty());
}

#[test]
fn a_drone_heard_again_after_the_recall_is_sent_home_again() {
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 0.0 });
    mc.handle(
        from_drone(1, "uav-4", Message::ClueReport(person_sighting(1))),
        t(10.0),
    );
    mc.tick(t(11.0));
    assert!(mc.found().is_some());
    drain(&mut mc);
    // Every drone goes silent past the timeout (uav-2 missed the recall in a radio gap) and
    // is marked lost; then uav-2 is heard again, still flying.
    mc.tick(t(60.0));
    drain(&mut mc);
    let home = ctx().briefing.home;
    mc.handle(
        from_drone(500, "uav-2", telemetry("searching", true, home)),
        t(90.0),
    );
    let out = drain(&mut mc);
    let recalled = |d: &str| {
        out.iter().any(|(topic, e)| {
            topic == &format!("cairn/v1/lost-girl/{d}/commands")
                && e.message == Message::MissionCommand(MissionCommand::ReturnHome)
        })
    };
    assert!(recalled("uav-2"), "{out:#?}");
    assert!(!recalled("uav-3"), "only the drone heard again");
    // A landed drone heard again is not sent home again.
    mc.handle(
        from_drone(501, "uav-2", telemetry("landed", false, home)),
        t(95.0),
    );
    mc.tick(t(200.0));
    drain(&mut mc);
    mc.handle(
        from_drone(502, "uav-2", telemetry("landed", false, home)),
        t(201.0),
    );
    let out = drain(&mut mc);
    assert!(
        !out.iter()
            .any(|(_, e)| e.message == Message::MissionCommand(MissionCommand::ReturnHome))
    );
}

#[test]
fn the_recall_goes_out_again_every_30_s_to_drones_still_out() {
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 0.0 });
    let home = ctx().briefing.home;
    mc.handle(
        from_drone(1, "uav-4", Message::ClueReport(person_sighting(1))),
        t(10.0),
    );
    mc.tick(t(11.0));
    assert!(mc.found().is_some());
    drain(&mut mc);
    let recalled = |out: &[(String, Envelope)], d: &str| {
        out.iter().any(|(topic, e)| {
            topic == &format!("cairn/v1/lost-girl/{d}/commands")
                && e.message == Message::MissionCommand(MissionCommand::ReturnHome)
        })
    };
    // uav-2 is heard, still searching (it missed the recall in a gap too short to be lost).
    mc.handle(
        from_drone(500, "uav-2", telemetry("searching", true, home)),
        t(20.0),
    );
    mc.tick(t(30.0));
    let out = drain(&mut mc);
    assert!(!recalled(&out, "uav-2"), "not before 30 s");
    mc.handle(
        from_drone(501, "uav-2", telemetry("searching", true, home)),
        t(40.0),
    );
    mc.tick(t(42.0));
    let out = drain(&mut mc);
    assert!(recalled(&out, "uav-2"), "{out:#?}");
    // Once it has landed it is not sent home again.
    mc.handle(
        from_drone(502, "uav-2", telemetry("landed", false, home)),
        t(50.0),
    );
    mc.tick(t(73.0));
    let out = drain(&mut mc);
    assert!(!recalled(&out, "uav-2"), "{out:#?}");
}

/// Issue 18: `after_s = 1e300` passed validation, and the approval deadline
/// (`at + after_s * 1000` in u64 milliseconds) overflowed. Now refused at load naming the
/// field and the range (config and `--policy approve-after:SECS`), and the deadline saturates.
#[test]
fn an_unattended_wait_beyond_a_day_is_refused_and_its_deadline_never_overflows() {
    for after_s in [1e300, 86_401.0, f64::INFINITY, f64::NAN, -1.0] {
        let c = MissionConfig {
            unattended: UnattendedPolicy::ApproveAfter { after_s },
            ..MissionConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(
            e.contains("mission.unattended.after_s") && e.contains("[0, 86400] s"),
            "{after_s}: {e}"
        );
    }
    let e = crate::serve::parse_policy("approve-after:1e300")
        .unwrap_err()
        .to_string();
    assert!(e.contains("[0, 86400] s"), "{e}");
    assert_eq!(
        crate::serve::parse_policy("approve-after:86400"),
        Ok(UnattendedPolicy::ApproveAfter { after_s: 86_400.0 })
    );
    // The second line: an unvalidated value saturates instead of overflowing.
    let mut mc = mission(UnattendedPolicy::ApproveAfter { after_s: 30.0 });
    let at = MissionTime::from_millis(5_000);
    assert_eq!(mc.deadline(at), Some(MissionTime::from_millis(35_000)));
    mc.cfg.unattended = UnattendedPolicy::ApproveAfter { after_s: 1e300 };
    assert_eq!(mc.deadline(at), Some(MissionTime::from_millis(u64::MAX)));
}

/// uav-2's clue report `c` as it arrives on its topic, stamped `stamp_s` on uav-2's clock.
fn uav2_clue(id: u128, stamp_s: f64, c: ClueReport) -> MissionInput {
    let env = Envelope {
        mission_time: t(stamp_s),
        ..from_drone(id, "uav-2", Message::ClueReport(c))
    };
    MissionInput::Envelope {
        topic: "cairn/v1/lost-girl/uav-2/clues".into(),
        payload: String::from_utf8(cairn_proto::encode(&env)).unwrap(),
    }
}

#[test]
fn a_drone_envelope_stamped_behind_the_window_is_refused_not_acked_and_counted() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    drain(&mut mc);
    // uav-2's clock (its flight controller's, from its boot) reads 5,000 s at our 60 s.
    mc.apply(&uav2_clue(1, 5_000.0, clue("doll", 1)), t(60.0))
        .unwrap();
    assert_eq!(mc.counts().clues, 1);
    drain(&mut mc);
    // Twenty minutes on, a report stamped back then: refused, not acked, not assessed.
    let late = uav2_clue(2, 5_000.0, clue("doll", 2));
    let e = mc.apply(&late, t(1_300.0)).unwrap_err().to_string();
    assert!(e.contains("1240.0 s behind uav-2's clock"), "{e}");
    assert!(e.contains("stale or replayed"), "{e}");
    assert_eq!(mc.counts().stale, 1);
    assert_eq!(mc.counts().clues, 1);
    assert!(drain(&mut mc).is_empty(), "a stale envelope is not acked");
    // The drone sends it again, stamped afresh: taken and acked.
    mc.apply(&uav2_clue(2, 6_240.0, clue("doll", 2)), t(1_300.0))
        .unwrap();
    assert_eq!(mc.counts().clues, 2);
    assert!(drain(&mut mc).iter().any(|(topic, e)| topic.ends_with("uav-2/acks")
        && matches!(&e.message, Message::Ack(a) if a.messages == vec![MessageId::from_u128(2)])));
    // The window is configured in [mission], and checked.
    let bad = MissionConfig {
        stale_after_s: 0.0,
        ..MissionConfig::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("mission.stale_after_s"), "{e}");
}

/// A mission whose coverage and drone timeouts stay out of the way of the timer under test.
fn quiet_mission(policy: UnattendedPolicy, recall_timeout_s: f64) -> MissionControl {
    mission_with(MissionConfig {
        unattended: policy,
        coverage_interval_s: 3_600.0,
        drone_timeout_s: 1e6,
        recall_timeout_s,
        ..MissionConfig::default()
    })
}

#[test]
fn the_approval_timer_is_due_exactly_at_the_unattended_deadline_and_not_a_millisecond_before() {
    let mut mc = quiet_mission(UnattendedPolicy::ApproveAfter { after_s: 30.0 }, 900.0);
    assert_eq!(mc.next_deadline(), (MissionTimer::Coverage, t(3_600.0)));
    mc.handle(
        from_drone(1, "uav-3", Message::ClueReport(clue("red_hat_in_water", 1))),
        t(300.0),
    );
    assert_eq!(mc.pending().count(), 1);
    assert_eq!(mc.next_deadline(), (MissionTimer::Approval, t(330.0)));
    assert_eq!(mc.poll_timeout(), t(330.0));
    drain(&mut mc);
    let events = mc.timeline().len();
    // A shell that wakes early: the timeout changes nothing.
    mc.tick(MissionTime::from_millis(329_999));
    assert_eq!(mc.pending().count(), 1);
    assert!(drain(&mut mc).is_empty());
    assert_eq!(mc.timeline().len(), events);
    assert_eq!(mc.next_deadline(), (MissionTimer::Approval, t(330.0)));
    // At the deadline the policy decides.
    mc.tick(mc.poll_timeout());
    assert_eq!(mc.pending().count(), 0);
    assert_eq!(mc.counts().unattended_decisions, 1);
    assert_eq!(mc.active_strategy(), Strategy::Waterways);
    let (timer, _) = mc.next_deadline();
    assert_ne!(timer, MissionTimer::Approval, "nothing is waiting any more");
    assert!(
        mc.deadlines()
            .iter()
            .any(|&(timer, at)| timer == MissionTimer::Approval && at.is_none())
    );
}

#[test]
fn the_recall_timer_sends_home_again_every_30_s_and_then_reports_the_drones_still_out() {
    let mut mc = quiet_mission(UnattendedPolicy::ApproveAfter { after_s: 0.0 }, 100.0);
    mc.handle(
        from_drone(1, "uav-4", Message::ClueReport(person_sighting(1))),
        t(10.0),
    );
    // The find waits for its confirmation, due at once under `approve-after:0`.
    assert_eq!(mc.next_deadline(), (MissionTimer::Approval, t(10.0)));
    mc.tick(mc.poll_timeout());
    assert!(mc.found().is_some());
    drain(&mut mc);
    let recalls = |out: &[(String, Envelope)]| {
        out.iter()
            .filter(|(_, e)| e.message == Message::MissionCommand(MissionCommand::ReturnHome))
            .count()
    };
    assert_eq!(mc.next_deadline(), (MissionTimer::RecallResend, t(40.0)));
    mc.tick(MissionTime::from_millis(39_999));
    assert_eq!(recalls(&drain(&mut mc)), 0, "not a millisecond early");
    // A shell waking at each deadline: re-sends at 40, 70 and 100 s, overdue at 110 s.
    let mut woke = Vec::new();
    while mc.poll_timeout() <= t(110.0) {
        let (timer, at) = mc.next_deadline();
        mc.tick(at);
        woke.push((timer, at, recalls(&drain(&mut mc))));
    }
    assert_eq!(
        woke,
        vec![
            (MissionTimer::RecallResend, t(40.0), 7),
            (MissionTimer::RecallResend, t(70.0), 7),
            (MissionTimer::RecallResend, t(100.0), 7),
            (MissionTimer::RecallOverdue, t(110.0), 0),
        ]
    );
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneOverdue { .. })),
        7
    );
    // Each drone is reported once: the overdue timer is spent, the re-send goes on.
    assert!(
        mc.deadlines()
            .iter()
            .any(|&(timer, at)| timer == MissionTimer::RecallOverdue && at.is_none())
    );
    assert_eq!(mc.next_deadline(), (MissionTimer::RecallResend, t(130.0)));
}

#[test]
fn a_silent_drone_is_due_to_be_lost_one_millisecond_past_its_timeout() {
    let mut mc = mission_with(MissionConfig {
        coverage_interval_s: 3_600.0,
        drone_timeout_s: 30.0,
        ..MissionConfig::default()
    });
    // Every drone was last heard at the start: silent *more* than 30 s from 30.001 s.
    assert_eq!(
        mc.next_deadline(),
        (MissionTimer::DroneSilence, MissionTime::from_millis(30_001))
    );
    mc.tick(t(30.0));
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneLost { .. })),
        0
    );
    mc.tick(mc.poll_timeout());
    assert_eq!(
        events_of(&mc, |k| matches!(k, EventKind::DroneLost { .. })),
        7
    );
    assert_eq!(mc.next_deadline(), (MissionTimer::Coverage, t(3_600.0)));
}

#[test]
fn each_timer_deadline_is_the_first_millisecond_its_check_holds() {
    // `f64` seconds put a naive `from + after_s` a millisecond off (0.1 + 10.0 - 0.1 < 10).
    for from_ms in [0, 1, 100, 333, 12_345, 86_400_123, 3_000_000_007] {
        let from = MissionTime::from_millis(from_ms);
        for after_s in [0.0, 0.001, 0.1, 0.3, 10.0, 29.9, 30.0, 900.0, 86_400.0] {
            for strict in [false, true] {
                let at = first_elapsed(from, after_s, strict);
                assert!(
                    elapsed(from, at, after_s, strict),
                    "{from_ms} {after_s} {strict}"
                );
                let before = MissionTime::from_millis(at.as_millis().saturating_sub(1));
                assert!(
                    at == from || !elapsed(from, before, after_s, strict),
                    "{from_ms} {after_s} {strict}: due at {at:?} already"
                );
            }
        }
    }
}

#[test]
fn a_drone_clock_stepping_ahead_beyond_the_window_is_followed_and_counted() {
    let mut mc = mission(UnattendedPolicy::AlwaysWait);
    drain(&mut mc);
    mc.apply(&uav2_clue(1, 5_000.0, clue("doll", 1)), t(60.0))
        .unwrap();
    // A second later uav-2's clock reads 1,000 s further on: taken, and followed.
    mc.apply(&uav2_clue(2, 6_001.0, clue("doll", 2)), t(61.0))
        .unwrap();
    assert_eq!(mc.counts().clues, 2);
    assert_eq!(mc.counts().clock_steps, 1);
    assert_eq!(mc.counts().stale, 0);
    // A report stamped by the clock it had before is now behind the window.
    let e = mc
        .apply(&uav2_clue(3, 5_002.0, clue("doll", 3)), t(62.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("stale or replayed"), "{e}");
    assert_eq!(mc.counts().stale, 1);
}
