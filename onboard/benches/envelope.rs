//! Issue 4 target: one target against a 200-vertex inclusion polygon and 20 exclusion zones
//! in under 20 µs. Run: `cargo bench -p cairn-onboard --bench envelope`.

use cairn_onboard::safety::{SafetyConfig, SafetyEnvelope};
use cairn_onboard::vehicle_state::{
    Flavour, FlightMode, LandedState, TelemetryUpdate, VehicleState,
};
use cairn_proto::{Enu, EnuFrame, GeoPoint, GeoPolygon, GpsFix, MissionTime};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

const HOME: GeoPoint = GeoPoint::new(40.3428, -105.6836, 2900.0, 0.0);

fn envelope() -> SafetyEnvelope {
    let f = EnuFrame::new(HOME);
    let ll = |e: f64, n: f64| f.enu_to_latlon(&Enu::new(e, n, 0.0));
    // A wobbly 200-vertex ring of radius ~1500 m.
    let inclusion = GeoPolygon::new(
        (0..200)
            .map(|i| {
                let a = i as f64 / 200.0 * std::f64::consts::TAU;
                let r = 1500.0 + 100.0 * (5.0 * a).sin();
                ll(r * a.cos(), r * a.sin())
            })
            .collect(),
    );
    // 20 hexagonal exclusion zones on a ring of radius 800 m.
    let exclusion = (0..20)
        .map(|k| {
            let a = k as f64 / 20.0 * std::f64::consts::TAU;
            let (cx, cy) = (800.0 * a.cos(), 800.0 * a.sin());
            GeoPolygon::new(
                (0..6)
                    .map(|j| {
                        let b = j as f64 / 6.0 * std::f64::consts::TAU;
                        ll(cx + 60.0 * b.cos(), cy + 60.0 * b.sin())
                    })
                    .collect(),
            )
        })
        .collect();
    let cfg = SafetyConfig {
        inclusion: vec![inclusion],
        exclusion,
        ..SafetyConfig::default()
    };
    cfg.validate("safety").expect("valid bench config");
    SafetyEnvelope::new(cfg, HOME)
}

fn bench(c: &mut Criterion) {
    let env = envelope();
    let f = EnuFrame::new(HOME);
    // Along bearing 81° from home: between two exclusion zones, so the path is clear too.
    let (ux, uy) = (81f64.to_radians().cos(), 81f64.to_radians().sin());
    let mut target = f.to_geo(&Enu::new(1100.0 * ux, 1100.0 * uy, 40.0));
    target.alt_rel_m = 40.0;
    assert!(env.check_target(&target).target().is_some());
    c.bench_function("check_target_200v_20excl", |b| {
        b.iter(|| env.check_target(black_box(&target)))
    });

    let mut state = VehicleState::default();
    let t = MissionTime::ZERO;
    state.apply(
        &TelemetryUpdate::Heartbeat {
            flavour: Flavour::Px4,
            mode: FlightMode::Offboard,
            armed: true,
        },
        t,
    );
    state.apply(&TelemetryUpdate::Landed(LandedState::InAir), t);
    state.apply(
        &TelemetryUpdate::Gps {
            fix: GpsFix::Fix3d,
            satellites: 12,
        },
        t,
    );
    state.apply(
        &TelemetryUpdate::Battery {
            remaining_pct: Some(80.0),
            voltage_v: None,
        },
        t,
    );
    let mut from = f.to_geo(&Enu::new(200.0 * ux, 200.0 * uy, 40.0));
    from.alt_rel_m = 40.0;
    state.apply(
        &TelemetryUpdate::Position {
            position: from,
            velocity_ned_m_s: [5.0, 3.0, 0.0],
            heading_deg: 30.0,
        },
        t,
    );
    assert!(env.approve_goto(&state, &target, 8.0, t).is_ok());
    c.bench_function("approve_goto_target_and_path_200v_20excl", |b| {
        b.iter(|| env.approve_goto(black_box(&state), black_box(&target), 8.0, t))
    });
    let mut env2 = env.clone();
    c.bench_function("continuous_check_with_prediction", |b| {
        b.iter(|| env2.check(black_box(&state), t))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
