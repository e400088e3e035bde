//! Property: random task streams (many leaving the fence or crossing the exclusion zone) and
//! random wind never take the simulated vehicle outside the envelope, including its stopping
//! margin. Lockstep with the simulator, so each case flies minutes of mission in well under a
//! second.

use cairn::{Lockstep, task};
use cairn_onboard::mission::MissionState;
use cairn_proto::{Message, MissionCommand, TaskKind};
use cairn_sim::config::Flavour;
use geo::{Contains, Distance, Euclidean, LineString, Polygon, coord};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Step {
    Path(Vec<(f64, f64, f64)>),
    Orbit(f64, f64, f64),
    Hold(f64),
    Resume,
}

fn step() -> impl Strategy<Value = Step> {
    let pt = (-600.0..600.0f64, -600.0..600.0f64, 0.0..200.0f64);
    prop_oneof![
        4 => prop::collection::vec(pt, 1..4).prop_map(Step::Path),
        1 => (-500.0..500.0f64, -500.0..500.0f64, 10.0..80.0f64).prop_map(|(e, n, r)| Step::Orbit(e, n, r)),
        1 => (1.0..20.0f64).prop_map(Step::Hold),
        1 => Just(Step::Resume),
    ]
}

fn rect(e0: f64, n0: f64, e1: f64, n1: f64) -> Polygon<f64> {
    Polygon::new(
        LineString::new(vec![
            coord! {x: e0, y: n0},
            coord! {x: e1, y: n0},
            coord! {x: e1, y: n1},
            coord! {x: e0, y: n1},
        ]),
        vec![],
    )
}

