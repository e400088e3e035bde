//! Loads and validates a knowledge-base folder and prints what it holds:
//! `cargo run -p cairn-kb --example validate -- [DIR]` (default: this crate's folder).
//! Exits non-zero with the error (file, entry, field) when the data is invalid.

use std::process::ExitCode;

fn main() -> ExitCode {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| env!("CARGO_MANIFEST_DIR").to_owned());
    match cairn_kb::KnowledgeBase::load(&dir) {
        Ok(kb) => {
            println!(
                "{dir}: {} profiles, {} guidance entries, {} clues, {} scenarios, prompts for {} stages",
                kb.profiles().len(),
                kb.guidance().len(),
                kb.clues().len(),
                kb.scenarios().len(),
                cairn_kb::Stage::ALL
                    .iter()
                    .filter(|s| kb.prompts().template(**s).is_some())
                    .count()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("invalid knowledge base: {e}");
            ExitCode::FAILURE
        }
    }
}
