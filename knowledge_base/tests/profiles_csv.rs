//! Profile numbers against their source tables, `shared/data/isrid_distance_rings.csv` and
//! `shared/data/find_locations.csv` (Koester 2008 / ISRID).

// Tests may unwrap: a panic is a failure with its message.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use cairn_kb::{EcoRegion, KnowledgeBase, Terrain, profile::KM_PER_MILE};

fn data_dir() -> Option<PathBuf> {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let candidates = [
        std::env::var_os("CAIRN_SHARED_DATA").map(PathBuf::from),
        Some(manifest.join("../shared/data")),
        Some(manifest.join("../../shared/data")),
    ];
    candidates
        .into_iter()
        .flatten()
        .find(|p| p.join("isrid_distance_rings.csv").is_file())
}

fn require_data() -> Option<PathBuf> {
    match data_dir() {
        Some(d) => Some(d),
        None if std::env::var("CAIRN_REQUIRE_EXTERNAL").as_deref() == Ok("1") => {
            panic!("shared/data/*.csv not found and CAIRN_REQUIRE_EXTERNAL=1")
        }
        None => {
            println!("skipped: shared/data/*.csv not found (set CAIRN_SHARED_DATA)");
            None
        }
    }
}

fn read_csv(path: PathBuf) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    lines
        .map(|l| {
            let cells: Vec<&str> = l.splitn(header.len(), ',').collect();
            assert_eq!(cells.len(), header.len(), "{}: {l}", path.display());
            header
                .iter()
                .cloned()
                .zip(cells.iter().map(|c| c.trim().to_owned()))
                .collect()
        })
        .collect()
}

fn word<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .unwrap()
        .as_str()
        .unwrap()
        .to_owned()
}

fn opt(s: &str) -> Option<f64> {
    if s.is_empty() {
        None
    } else {
        Some(s.parse().unwrap())
    }
}

#[test]
fn the_papers_profiles_and_autistic_are_present() {
    let kb = KnowledgeBase::embedded().unwrap();
    for id in [
        "child_1_3",
        "child_4_6",
        "child_7_12",
        "hiker",
        "hunter",
        "dementia",
        "despondent",
        "autistic",
    ] {
        assert!(kb.profile(id).is_some(), "missing profile {id}");
    }
}

#[test]
fn distance_rings_equal_the_isrid_table() {
    let Some(dir) = require_data() else { return };
    let rows = read_csv(dir.join("isrid_distance_rings.csv"));
    let kb = KnowledgeBase::embedded().unwrap();
    let mut used_rows = std::collections::BTreeSet::new();
    for p in kb.profiles() {
        for r in &p.distance_rings {
            used_rows.insert(r.isrid_row.clone());
            let eco = word(&r.eco_region);
            let ter = word(&r.terrain);
            let row = rows
                .iter()
                .find(|c| {
                    c["category"] == r.isrid_row && c["eco_region"] == eco && c["terrain"] == ter
                })
                .unwrap_or_else(|| panic!("{}: no CSV row {}/{eco}/{ter}", p.id, r.isrid_row));
            let mi = [Some(r.p25_mi), Some(r.p50_mi), r.p75_mi, Some(r.p95_mi)];
            let csv = [
                &row["p25_mi"],
                &row["p50_mi"],
                &row["p75_mi"],
                &row["p95_mi"],
            ]
            .map(|s| opt(s));
            assert_eq!(mi, csv, "{}: ring {}/{eco}/{ter}", p.id, r.isrid_row);
            let km = [Some(r.p25_km), Some(r.p50_km), r.p75_km, Some(r.p95_km)];
            for (m, k) in mi.iter().zip(km) {
                match (m, k) {
                    (Some(m), Some(k)) => assert!(
                        (m * KM_PER_MILE - k).abs() < 6e-4,
                        "{}: {m} mi vs {k} km",
                        p.id
                    ),
                    (None, None) => {}
                    _ => panic!("{}: miles and km disagree on presence", p.id),
                }
            }
            assert!(
                r.source.contains("isrid_distance_rings.csv") && r.source.contains("Koester"),
                "{}",
                r.source
            );
        }
        // Every CSV row of the categories a profile uses is carried, none left out.
        for row in rows.iter().filter(|c| {
            p.distance_rings
                .iter()
                .any(|r| r.isrid_row == c["category"])
        }) {
            assert!(
                p.distance_rings
                    .iter()
                    .any(|r| r.isrid_row == row["category"]
                        && word(&r.eco_region) == row["eco_region"]
                        && word(&r.terrain) == row["terrain"]),
                "{}: CSV row {:?} not carried",
                p.id,
                row
            );
        }
        // A profile named after an ISRID category uses that category's rows.
        if rows.iter().any(|c| c["category"] == p.id) {
            assert!(
                p.distance_rings.iter().all(|r| r.isrid_row == p.id),
                "{} uses another row",
                p.id
            );
        } else {
            assert!(
                p.rings_note.is_some(),
                "{}: uses other rows without saying why",
                p.id
            );
        }
    }
    assert!(used_rows.contains("child_7_9") && used_rows.contains("child_10_12"));
}

