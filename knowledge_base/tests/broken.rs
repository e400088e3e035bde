//! Deliberately broken data files: each error names the file, the entry and the field.

// Tests may unwrap: a panic is a failure with its message.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use cairn_kb::{KbError, KnowledgeBase};

use cairn_kb::kb::DATA_DIRS as DIRS;

/// A copy of the shipped knowledge base in a temporary folder.
fn copy_kb() -> tempfile::TempDir {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    for d in DIRS {
        std::fs::create_dir_all(tmp.path().join(d)).unwrap();
        for e in std::fs::read_dir(src.join(d)).unwrap() {
            let e = e.unwrap();
            if !e.file_type().unwrap().is_file() {
                continue;
            }
            std::fs::copy(e.path(), tmp.path().join(d).join(e.file_name())).unwrap();
        }
    }
    tmp
}

fn write(dir: &tempfile::TempDir, rel: &str, text: &str) {
    std::fs::write(dir.path().join(rel), text).unwrap();
}

fn load_err(dir: &tempfile::TempDir) -> (KbError, String) {
    let e = KnowledgeBase::load(dir.path()).unwrap_err();
    let msg = e.to_string();
    (e, msg)
}

const GOOD_ENTRY: &str = r#"
[[entry]]
id = "test.ok"
tags = ["tactics/test"]
stages = ["tactics"]
text = "A perfectly ordinary guidance sentence for tests."
source = "test"
"#;

#[test]
fn unknown_stage_names_file_entry_line_and_field() {
    let kb = copy_kb();
    let bad = format!(
        "{GOOD_ENTRY}\n[[entry]]\nid = \"test.bad_stage\"\ntags = [\"tactics/test\"]\nstages = [\"tactics\", \"tactic\"]\ntext = \"Another ordinary guidance sentence for tests.\"\nsource = \"test\"\n"
    );
    write(&kb, "guidance/zz_broken.toml", &bad);
    let (e, msg) = load_err(&kb);
    assert!(matches!(e, KbError::Field { .. }), "{e:?}");
    assert!(msg.contains("guidance/zz_broken.toml"), "{msg}");
    assert!(msg.contains("test.bad_stage"), "{msg}");
    assert!(msg.contains("(line 9)"), "{msg}");
    assert!(msg.contains("stages[1]"), "{msg}");
    assert!(msg.contains("tactic"), "{msg}");
}

#[test]
fn missing_field_is_named() {
    let kb = copy_kb();
    write(
        &kb,
        "guidance/zz_broken.toml",
        "[[entry]]\nid = \"test.no_source\"\ntags = [\"tactics/test\"]\nstages = [\"plan\"]\ntext = \"A sentence long enough to pass the check.\"\n",
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("test.no_source") && msg.contains("source"),
        "{msg}"
    );
}

#[test]
fn bad_tag_path_is_rejected_by_the_validator() {
    let kb = copy_kb();
    write(
        &kb,
        "guidance/zz_broken.toml",
        &GOOD_ENTRY.replace("tactics/test", "Tactics/Water Edge"),
    );
    let (e, msg) = load_err(&kb);
    assert!(matches!(e, KbError::Invalid { .. }), "{e:?}");
    assert!(
        msg.contains("guidance/zz_broken.toml: entry `test.ok`: field `tags[0]`"),
        "{msg}"
    );
}

#[test]
fn duplicate_ids_across_files_name_both_files() {
    let kb = copy_kb();
    write(&kb, "guidance/zz_a.toml", GOOD_ENTRY);
    write(&kb, "guidance/zz_b.toml", GOOD_ENTRY);
    let (e, msg) = load_err(&kb);
    assert!(matches!(e, KbError::Duplicate { .. }), "{e:?}");
    assert!(
        msg.contains("zz_a.toml") && msg.contains("zz_b.toml") && msg.contains("test.ok"),
        "{msg}"
    );
}

#[test]
fn toml_syntax_error_names_file_and_line() {
    let kb = copy_kb();
    write(
        &kb,
        "guidance/zz_broken.toml",
        "[[entry]]\nid = \"x\"\ntext = \"unterminated\n",
    );
    let (e, msg) = load_err(&kb);
    assert!(matches!(e, KbError::Syntax { .. }), "{e:?}");
    assert!(
        msg.contains("guidance/zz_broken.toml") && msg.contains("line 3"),
        "{msg}"
    );
}

#[test]
fn wrong_top_level_key_is_rejected() {
    let kb = copy_kb();
    write(
        &kb,
        "guidance/zz_broken.toml",
        &GOOD_ENTRY.replace("[[entry]]", "[[entries]]"),
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("entries") && msg.contains("[[entry]]"),
        "{msg}"
    );
}

