//! Any text as a scenario file: `ScenarioFile::parse` returns a scenario or an error, never
//! panics; a parsed scenario validates (against the lost-girl map and the embedded
//! knowledge base) or is refused; a valid one's wire briefing passes the wire protocol's
//! validation, and its drone ids are `uav-1` .. `uav-N`.
#![no_main]

use std::sync::LazyLock;

use cairn_kb::{KnowledgeBase, MapData, ScenarioFile};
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
    let Ok(s) = ScenarioFile::parse("fuzz.toml", text) else {
        return;
    };
    let (kb, map) = &*FIXTURE;
    if s.validate("fuzz.toml", map, kb).is_ok() {
        let b = s.briefing(map);
        b.validate()
            .unwrap_or_else(|e| panic!("a valid scenario's briefing is refused on the wire: {e}"));
        assert_eq!(s.drone_ids().len(), usize::from(s.briefing.drones));
    }
});
