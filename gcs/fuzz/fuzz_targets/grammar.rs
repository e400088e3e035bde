//! The local model's constrained decoding (`reasoner::local::grammar`): a stage's output
//! schema, narrowed by fuzzed stage knowledge (`Refine`), or any JSON schema, compiles or
//! errors; a `Matcher` walked by the fuzzer's bytes (each byte, or the next allowed one
//! after it) never panics and never reaches a dead end; `Vocab::mask` agrees with
//! `Matcher::accepts` token by token; and a document the matcher calls complete parses as
//! JSON, and for a stage schema as the stage's type, which passes the pipeline's validation.
#![no_main]

use std::sync::LazyLock;

use cairn_gcs::pipeline::types::{
    self, EthicsOpinion, PlanOutput, ReclassifyOutput, RegulatoryOpinion, RelevanceOutput,
    SafetyOpinion, StageOutput, TacticsOutput, ValidationContext,
};
use cairn_gcs::reasoner::local::grammar::{Grammar, Matcher, Refine, Vocab};
use cairn_kb::KnowledgeBase;
use cairn_proto::{GeoPolygon, LatLon};
use libfuzzer_sys::fuzz_target;

static KB: LazyLock<KnowledgeBase> =
    LazyLock::new(|| KnowledgeBase::embedded().expect("the embedded knowledge base loads"));

/// A small vocabulary: every single byte, special tokens, and multi-byte tokens of the
/// kinds a BPE vocabulary has (words with a leading space, tokens that close a string and
/// go on, JSON punctuation runs, digits).
static VOCAB: LazyLock<Vocab> = LazyLock::new(|| {
    let mut t: Vec<Option<Vec<u8>>> = (0u8..=255).map(|b| Some(vec![b])).collect();
    t.push(None);
    t.push(Some(Vec::new()));
    for s in [
        " the",
        "the",
        "lake",
        " lake",
        "high",
        "low",
        "medium",
        "trail",
        "waterways",
        "\"",
        "\",",
        "\",\"",
        "\":\"",
        "\":",
        "\"}",
        "\"]",
        "\"],",
        "e\"",
        "ke\",\"",
        "{\"",
        "[\"",
        "[]",
        "[],",
        "null",
        "null,",
        "0.",
        ".5",
        "44",
        "-71",
        "123456",
        "1,",
        "}]",
        "}}",
        "true",
        "\\\"",
        "  ",
        " \"",
        "a b",
        "inspect",
        "area_sweep",
        "approve",
        "object",
    ] {
        t.push(Some(s.as_bytes().to_vec()));
    }
    Vocab::new(t)
});

const FEATURES: [&str; 3] = ["Lake", "Ridge Trail", "Bear Lake Trailhead"];
const BBOX: (f64, f64, f64, f64) = (44.10, -71.20, 44.12, -71.18);

fn refine(h: &[u8; 4]) -> Refine {
    Refine {
        // LocalConfig::validate allows 1..=2000.
        max_text_chars: 1 + u16::from(h[1]) * 7,
        max_list_items: h[2] % 4,
        cited: KB
            .guidance()
            .iter()
            .take(usize::from(h[0] >> 4) % 4)
            .map(|e| e.id.clone())
            .collect(),
        features: FEATURES[..usize::from(h[3] >> 6)]
            .iter()
            .map(|s| s.to_string())
            .collect(),
        bbox: (h[3] & 0x20 != 0).then_some(BBOX),
        max_drones: 1 + (h[3] & 0x0f),
        max_tasks: 1 + (h[2] >> 6),
    }
}

