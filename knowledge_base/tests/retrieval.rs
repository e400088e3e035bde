//! Retrieval: BM25 alone, hybrid with MiniLM embeddings through ONNX Runtime, fallback, and
//! a cross-check of the Rust sentence vectors against Python's onnxruntime.

// Tests may unwrap: a panic is a failure with its message.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::sync::OnceLock;

use cairn_kb::retrieval::embed::cosine;
use cairn_kb::{KnowledgeBase, RetrievalMode, Retriever, RetrieverConfig, Stage};

fn kb() -> &'static KnowledgeBase {
    static KB: OnceLock<KnowledgeBase> = OnceLock::new();
    KB.get_or_init(|| KnowledgeBase::embedded().unwrap())
}

fn require_external() -> bool {
    std::env::var("CAIRN_REQUIRE_EXTERNAL").as_deref() == Ok("1")
}

/// The hybrid retriever, or `None` (after printing why) when the model is not installed.
/// The default config with the model paths from the environment, as the binaries pass them.
fn from_env() -> RetrieverConfig {
    RetrieverConfig::default().with_paths_from(|k| std::env::var_os(k))
}

fn hybrid() -> Option<&'static Retriever> {
    static R: OnceLock<Option<Retriever>> = OnceLock::new();
    R.get_or_init(|| {
        let have = std::env::var_os("CAIRN_MODELS")
            .map(|m| PathBuf::from(m).join("minilm/model.onnx").is_file())
            .unwrap_or(false)
            && std::env::var_os("ORT_DYLIB_PATH").is_some();
        if !have {
            assert!(
                !require_external(),
                "MiniLM model or ORT_DYLIB_PATH missing and CAIRN_REQUIRE_EXTERNAL=1"
            );
            return None;
        }
        let r = Retriever::new(kb(), from_env());
        assert_eq!(
            r.mode(),
            &RetrievalMode::Hybrid,
            "model files present but dense retrieval did not load"
        );
        Some(r)
    })
    .as_ref()
    .or_else(|| {
        println!("skipped: set CAIRN_MODELS and ORT_DYLIB_PATH (source .ci/setup.d/kb.sh)");
        None
    })
}

fn bm25() -> &'static Retriever {
    static R: OnceLock<Retriever> = OnceLock::new();
    R.get_or_init(|| Retriever::new(kb(), RetrieverConfig::bm25_only()))
}

fn ids(hits: &[cairn_kb::Hit]) -> Vec<&str> {
    hits.iter().map(|h| h.entry_id.as_str()).collect()
}

#[test]
fn bm25_finds_the_water_entry_for_a_hat_in_the_lake() {
    let r = bm25();
    assert!(matches!(r.mode(), RetrievalMode::Bm25Only { .. }));
    let hits = r.search("red hat floating in the lake", Stage::Tactics, &[], 3);
    let got = ids(&hits);
    assert!(
        got.contains(&"tactics.water.clue_in_water")
            || got.contains(&"tactics.water.shoreline_first"),
        "{got:?}"
    );
    assert!(
        hits.iter()
            .all(|h| h.bm25_rank.is_some() && h.dense_rank.is_none())
    );
    assert!(hits.windows(2).all(|w| w[0].score >= w[1].score));
}

#[test]
fn bm25_finds_the_trail_entry_for_belongings_on_a_trail() {
    let hits = bm25().search(
        "child's backpack dropped on the trail",
        Stage::Tactics,
        &["tactics"],
        3,
    );
    assert!(
        ids(&hits).contains(&"tactics.trail.belongings_on_trail"),
        "{:?}",
        ids(&hits)
    );
}

#[test]
fn stage_and_tag_prefix_filters_hold() {
    let kb = kb();
    for r in [Some(bm25()), hybrid()].into_iter().flatten() {
        let hits = r.search(
            "flying at night over people near an airport",
            Stage::AdvocateRegulatory,
            &["regulation/part107"],
            10,
        );
        assert!(!hits.is_empty());
        for h in &hits {
            let e = kb.entry(&h.entry_id).unwrap();
            assert!(
                e.serves(Stage::AdvocateRegulatory) && e.has_tag_prefix("regulation/part107"),
                "{}",
                e.id
            );
        }
        assert!(
            ids(&hits).contains(&"regulation.part107.night"),
            "{:?}",
            ids(&hits)
        );
        // A prefix nothing carries gives nothing; k bounds the count.
        assert!(
            r.search("night", Stage::AdvocateRegulatory, &["ethics/none"], 5)
                .is_empty()
        );
        assert!(r.search("search the water", Stage::Tactics, &[], 2).len() <= 2);
    }
}