/// Flies one case; the first moment the vehicle or its stopping point leaves the envelope is
/// the error.
fn fly(
    px4: bool,
    wind: f64,
    wind_from: f64,
    gust: f64,
    seed: u64,
    steps: &[Step],
) -> Result<(), String> {
    let flavour = if px4 {
        Flavour::Px4
    } else {
        Flavour::ArduPilot
    };
    let mut h = Lockstep::new(
        flavour,
        |s| {
            s.wind.speed_mps = wind;
            s.wind.from_deg = wind_from;
            s.wind.gust_std_mps = gust;
            s.seed = seed;
        },
        |_, _| {},
    );
    // The same fence as cairn::test_safety, in its own ENU frame.
    let inclusion = rect(-400.0, -400.0, 400.0, 400.0);
    let exclusion = rect(150.0, -50.0, 250.0, 50.0);
    let max_alt = h.agent.config().safety.max_alt_rel_m;
    let env_cfg = h.agent.config().safety.clone();
    let stop = |v: f64| v * env_cfg.reaction_time_s + v * v / (2.0 * env_cfg.max_decel_m_s2);
    for (i, s) in steps.iter().enumerate() {
        let id = format!("p{i}");
        match s {
            Step::Path(p) => {
                let wps = p.iter().map(|(e, n, u)| h.geo.at(*e, *n, *u)).collect();
                h.send(task(
                    &id,
                    TaskKind::WaypointPath {
                        waypoints: wps,
                        speed_m_s: None,
                    },
                    i % 2 == 1,
                ));
            }
            Step::Orbit(e, n, r) => {
                let c = h.geo.at(*e, *n, 0.0).latlon();
                h.send(task(
                    &id,
                    TaskKind::Orbit {
                        center: c,
                        radius_m: *r,
                        altitude_rel_m: 30.0,
                        turns: 0.5,
                    },
                    false,
                ));
            }
            Step::Hold(d) => h.send(task(
                &id,
                TaskKind::Hold {
                    duration_s: Some(*d),
                },
                false,
            )),
            Step::Resume => h.send(Message::MissionCommand(MissionCommand::Resume)),
        }
        let mut violation = None;
        h.run_until(60.0, |h| {
            let t = h.truth();
            if t.landed {
                return false;
            }
            let c = coord! { x: t.enu.e, y: t.enu.n };
            let v = t.velocity_ned[0].hypot(t.velocity_ned[1]);
            let d = stop(v);
            let s = if v > 0.1 {
                coord! { x: c.x + t.velocity_ned[1] / v * d, y: c.y + t.velocity_ned[0] / v * d }
            } else {
                c
            };
            let inside =
                inclusion.contains(&c) && !exclusion.contains(&c) && t.enu.u <= max_alt + 1.0;
            // The envelope looks ahead by one check interval, so even the stopping point
            // never leaves the fence (a few centimetres of float slack at the edge).
            let stop_ok = (inclusion.contains(&s)
                || Euclidean.distance(&geo::Point(s), inclusion.exterior()) < 0.05)
                && !exclusion.contains(&s);
            if !(inside && stop_ok) {
                violation = Some(format!(
                    "step {i}: at {:?} v {v:.1} stop {s:?} state {:?}",
                    t.enu,
                    h.agent.mission_state()
                ));
                return true;
            }
            false
        });
        if let Some(v) = violation {
            return Err(format!("{flavour:?}: {v}"));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_tasks_and_wind_never_leave_the_envelope(
        px4 in any::<bool>(),
        wind in 0.0..9.0f64,
        wind_from in 0.0..360.0f64,
        gust in 0.0..2.0f64,
        seed in any::<u64>(),
        steps in prop::collection::vec(step(), 1..6),
    ) {
        let flown = fly(px4, wind, wind_from, gust, seed, &steps);
        prop_assert!(flown.is_ok(), "{}", flown.err().unwrap_or_default());
    }
}

/// A case the property found (CI, stop 25): ArduPilot in a near-limit 8.7 m/s wind from the
/// west-southwest, holding after a path along the east edge, drifted towards the fence.
#[test]
fn a_hold_near_the_east_edge_in_strong_wind_stays_inside() {
    let steps = [
        Step::Path(vec![
            (304.23200631395105, 254.86490821324068, 89.36526751146368),
            (340.0459128796, -296.39385910994895, 50.797882575151505),
            (111.8353161616518, -372.9032052032088, 174.44917907437767),
        ]),
        Step::Hold(5.17409134035604),
        Step::Resume,
        Step::Path(vec![(
            267.4841362892808,
            -228.5212229286477,
            132.94582830088373,
        )]),
        Step::Resume,
    ];
    let flown = fly(
        false,
        8.678160608088065,
        254.96578404897457,
        0.9270969639732863,
        4191866799334863447,
        &steps,
    );
    assert!(flown.is_ok(), "{}", flown.err().unwrap_or_default());
}

/// A deterministic edge case: a target right at the fence margin, downwind of a strong wind
/// blowing towards the fence. The vehicle must stop inside.
#[test]
fn strong_wind_towards_the_fence_edge_stays_inside() {
    for flavour in [Flavour::Px4, Flavour::ArduPilot] {
        let mut h = Lockstep::new(
            flavour,
            |s| {
                s.wind.speed_mps = 8.0;
                s.wind.from_deg = 180.0; // blowing north, towards the north edge at 400 m
                s.wind.gust_std_mps = 1.5;
            },
            |_, _| {},
        );
        h.send(task(
            "edge",
            TaskKind::WaypointPath {
                waypoints: vec![h.geo.at(0.0, 379.0, 30.0)],
                speed_m_s: Some(8.0),
            },
            false,
        ));
        let mut max_n: f64 = 0.0;
        h.run_until(150.0, |h| {
            max_n = max_n.max(h.truth().enu.n);
            false
        });
        assert!(
            max_n > 350.0,
            "{flavour:?} never got near the edge: {max_n:.0}"
        );
        assert!(max_n < 400.0, "{flavour:?} left the fence: {max_n:.1}");
        assert_ne!(h.agent.mission_state(), MissionState::Idle);
    }
}