#[test]
fn find_locations_equal_the_table() {
    let Some(dir) = require_data() else { return };
    let rows = read_csv(dir.join("find_locations.csv"));
    let kb = KnowledgeBase::embedded().unwrap();
    for p in kb.profiles() {
        let fl = &p.find_locations;
        let has_own = rows.iter().any(|c| c["category"] == p.id);
        if has_own {
            assert_eq!(fl.row, p.id, "{}: the table has its own row", p.id);
        } else {
            assert_eq!(fl.row, "all", "{}", p.id);
            assert!(
                fl.note.as_deref().is_some_and(|n| n.contains(&p.id)),
                "{}: say why `all` is used",
                p.id
            );
        }
        let csv: Vec<_> = rows.iter().filter(|c| c["category"] == fl.row).collect();
        assert_eq!(csv.len(), fl.shares.len(), "{}", p.id);
        for c in csv {
            let share = fl
                .shares
                .iter()
                .find(|s| word(&s.feature) == c["feature"])
                .unwrap_or_else(|| panic!("{}: feature {} missing", p.id, c["feature"]));
            assert_eq!(
                share.percent,
                c["percent"].parse::<f64>().unwrap(),
                "{} {}",
                p.id,
                c["feature"]
            );
            assert!(
                share.source.contains(&c["source"]),
                "{}: cite {}",
                p.id,
                c["source"]
            );
        }
    }
}

#[test]
fn ring_lookup_prefers_exact_match_then_any_then_widest() {
    let kb = KnowledgeBase::embedded().unwrap();
    let hiker = kb.profile("hiker").unwrap();
    let r = hiker
        .distance_ring(EcoRegion::Temperate, Terrain::Mountainous, None)
        .unwrap();
    assert_eq!((r.p50_mi, r.p95_mi), (1.9, 11.3));
    // No urban hiker row: fall back to the widest hiker ring (dry/mountainous, p95 11.9).
    let r = hiker
        .distance_ring(EcoRegion::Urban, Terrain::Flat, None)
        .unwrap();
    assert_eq!(r.p95_mi, 11.9);
    // A child 7-12 of known age gets its own band; unknown age the wider of the two.
    let c = kb.profile("child_7_12").unwrap();
    let r8 = c
        .distance_ring(EcoRegion::Temperate, Terrain::Flat, Some(8))
        .unwrap();
    assert_eq!(r8.isrid_row, "child_7_9");
    let r11 = c
        .distance_ring(EcoRegion::Temperate, Terrain::Flat, Some(11))
        .unwrap();
    assert_eq!(r11.isrid_row, "child_10_12");
    let unknown = c
        .distance_ring(EcoRegion::Temperate, Terrain::Flat, None)
        .unwrap();
    assert_eq!(unknown.p95_mi, 6.2);
    // The toddler rows are `any` terrain: a mountainous query uses the temperate/any row.
    let t = kb.profile("child_1_3").unwrap();
    assert_eq!(
        t.distance_ring(EcoRegion::Temperate, Terrain::Mountainous, None)
            .unwrap()
            .p95_mi,
        2.0
    );
}
