use super::*;
use crate::context::MissionContext;

fn girl() -> MissionContext {
    serde_json::from_str(include_str!("../../examples/lost_girl/briefing.json")).unwrap()
}

fn hiker() -> MissionContext {
    serde_json::from_str(include_str!("../../examples/hiker/briefing.json")).unwrap()
}

fn model() -> BeliefModel {
    BeliefModel::embedded(BeliefConfig::default()).unwrap()
}

#[test]
fn eq3_paper_example_gives_gamma_0_8() {
    // Sec. 3: relevance High, C_cv High, C_interp High, λ = μ = 0.5 → γ = 0.8.
    let a = alpha(
        Level::High.value(),
        Level::High.value(),
        Level::High.value(),
        0.5,
        0.5,
    );
    assert!((a - 0.8).abs() < 1e-12, "{a}");
    // The weights matter: λ = 1 is relevance alone, λ = 0, μ = 1 is C_cv alone.
    assert!((alpha(0.8, 0.1, 0.4, 1.0, 0.5) - 0.8).abs() < 1e-12);
    assert!((alpha(0.8, 0.1, 0.4, 0.0, 1.0) - 0.1).abs() < 1e-12);
    assert!((alpha(0.8, 0.1, 0.4, 0.0, 0.0) - 0.4).abs() < 1e-12);
}

#[test]
fn red_hat_worked_example_raises_waterways_exactly_as_eq2_says() {
    let m = model();
    let ctx = girl();
    let mut b = Belief::initial(&m, m.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    let before = *b.distribution();
    let ev = ClueEvidence {
        clue: None,
        relevance: Level::High,
        c_cv: Level::High,
        c_interp: Level::High,
    };
    let g = b
        .apply_clue(Strategy::Waterways, ev, MissionTime::from_millis(1000))
        .unwrap();
    assert!((g - 0.8).abs() < 1e-12);
    let after = b.distribution();
    // Eq. 2 by hand: the target scales by 1.8, all by 1 / (1 + 0.8 · P(waterways)).
    let z = 1.0 + 0.8 * before.waterways;
    assert!((after.waterways - 1.8 * before.waterways / z).abs() < 1e-15);
    for s in [
        Strategy::Trail,
        Strategy::Shelter,
        Strategy::Contour,
        Strategy::Region,
    ] {
        assert!((after.get(s) - before.get(s) / z).abs() < 1e-15, "{s}");
        assert!(after.get(s) < before.get(s));
    }
    assert!(after.waterways > before.waterways);
    after.check_probabilities().unwrap();
    let last = b.history().last().unwrap();
    assert_eq!(last.strategy, Some(Strategy::Waterways));
    assert_eq!(last.gamma, Some(g));
    assert_eq!(last.before, before);
    assert_eq!(last.after, *after);
    assert_eq!(b.revision(), 1);
}

#[test]
fn eq1_gives_region_for_the_lost_girl_and_trail_for_the_hiker() {
    let m = model();
    let g = m.posterior(&m.evidence(&girl()).unwrap()).unwrap();
    assert_eq!(g.argmax(), Strategy::Region, "{g:?}");
    g.check_probabilities().unwrap();
    let h = m.posterior(&m.evidence(&hiker()).unwrap()).unwrap();
    assert_eq!(h.argmax(), Strategy::Trail, "{h:?}");
    // A child keeps closer to the LKP than a hiker: more region, less trail.
    assert!(g.region > h.region && g.trail < h.trail);
}

#[test]
fn map_evidence_moves_the_belief_the_way_eq1_says() {
    let m = model();
    let mut e = m.evidence(&hiker()).unwrap();
    e.insert("trails".into(), "none".into());
    let no_trails = m.posterior(&e).unwrap();
    e.insert("trails".into(), "many".into());
    let many = m.posterior(&e).unwrap();
    assert!(many.trail > no_trails.trail);
    e.insert("water_nearby".into(), "no".into());
    let dry = m.posterior(&e).unwrap();
    assert!(dry.waterways < many.waterways);
}

#[test]
fn variable_elimination_matches_enumeration_on_the_real_network() {
    let m = model();
    let net = m.network();
    let q = net.index_of("strategy").unwrap();
    // Observe the roots and map nodes (so enumeration over the latent nodes stays small),
    // cycling through their states.
    let observed = [
        "category",
        "weather",
        "temperature",
        "daylight",
        "terrain",
        "trails",
        "water_nearby",
        "structures",
        "vegetation",
    ];
    for k in 0..12 {
        let obs: Vec<(usize, usize)> = observed
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let i = net.index_of(name).unwrap();
                (i, (k * (j + 1) + j) % net.nodes()[i].cardinality())
            })
            .collect();
        let ve = inference::posterior(net, q, &obs).unwrap();
        let en = inference::posterior_by_enumeration(net, q, &obs);
        for (a, b) in ve.iter().zip(&en) {
            assert!((a - b).abs() < 1e-12, "combo {k}: {ve:?} vs {en:?}");
        }
    }
    // A hidden root queried with a child observed (explaining away through the graph).
    let cat = net.index_of("category").unwrap();
    let obs = [
        (net.index_of("mental_state").unwrap(), 1),
        (net.index_of("age").unwrap(), 2),
    ];
    let post = inference::posterior(net, cat, &obs).unwrap();
    let dementia = net.nodes()[cat].state_index("dementia").unwrap();
    let argmax = post
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap()
        .0;
    assert_eq!(
        argmax, dementia,
        "confused and elderly points to dementia: {post:?}"
    );
}