/// Walks `g` with `walk`: each byte, or else the next byte after it the matcher allows.
/// A byte 0x7f (never text) also checks, at most 4 times a walk, `Vocab::mask` against
/// `Matcher::accepts` and `Matcher::forced` there. Returns the document if it was completed.
fn drive(g: &Grammar, walk: &[u8]) -> Option<Vec<u8>> {
    let mut m = Matcher::new(g);
    let mut probe = m.clone();
    let mut out = Vec::new();
    let mut allowed = Vec::new();
    let mut checks = 0;
    for &b in walk {
        if m.is_done() {
            break;
        }
        if b == 0x7f && checks < 4 {
            checks += 1;
            VOCAB.mask(&m, &mut allowed);
            for (t, &ok) in allowed.iter().enumerate() {
                let accepts = VOCAB
                    .bytes(t as u32)
                    .is_some_and(|bytes| !bytes.is_empty() && m.accepts(bytes));
                assert_eq!(
                    ok,
                    accepts,
                    "mask and accepts disagree on token {:?} after {:?}",
                    VOCAB.bytes(t as u32).map(String::from_utf8_lossy),
                    String::from_utf8_lossy(&out)
                );
            }
            // `forced` names only bytes that are accepted.
            let forced = m.forced();
            assert!(forced.is_empty() || m.accepts(&forced));
        }
        let next = (0..=255u8)
            .map(|k| b.wrapping_add(k))
            .find(|&c| m.accepts_on(&[c], &mut probe))
            .unwrap_or_else(|| panic!("dead end after {:?}", String::from_utf8_lossy(&out)));
        assert!(m.feed(next), "accepted byte {next} refused by feed");
        out.push(next);
    }
    m.is_done().then_some(out)
}

fn stage<T: StageOutput>(r: &Refine, walk: &[u8]) {
    let g = Grammar::from_schema(&types::schema_of::<T>(), r)
        .unwrap_or_else(|e| panic!("{} schema does not compile under {r:?}: {e}", T::STAGE));
    let Some(doc) = drive(&g, walk) else {
        return;
    };
    let text = String::from_utf8(doc).expect("the grammar emits ASCII");
    let v: T = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!(
            "{}: complete document is not the type: {e}: {text}",
            T::STAGE
        )
    });
    let area = GeoPolygon::new(vec![
        LatLon::new(44.0, -71.3),
        LatLon::new(44.0, -71.0),
        LatLon::new(44.3, -71.0),
        LatLon::new(44.3, -71.3),
    ]);
    let cx = ValidationContext {
        kb: &KB,
        area: r.bbox.map(|_| &area),
        feature_names: r.features.iter().map(String::as_str).collect(),
        max_drones: usize::from(r.max_drones),
    };
    if r.bbox.is_none() && T::STAGE == cairn_kb::Stage::Plan {
        // Without a mission area the centres range over the globe: nothing to check them in.
        return;
    }
    v.validate(&cx).unwrap_or_else(|e| {
        panic!(
            "{}: complete document fails validation: {e}: {text}",
            T::STAGE
        )
    });
}

fuzz_target!(|data: &[u8]| {
    let Some((h, rest)) = data.split_first_chunk::<4>() else {
        return;
    };
    let r = refine(h);
    match h[0] % 8 {
        0 => stage::<ReclassifyOutput>(&r, rest),
        1 => stage::<RelevanceOutput>(&r, rest),
        2 => stage::<TacticsOutput>(&r, rest),
        3 => stage::<PlanOutput>(&r, rest),
        4 => stage::<SafetyOpinion>(&r, rest),
        5 => stage::<EthicsOpinion>(&r, rest),
        6 => stage::<RegulatoryOpinion>(&r, rest),
        _ => {
            // Any JSON schema, then the walk after a NUL byte.
            let (schema, walk) = match rest.iter().position(|&b| b == 0) {
                Some(i) => (&rest[..i], &rest[i + 1..]),
                None => (rest, &[][..]),
            };
            let Ok(schema) = serde_json::from_slice::<serde_json::Value>(schema) else {
                return;
            };
            let Ok(g) = Grammar::from_schema(&schema, &r) else {
                return;
            };
            if let Some(doc) = drive(&g, walk) {
                serde_json::from_slice::<serde_json::Value>(&doc).unwrap_or_else(|e| {
                    panic!(
                        "complete document is not JSON: {e}: {}",
                        String::from_utf8_lossy(&doc)
                    )
                });
            }
        }
    }
});