#[test]
fn missing_model_falls_back_to_bm25_with_a_reason() {
    let empty = tempfile::tempdir().unwrap();
    let cfg = RetrieverConfig {
        model_dir: Some(empty.path().to_path_buf()),
        ..RetrieverConfig::default()
    };
    let r = Retriever::new(kb(), cfg);
    match r.mode() {
        RetrievalMode::Bm25Only { reason } => {
            assert!(
                reason.contains("model.onnx") || reason.contains("ONNX Runtime"),
                "{reason}"
            )
        }
        m => panic!("expected BM25 fallback, got {m:?}"),
    }
    let hits = r.search("red hat floating in the lake", Stage::Tactics, &[], 3);
    assert_eq!(
        ids(&hits),
        ids(&bm25().search("red hat floating in the lake", Stage::Tactics, &[], 3))
    );
}

#[test]
fn invalid_config_is_rejected_naming_the_field() {
    let cfg = RetrieverConfig {
        bm25_b: 1.5,
        ..RetrieverConfig::default()
    };
    let msg = cfg.validate().unwrap_err().to_string();
    assert!(msg.contains("bm25_b"), "{msg}");
    let cfg = RetrieverConfig {
        candidates: 0,
        ..RetrieverConfig::default()
    };
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("candidates")
    );
}

#[test]
fn hybrid_finds_the_water_and_shoreline_entry() {
    let Some(r) = hybrid() else { return };
    let hits = r.search("red hat floating in the lake", Stage::Tactics, &[], 3);
    let got = ids(&hits);
    assert!(got.contains(&"tactics.water.clue_in_water"), "{got:?}");
    assert!(hits.iter().any(|h| h.dense_rank.is_some()));
    let hits = r.search(
        "child's backpack dropped on the trail",
        Stage::Tactics,
        &["tactics"],
        2,
    );
    assert_eq!(
        hits[0].entry_id, "tactics.trail.belongings_on_trail",
        "{hits:?}"
    );
    // A paraphrase sharing almost no words with the entry still finds water guidance densely.
    let hits = r.search(
        "crimson cap bobbing on the pond",
        Stage::Tactics,
        &["tactics/water"],
        3,
    );
    let top = &hits[0];
    assert!(top.dense_rank.is_some(), "{hits:?}");
}

#[test]
fn paraphrases_are_closer_than_unrelated_sentences() {
    let Some(r) = hybrid() else { return };
    let e = r.embedder().unwrap();
    let a = e.embed("A small red hat is floating in the lake.").unwrap();
    let b = e
        .embed("A little crimson cap drifts on the water of the pond.")
        .unwrap();
    let c = e
        .embed("Drones must keep a battery reserve to return home.")
        .unwrap();
    assert_eq!(a.len(), 384);
    let norm: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    assert!((norm - 1.0).abs() < 1e-4);
    let (ab, ac) = (cosine(&a, &b), cosine(&a, &c));
    assert!(ab > ac + 0.2, "paraphrase {ab} vs unrelated {ac}");
}

