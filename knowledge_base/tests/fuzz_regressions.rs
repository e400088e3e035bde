//! Inputs the fuzz targets (`knowledge_base/fuzz`, README "Fuzzing") crashed on, kept in
//! `knowledge_base/fuzz/regressions/<target>/`: each is now refused with an error naming the
//! field, or read, without a panic.

use cairn_kb::MapData;

fn regression(target: &str, name: &str) -> String {
    let path = format!(
        "{}/fuzz/regressions/{target}/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// `rows * cols` overflowed (a panic with overflow checks; without them 2^63 × 2 wrapped to 0
/// and an empty grid was accepted, which `elevation_at` then indexed out of bounds).
#[test]
fn an_elevation_grid_whose_cell_count_overflows_is_refused() {
    let text = regression("map", "elevation_grid_rows_times_cols_overflow.geojson");
    let e = MapData::parse("grid.geojson", &text).expect_err("a 2^63 x 2 grid is refused");
    assert_eq!(e.field, "properties.rows", "{e}");
    assert_eq!(e.feature, Some(1), "{e}");
    assert!(e.message.contains("too large"), "{e}");
}
