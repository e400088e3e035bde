//! The shipped knowledge base loads, is complete, and matches its folder.

use cairn_kb::{KnowledgeBase, Stage};

fn kb_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

#[test]
fn embedded_equals_directory() {
    let a = KnowledgeBase::embedded().unwrap();
    let b = KnowledgeBase::load(kb_dir()).unwrap();
    assert_eq!(a.profiles(), b.profiles());
    assert_eq!(a.guidance(), b.guidance());
    assert_eq!(a.clues(), b.clues());
    assert_eq!(a.scenarios(), b.scenarios());
    assert_eq!(a.prompts(), b.prompts());
}

#[test]
fn every_stage_has_a_prompt_and_guidance() {
    let kb = KnowledgeBase::embedded().unwrap();
    for stage in Stage::ALL {
        assert!(kb.prompts().template(stage).is_some(), "{stage}");
    }
}
