//! Geodetic ↔ ENU conversions round-trip to under 1 cm anywhere within 20 km of the origin.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test fixtures: a panic is a test failure

use cairn_proto::{Enu, EnuFrame, GeoPoint};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn enu_to_geo_to_enu_under_1cm(
        lat in -85.0..85.0f64, lon in -180.0..180.0f64, alt in -100.0..4500.0f64,
        range in 0.0..20_000.0f64, bearing in 0.0..std::f64::consts::TAU, up in -500.0..3000.0f64,
    ) {
        let frame = EnuFrame::new(GeoPoint::new(lat, lon, alt, 0.0));
        let p = Enu::new(range * bearing.sin(), range * bearing.cos(), up);
        let back = frame.to_enu(&frame.to_geo(&p));
        let err = Enu::new(back.e - p.e, back.n - p.n, back.u - p.u).norm();
        prop_assert!(err < 0.01, "error {err} m at {p:?}");
    }

    #[test]
    fn geo_to_enu_to_geo_under_1cm(
        lat in -85.0..85.0f64, lon in -180.0..180.0f64, alt in -100.0..4500.0f64,
        dlat in -0.18..0.18f64, dlon in -0.18..0.18f64, dalt in -500.0..3000.0f64,
    ) {
        let origin = GeoPoint::new(lat, lon, alt, 0.0);
        let frame = EnuFrame::new(origin);
        let lon2 = (lon + dlon / lat.to_radians().cos().max(0.1) + 540.0).rem_euclid(360.0) - 180.0;
        let p = GeoPoint::new((lat + dlat).clamp(-89.9, 89.9), lon2, alt + dalt, dalt);
        prop_assume!(origin.distance_m(&p) < 20_000.0);
        let back = frame.to_geo(&frame.to_enu(&p));
        // Compare in ECEF metres so longitude wrap and latitude scale do not matter.
        let err = (back.to_ecef() - p.to_ecef()).norm();
        prop_assert!(err < 0.01, "error {err} m for {p:?}");
        prop_assert!((back.alt_rel_m - p.alt_rel_m).abs() < 0.01);
    }
}

#[test]
fn known_offset_matches_independent_reference() {
    // 1 km north of a point at 45° N on the ellipsoid: meridian arc length per degree at 45° is
    // 111 132.95 m (WGS84), so ~0.0089982° of latitude; the ENU up component drops by the
    // Earth's curvature, d²/2R ≈ 0.0785 m.
    let frame = EnuFrame::new(GeoPoint::new(45.0, 7.0, 0.0, 0.0));
    let p = frame.to_enu(&GeoPoint::new(45.0 + 1000.0 / 111_132.95, 7.0, 0.0, 0.0));
    assert!((p.n - 1000.0).abs() < 0.05, "{p:?}");
    assert!(p.e.abs() < 1e-6, "{p:?}");
    assert!((p.u + 0.0785).abs() < 0.002, "{p:?}");
}
