//! Retrieval latency: BM25 alone and hybrid (BM25 + MiniLM), one query per iteration.
fn main() {}
