//! Retrieval latency per query: BM25 alone and hybrid (BM25 + MiniLM through ONNX Runtime).
//! The deterministic pipeline must handle a clue in < 20 ms including retrieval (issue 5).
//! Hybrid runs only when CAIRN_MODELS and ORT_DYLIB_PATH point at the model (kb.sh).

use std::hint::black_box;

use cairn_kb::{KnowledgeBase, RetrievalMode, Retriever, RetrieverConfig, Stage};
use criterion::{Criterion, criterion_group, criterion_main};

const QUERY: &str =
    "hat: A small red child's cap floating in shallow water a few metres from the lake shore";

fn benches(c: &mut Criterion) {
    let Ok(kb) = KnowledgeBase::embedded() else {
        eprintln!("embedded knowledge base does not load; run the tests");
        return;
    };
    c.bench_function("kb_load_embedded", |b| {
        b.iter(|| black_box(KnowledgeBase::embedded().is_ok()))
    });

    let bm25 = Retriever::new(&kb, RetrieverConfig::bm25_only());
    c.bench_function("search_bm25_k5", |b| {
        b.iter(|| black_box(bm25.search(black_box(QUERY), Stage::Tactics, &[], 5)))
    });

    let hybrid = Retriever::new(
        &kb,
        RetrieverConfig::default().with_paths_from(|k| std::env::var_os(k)),
    );
    if hybrid.mode() == &RetrievalMode::Hybrid {
        c.bench_function("search_hybrid_k5", |b| {
            b.iter(|| black_box(hybrid.search(black_box(QUERY), Stage::Tactics, &[], 5)))
        });
        // One clue through stages 3-7: embed the query once, search each stage.
        let stages = [
            Stage::Relevance,
            Stage::Tactics,
            Stage::Plan,
            Stage::AdvocateSafety,
            Stage::AdvocateEthics,
            Stage::AdvocateRegulatory,
            Stage::Autonomy,
        ];
        c.bench_function("search_hybrid_prepared_7_stages", |b| {
            b.iter(|| {
                let q = hybrid.prepare(black_box(QUERY));
                stages.map(|s| hybrid.search_prepared(&q, s, &[], 5).len())
            })
        });
        if let Some(e) = hybrid.embedder() {
            c.bench_function("embed_query", |b| {
                b.iter(|| black_box(e.embed(black_box(QUERY)).is_ok()))
            });
        }
    } else {
        eprintln!("skipped hybrid benches: {:?}", hybrid.mode());
    }
}

criterion_group!(retrieval, benches);
criterion_main!(retrieval);
