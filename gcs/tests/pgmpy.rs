//! Cross-check against pgmpy (the library the paper's simulation used, Sec. 4.1): pgmpy's
//! VariableElimination must give the same posteriors as ours to 1e-9 over a grid of
//! evidence combinations. Needs `CAIRN_PYTHON` with pgmpy (.ci/setup.d/gcs.sh).

#![allow(clippy::unwrap_used)] // test fixtures

use std::collections::BTreeMap;
use std::process::Command;

use cairn_gcs::belief::{BeliefConfig, BeliefModel, Evidence};

fn python() -> Option<String> {
    match std::env::var("CAIRN_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            if std::env::var("CAIRN_REQUIRE_EXTERNAL").as_deref() == Ok("1") {
                panic!("CAIRN_REQUIRE_EXTERNAL=1 but CAIRN_PYTHON is not set (run `. .ci/setup`)");
            }
            eprintln!(
                "skipped: CAIRN_PYTHON is not set, so pgmpy is unavailable (run `. .ci/setup`)"
            );
            None
        }
    }
}

#[derive(serde::Serialize)]
struct Query {
    node: String,
    evidence: Evidence,
}

fn grid(model: &BeliefModel) -> Vec<Query> {
    let net = model.network();
    let states = |n: &str| net.node(n).unwrap().states.clone();
    let mut out = Vec::new();
    // Full briefings: every category × daylight × weather × trails, with fixed map facts
    // that vary with the index so every state of them appears.
    let (terrain, water, veg) = (
        states("terrain"),
        states("water_nearby"),
        states("vegetation"),
    );
    let mut i = 0;
    for c in states("category") {
        for d in states("daylight") {
            for w in states("weather") {
                for t in states("trails") {
                    let mut e = BTreeMap::new();
                    e.insert("category".into(), c.clone());
                    e.insert("daylight".into(), d.clone());
                    e.insert("weather".into(), w.clone());
                    e.insert("trails".into(), t.clone());
                    e.insert("terrain".into(), terrain[i % terrain.len()].clone());
                    e.insert("water_nearby".into(), water[i % water.len()].clone());
                    e.insert("vegetation".into(), veg[(i / 3) % veg.len()].clone());
                    if i % 4 == 0 {
                        e.insert("temperature".into(), states("temperature")[i % 3].clone());
                    }
                    out.push(Query {
                        node: "strategy".into(),
                        evidence: e,
                    });
                    i += 1;
                }
            }
        }
    }
    // Sparse evidence, including none, and queries of other nodes (explaining away).
    out.push(Query {
        node: "strategy".into(),
        evidence: BTreeMap::new(),
    });
    for n in ["mental_state", "structures", "age", "mobility"] {
        for s in states(n) {
            let e: Evidence = [(n.to_owned(), s)].into_iter().collect();
            out.push(Query {
                node: "strategy".into(),
                evidence: e.clone(),
            });
            out.push(Query {
                node: "category".into(),
                evidence: e,
            });
        }
    }
    for s in states("strategy") {
        let e: Evidence = [
            ("strategy".to_owned(), s),
            ("daylight".to_owned(), "night".to_owned()),
        ]
        .into_iter()
        .collect();
        out.push(Query {
            node: "route".into(),
            evidence: e.clone(),
        });
        out.push(Query {
            node: "weather".into(),
            evidence: e,
        });
    }
    out
}

#[test]
fn pgmpy_variable_elimination_agrees_to_1e_9() {
    let Some(py) = python() else { return };
    let model = BeliefModel::embedded(BeliefConfig::default()).unwrap();
    let queries = grid(&model);
    let dir = tempfile::tempdir().unwrap();
    let net_path = dir.path().join("network.json");
    let q_path = dir.path().join("queries.json");
    std::fs::write(&net_path, model.network().to_json()).unwrap();
    std::fs::write(&q_path, serde_json::to_string(&queries).unwrap()).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/pgmpy_check.py");
    let out = Command::new(&py)
        .arg(script)
        .arg(&net_path)
        .arg(&q_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pgmpy script failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs: Vec<Vec<f64>> = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(theirs.len(), queries.len());
    let mut worst = 0.0f64;
    for (q, p) in queries.iter().zip(&theirs) {
        let ours = model.node_posterior(&q.node, &q.evidence).unwrap();
        assert_eq!(ours.len(), p.len());
        for (a, b) in ours.iter().zip(p) {
            worst = worst.max((a - b).abs());
            assert!(
                (a - b).abs() < 1e-9,
                "P({} | {:?}): ours {ours:?}, pgmpy {p:?}",
                q.node,
                q.evidence
            );
        }
    }
    eprintln!(
        "pgmpy agrees on {} queries; largest difference {worst:e}",
        queries.len()
    );
}