#[test]
fn ring_km_must_match_miles() {
    let kb = copy_kb();
    let text = std::fs::read_to_string(kb.path().join("profiles/adults.toml")).unwrap();
    // hiker dry/mountainous: p50 2.0 mi = 3.219 km.
    let broken = text.replacen("p50_km = 3.219", "p50_km = 2.0", 1);
    assert_ne!(text, broken);
    write(&kb, "profiles/adults.toml", &broken);
    let (_, msg) = load_err(&kb);
    assert!(msg.contains("profiles/adults.toml: entry `hiker`"), "{msg}");
    assert!(msg.contains("distance_rings[0].p50_km"), "{msg}");
}

#[test]
fn percentiles_must_increase() {
    let kb = copy_kb();
    let text = std::fs::read_to_string(kb.path().join("profiles/adults.toml")).unwrap();
    let broken = text.replacen("p95_mi = 11.9", "p95_mi = 1.9", 1);
    write(&kb, "profiles/adults.toml", &broken);
    let (_, msg) = load_err(&kb);
    assert!(msg.contains("`hiker`") && msg.contains("p95_mi"), "{msg}");
}

#[test]
fn scenario_reference_to_unknown_clue_is_named() {
    let kb = copy_kb();
    let text = std::fs::read_to_string(kb.path().join("scenarios/paper.toml")).unwrap();
    write(
        &kb,
        "scenarios/paper.toml",
        &text.replacen("clue = \"doll\"", "clue = \"dolly\"", 1),
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("scenarios/paper.toml: entry `lost_girl_rockies`: field `clues[0].clue`"),
        "{msg}"
    );
    assert!(msg.contains("dolly"), "{msg}");
}

#[test]
fn unknown_field_in_a_clue_is_named() {
    let kb = copy_kb();
    let text = std::fs::read_to_string(kb.path().join("clues/library.toml")).unwrap();
    write(
        &kb,
        "clues/library.toml",
        &text.replacen("size = \"small\"", "size = \"small\"\nweight = 3", 1),
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("clues/library.toml: entry `red_hat_in_water`") && msg.contains("weight"),
        "{msg}"
    );
}

#[test]
fn stage_prompt_must_be_present_and_warn_about_untrusted_data() {
    let kb = copy_kb();
    std::fs::remove_file(kb.path().join("prompts/plan.txt")).unwrap();
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("prompts/plan.txt") && msg.contains("plan"),
        "{msg}"
    );

    let kb = copy_kb();
    write(
        &kb,
        "prompts/tactics.txt",
        "Do tactics for {{clue_description}}.",
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("prompts/tactics.txt") && msg.contains("untrusted_data"),
        "{msg}"
    );

    let kb = copy_kb();
    write(
        &kb,
        "prompts/tactics.txt",
        "untrusted_data\nline two {{clue description}}",
    );
    let (_, msg) = load_err(&kb);
    assert!(
        msg.contains("prompts/tactics.txt") && msg.contains("line 2"),
        "{msg}"
    );
}

#[test]
fn a_taxonomy_category_with_an_unknown_parent_or_generic_word_is_named() {
    let kb = copy_kb();
    let items = std::fs::read_to_string(kb.path().join("taxonomy/items.toml")).unwrap();
    write(
        &kb,
        "taxonomy/items.toml",
        &format!(
            "{items}\n[[category]]\nid = \"snowshoes\"\nparent = \"footgear\"\nkind = \"belonging\"\nwords = [\"snowshoe\"]\nsource = \"test\"\n"
        ),
    );
    let (e, msg) = load_err(&kb);
    assert!(matches!(e, KbError::Invalid { .. }), "{e:?}");
    assert!(
        msg.contains("taxonomy/items.toml") && msg.contains("snowshoes") && msg.contains("parent"),
        "{msg}"
    );
    write(
        &kb,
        "taxonomy/items.toml",
        &format!(
            "{items}\n[[category]]\nid = \"snowshoes\"\nkind = \"belonging\"\ndistinct = true\ngeneric = [\"gear\"]\nwords = [\"snowshoe\"]\nsource = \"test\"\n"
        ),
    );
    let (_, msg) = load_err(&kb);
    assert!(msg.contains("generic") && msg.contains("`gear`"), "{msg}");
    write(&kb, "taxonomy/extra.toml", "[[category]]\n");
    let (_, msg) = load_err(&kb);
    assert!(msg.contains("taxonomy/extra.toml"), "{msg}");
}
