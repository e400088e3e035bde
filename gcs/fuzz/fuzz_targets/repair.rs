//! Any text as a model's answer: `repair` returns the JSON it could make of it or an error,
//! never panics; a well-formed JSON object comes back unchanged but for enum spelling, with
//! no other fix; what it returns is a fixed point (repairing its JSON again changes
//! nothing); and the pipeline's next steps (the stage types' serde and `validate()`, with
//! the lost-girl mission's area, map features and the embedded knowledge base) return Ok or
//! an error, and what validates round-trips through JSON.
#![no_main]

use std::sync::LazyLock;

use cairn_gcs::pipeline::repair::{Fix, repair};
use cairn_gcs::pipeline::types::{
    EthicsOpinion, PlanOutput, ReclassifyOutput, RegulatoryOpinion, RelevanceOutput, SafetyOpinion,
    StageOutput, TacticsOutput, ValidationContext,
};
use cairn_kb::{KnowledgeBase, MapData, MissionFile};
use cairn_proto::GeoPolygon;
use libfuzzer_sys::fuzz_target;
use serde_json::Value;

struct Fixture {
    kb: KnowledgeBase,
    area: GeoPolygon,
    features: Vec<String>,
}

static FIX: LazyLock<Fixture> = LazyLock::new(|| {
    let mission = MissionFile::parse(
        "lost_girl_bear_lake.toml",
        include_str!("../../../knowledge_base/scenarios/missions/lost_girl_bear_lake.toml"),
    )
    .expect("the lost-girl mission parses");
    let map = MapData::parse(
        "rocky_lake.geojson",
        include_str!("../../../knowledge_base/scenarios/maps/rocky_lake.geojson"),
    )
    .expect("its map parses");
    Fixture {
        kb: KnowledgeBase::embedded().expect("the embedded knowledge base loads"),
        area: GeoPolygon::new(mission.briefing.geofence.clone()),
        features: map
            .features
            .iter()
            .filter_map(|f| f.name().map(str::to_owned))
            .collect(),
    }
});

fn typed<T: StageOutput + PartialEq>(v: &Value, cx: &ValidationContext<'_>) {
    let Ok(out) = serde_json::from_value::<T>(v.clone()) else {
        return;
    };
    if out.validate(cx).is_ok() {
        let json = serde_json::to_value(&out).expect("a stage output serialises");
        let back: T = serde_json::from_value(json).expect("a serialised stage output parses");
        assert_eq!(back, out);
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(raw) = std::str::from_utf8(data) else {
        return;
    };
    let result = repair(raw);
    // Well-formed JSON objects need nothing but the enum spelling.
    if let Ok(Value::Object(plain)) = serde_json::from_str::<Value>(raw.trim()) {
        let (v, fixes) = result
            .clone()
            .unwrap_or_else(|e| panic!("a JSON object was refused: {e}"));
        assert!(
            fixes.iter().all(|f| *f == Fix::EnumCase),
            "a JSON object got {fixes:?}"
        );
        assert_eq!(
            v.as_object().map(|o| o.keys().collect::<Vec<_>>()),
            Some(plain.keys().collect::<Vec<_>>()),
            "a JSON object's keys changed"
        );
    }
    let Ok((v, _)) = result else {
        return;
    };
    if v.is_object() {
        let again = repair(&serde_json::to_string(&v).expect("a Value serialises"));
        assert_eq!(
            again,
            Ok((v.clone(), Vec::new())),
            "repair is not a fixed point"
        );
    }
    let f = &*FIX;
    let cx = ValidationContext {
        kb: &f.kb,
        area: Some(&f.area),
        feature_names: f.features.iter().map(String::as_str).collect(),
        max_drones: 7,
    };
    typed::<ReclassifyOutput>(&v, &cx);
    typed::<RelevanceOutput>(&v, &cx);
    typed::<TacticsOutput>(&v, &cx);
    typed::<PlanOutput>(&v, &cx);
    typed::<SafetyOpinion>(&v, &cx);
    typed::<EthicsOpinion>(&v, &cx);
    typed::<RegulatoryOpinion>(&v, &cx);
});
