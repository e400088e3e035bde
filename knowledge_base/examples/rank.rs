//! Prints the hybrid ranking for a query: `cargo run -p cairn-kb --example rank -- STAGE QUERY`.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let stage: cairn_kb::Stage = args
        .first()
        .map(String::as_str)
        .unwrap_or("tactics")
        .parse()?;
    let query = args.get(1..).map(|a| a.join(" ")).unwrap_or_default();
    let kb = cairn_kb::KnowledgeBase::embedded()?;
    let r = cairn_kb::Retriever::new(
        &kb,
        cairn_kb::RetrieverConfig::default().with_paths_from(|k| std::env::var_os(k)),
    );
    println!("mode: {:?}", r.mode());
    for h in r.search(&query, stage, &[], 12) {
        println!(
            "{:.4} bm25={:?} dense={:?} {}",
            h.score, h.bm25_rank, h.dense_rank, h.entry_id
        );
    }
    Ok(())
}