#[test]
fn rust_sentence_vectors_equal_python_onnxruntime() {
    let Some(r) = hybrid() else { return };
    let Some(python) = std::env::var_os("CAIRN_PYTHON") else {
        assert!(
            !require_external(),
            "CAIRN_PYTHON missing and CAIRN_REQUIRE_EXTERNAL=1"
        );
        println!("skipped: CAIRN_PYTHON not set");
        return;
    };
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/embed_reference.py");
    let model_dir = PathBuf::from(std::env::var_os("CAIRN_MODELS").unwrap()).join("minilm");
    let sentences = [
        "A small red hat is floating in the lake.",
        "Search the shoreline first; children are drawn to water!",
    ];
    let out = std::process::Command::new(python)
        .arg(&script)
        .arg(&model_dir)
        .args(sentences)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reference: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let e = r.embedder().unwrap();
    for (s, want) in sentences.iter().zip(&reference) {
        let ids: Vec<i64> = want["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        assert_eq!(e.token_ids(s).unwrap(), ids, "token ids differ for {s:?}");
        let got = e.embed(s).unwrap();
        let want: Vec<f64> = want["vector"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(got.len(), want.len());
        let max = got
            .iter()
            .zip(&want)
            .map(|(g, w)| (f64::from(*g) - w).abs())
            .fold(0.0, f64::max);
        assert!(max < 1e-4, "{s:?}: max abs difference {max}");
    }
}

#[test]
fn a_prepared_query_gives_the_same_hits_in_every_stage() {
    for r in [Some(bm25()), hybrid()].into_iter().flatten() {
        let q = r.prepare("red hat floating in the lake");
        for stage in Stage::ALL {
            assert_eq!(
                r.search_prepared(&q, stage, &[], 5),
                r.search("red hat floating in the lake", stage, &[], 5),
                "{stage}"
            );
        }
    }
}

/// (stage, query, an entry expected among the top three) for each stage's typical question.
const STAGE_QUERIES: &[(Stage, &str, &str)] = &[
    (
        Stage::Reclassify,
        "blurry red object partly hidden in tree branches low confidence",
        "clue.classify.low_confidence",
    ),
    (
        Stage::Relevance,
        "bicycle colour blue black thin tyres; missing red mountain bike",
        "relevance.match.colour",
    ),
    (
        Stage::Relevance,
        "boot colour brown owner age adult condition old; lost child 4-6",
        "relevance.match.owner_age",
    ),
    (
        Stage::Tactics,
        "red hat floating in the lake",
        "tactics.water.clue_in_water",
    ),
    (
        Stage::Plan,
        "search the lake shoreline and sweep the water with three drones",
        "tactics.water.clue_in_water",
    ),
    (
        Stage::AdvocateSafety,
        "orbit the lake, battery at 30 percent, gusty wind",
        "safety.battery.reserve",
    ),
    (
        Stage::AdvocateEthics,
        "drone films the backyards of houses near the search area",
        "ethics.privacy.bystanders",
    ),
    (
        Stage::AdvocateRegulatory,
        "fly over a campground with people in it",
        "regulation.part107.over_people",
    ),
    (
        Stage::Autonomy,
        "switch from dominant region search to waterways, low entropy",
        "autonomy.entropy.low_dominant",
    ),
];

#[test]
fn each_stage_retrieves_its_guidance() {
    for r in [Some(bm25()), hybrid()].into_iter().flatten() {
        for &(stage, query, want) in STAGE_QUERIES {
            let hits = r.search(query, stage, &[], 3);
            assert!(
                ids(&hits).contains(&want),
                "{:?} {stage} {query:?}: {:?}",
                r.mode(),
                ids(&hits)
            );
        }
    }
}

#[test]
fn retrievers_in_one_process_share_the_loaded_model() {
    let Some(first) = hybrid() else { return };
    let second = Retriever::new(kb(), from_env());
    assert!(std::ptr::eq(
        first.embedder().unwrap(),
        second.embedder().unwrap()
    ));
    let q = "red hat floating in the lake";
    assert_eq!(
        first.search(q, Stage::Tactics, &[], 5),
        second.search(q, Stage::Tactics, &[], 5)
    );
}

#[test]
fn objects_the_taxonomy_does_not_name_are_matched_by_meaning() {
    let Some(r) = hybrid() else { return };
    let e = r.embedder().unwrap();
    let t = kb().taxonomy();
    let family = |text: &str| {
        t.semantic_match(e, text).unwrap().map(|m| {
            (
                t.ancestry(&m.category.id)
                    .iter()
                    .map(|c| c.id.clone())
                    .collect::<Vec<_>>(),
                m.word,
                m.cosine,
            )
        })
    };
    // MiniLM reads compounds well and rare single words poorly (measured: "rain poncho" 0.79
    // to "poncho", "bootee" 0.72 to "boot"; "moccasins" at best 0.46, to "boughs").
    for (text, want) in [("bootee", "footwear"), ("rain poncho", "outerwear")] {
        let got = family(text);
        println!("{text}: {got:?}");
        assert!(
            got.as_ref()
                .is_some_and(|(ids, _, _)| ids.iter().any(|i| i == want)),
            "{text}: {got:?}"
        );
    }
    // Nothing lost people carry: no match above the threshold.
    for text in ["nuclear submarine", "stroller"] {
        let none = family(text);
        assert!(none.is_none(), "{text}: {none:?}");
    }
}
