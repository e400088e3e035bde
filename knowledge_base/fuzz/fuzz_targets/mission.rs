//! Any text as a mission file: `MissionFile::parse` returns a mission or an error naming
//! the field, never panics; a parsed briefing validates (against the lost-girl map and the
//! embedded knowledge base) or is refused naming its field; and the wire briefing a valid
//! mission makes passes the wire protocol's own validation (what the drones will accept).
#![no_main]

use std::sync::LazyLock;

use cairn_kb::{KnowledgeBase, MapData, MissionFile};
use cairn_proto::validate::Validate;
use libfuzzer_sys::fuzz_target;

static FIXTURE: LazyLock<(KnowledgeBase, MapData)> = LazyLock::new(|| {
    (
        KnowledgeBase::embedded().expect("the embedded knowledge base loads"),
        MapData::parse(
            "rocky_lake.geojson",
            include_str!("../../scenarios/maps/rocky_lake.geojson"),
        )
        .expect("the lost-girl map parses"),
    )
});

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(m) = MissionFile::parse("fuzz.toml", text) else {
        return;
    };
    let (kb, map) = &*FIXTURE;
    match m.briefing.validate("fuzz.toml", map, kb) {
        Ok(()) => {
            let b = m
                .briefing
                .to_briefing(map, &map.file, usize::from(m.briefing.drones));
            b.validate().unwrap_or_else(|e| {
                panic!("a valid mission's briefing is refused on the wire: {e}")
            });
        }
        Err(e) => assert!(e.field.starts_with("briefing."), "error names {}", e.field),
    }
});