#[test]
fn sunset_raises_shelter_through_the_network_and_keeps_clue_updates() {
    let m = model();
    let ctx = girl();
    let mut b = Belief::initial(&m, m.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    let ev = ClueEvidence {
        clue: None,
        relevance: Level::High,
        c_cv: Level::High,
        c_interp: Level::Medium,
    };
    b.apply_clue(Strategy::Region, ev, MissionTime::from_millis(10))
        .unwrap();
    let before = *b.distribution();
    b.update_environment(
        &m,
        &[("daylight".into(), "night".into())],
        MissionTime::from_millis(20),
    )
    .unwrap();
    let after = *b.distribution();
    assert!(after.shelter > before.shelter, "{before:?} -> {after:?}");
    // The clue factor survives: the result equals P0(s | E') with the same Eq. 2 update.
    let mut e = m.evidence(&ctx).unwrap();
    e.insert("daylight".into(), "night".into());
    let p0 = m.posterior(&e).unwrap();
    let a = alpha(0.8, 0.8, 0.4, 0.5, 0.5);
    let expect = eq2(&p0, Strategy::Region, a);
    for s in Strategy::ALL {
        assert!((after.get(s) - expect.get(s)).abs() < 1e-12, "{s}");
    }
    match &b.history().last().unwrap().cause {
        UpdateCause::Environment { changes } => {
            assert_eq!(changes[0].from.as_deref(), Some("day"));
            assert_eq!(changes[0].to, "night");
        }
        other => panic!("{other:?}"),
    }
    // Rain and cold raise it further.
    b.update_environment(
        &m,
        &[
            ("weather".into(), "precipitation".into()),
            ("temperature".into(), "cold".into()),
        ],
        MissionTime::from_millis(30),
    )
    .unwrap();
    assert!(b.get(Strategy::Shelter) > after.shelter);
}

#[test]
fn coverage_is_deferred_until_the_threshold_then_applied_once() {
    let cfg = BeliefConfig::default();
    let p = StrategyDistribution::from_array([0.4, 0.1, 0.2, 0.1, 0.2]);
    let mut b = Belief::from_distribution(p, &cfg, MissionTime::ZERO).unwrap();
    let o = b
        .record_coverage(Strategy::Trail, 0.5, MissionTime::from_millis(1))
        .unwrap();
    assert_eq!(
        o,
        CoverageOutcome::Deferred {
            coverage: 0.5,
            threshold: 0.6
        }
    );
    assert_eq!(*b.distribution(), p);
    let o = b
        .record_coverage(Strategy::Trail, 0.6, MissionTime::from_millis(2))
        .unwrap();
    let CoverageOutcome::Applied { gamma } = o else {
        panic!("{o:?}")
    };
    assert!((gamma + 0.6).abs() < 1e-12);
    let expect = eq2(&p, Strategy::Trail, -0.6);
    assert_eq!(*b.distribution(), expect);
    assert_eq!(
        b.record_coverage(Strategy::Trail, 0.6, MissionTime::from_millis(3))
            .unwrap(),
        CoverageOutcome::Unchanged
    );
    // Coverage grows to 80 %: the total factor on trail becomes 1 − 0.8 = 0.2.
    b.record_coverage(Strategy::Trail, 0.8, MissionTime::from_millis(4))
        .unwrap();
    let total = eq2(&p, Strategy::Trail, -0.8);
    assert!((b.get(Strategy::Trail) - total.trail).abs() < 1e-12);
    assert!(
        b.record_coverage(Strategy::Trail, 1.2, MissionTime::from_millis(5))
            .is_err()
    );
    // Full coverage is capped at max_beta, so the strategy never reaches zero.
    b.record_coverage(Strategy::Trail, 1.0, MissionTime::from_millis(6))
        .unwrap();
    assert!(b.get(Strategy::Trail) > 0.0);
}

#[test]
fn operator_boost_reduce_and_reset() {
    let m = model();
    let ctx = girl();
    let mut b = Belief::initial(&m, m.evidence(&ctx).unwrap(), MissionTime::ZERO).unwrap();
    let p0 = *b.distribution();
    b.operator_adjust(
        Strategy::Contour,
        0.5,
        "ic",
        Some("ridge sighting report".into()),
        MissionTime::from_millis(1),
    )
    .unwrap();
    assert!(b.get(Strategy::Contour) > p0.contour);
    b.operator_adjust(
        Strategy::Region,
        -0.5,
        "ic",
        None,
        MissionTime::from_millis(2),
    )
    .unwrap();
    assert!(b.get(Strategy::Region) < p0.region);
    assert!(
        b.operator_adjust(
            Strategy::Region,
            -1.0,
            "ic",
            None,
            MissionTime::from_millis(3)
        )
        .is_err()
    );
    assert!(
        b.operator_adjust(
            Strategy::Region,
            f64::NAN,
            "ic",
            None,
            MissionTime::from_millis(3)
        )
        .is_err()
    );
    b.reset(&m, "ic", MissionTime::from_millis(4)).unwrap();
    for s in Strategy::ALL {
        assert!((b.get(s) - p0.get(s)).abs() < 1e-15);
    }
    let h = b.history();
    assert_eq!(
        h.len(),
        4,
        "initial, boost, reduce, reset (refused updates are not recorded)"
    );
    assert!(matches!(h[3].cause, UpdateCause::Reset { .. }));
    assert_eq!(h[1].gamma, Some(0.5));
    assert!(b.snapshot().cause.contains("reset"));
}

#[test]
fn belief_round_trips_through_json() {
    let m = model();
    let mut b = Belief::initial(&m, m.evidence(&girl()).unwrap(), MissionTime::ZERO).unwrap();
    b.record_coverage(Strategy::Region, 0.7, MissionTime::from_millis(5))
        .unwrap();
    let j = serde_json::to_string(&b).unwrap();
    let back: Belief = serde_json::from_str(&j).unwrap();
    assert_eq!(back, b);
}

#[test]
fn unknown_profile_leaves_category_unobserved_and_bad_states_are_refused() {
    let m = model();
    let mut ctx = girl();
    ctx.briefing.subject.profile = "unheard_of".into();
    let e = m.evidence(&ctx).unwrap();
    assert!(!e.contains_key("category"));
    ctx.subject_facts.mobility = Some("flying".into());
    let err = m.evidence(&ctx).unwrap_err();
    assert_eq!(
        err,
        BeliefError::UnknownState {
            node: "mobility".into(),
            state: "flying".into()
        }
    );
}

#[test]
fn config_validation_names_the_field() {
    let cfg = BeliefConfig {
        lambda: 1.5,
        ..BeliefConfig::default()
    };
    assert!(cfg.validate().unwrap_err().to_string().contains("`lambda`"));
    let cfg = BeliefConfig {
        coverage_threshold: 1.0,
        ..BeliefConfig::default()
    };
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("`coverage_threshold`")
    );
}
