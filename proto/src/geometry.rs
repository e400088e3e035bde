//! WGS84 positions and a local East-North-Up frame anchored at the mission origin.
//!
//! Conversions go geodetic → ECEF → ENU with the full WGS84 ellipsoid (no flat-earth
//! approximation). Altitudes AMSL are used as ellipsoidal heights: the geoid undulation is
//! nearly constant over a search area, so it cancels in local coordinates.

use geo::{Bearing, Destination, Distance, Geodesic};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// WGS84 semi-major axis, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);
const WGS84_EP2: f64 = (WGS84_A * WGS84_A - WGS84_B * WGS84_B) / (WGS84_B * WGS84_B);

/// A horizontal WGS84 position in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatLon {
    pub lat: f64,
    pub lon: f64,
}

impl LatLon {
    pub const fn new(lat: f64, lon: f64) -> Self {
        Self { lat, lon }
    }

    /// Whether latitude is in [-90, 90] and longitude in [-180, 180].
    pub fn is_valid(&self) -> bool {
        self.lat.is_finite()
            && self.lon.is_finite()
            && (-90.0..=90.0).contains(&self.lat)
            && (-180.0..=180.0).contains(&self.lon)
    }

    /// Geodesic (WGS84 ellipsoid) distance in metres.
    pub fn distance_m(&self, other: &LatLon) -> f64 {
        Geodesic.distance(self.to_geo(), other.to_geo())
    }

    /// Initial geodesic bearing to `other`, degrees clockwise from north in [0, 360).
    pub fn bearing_deg(&self, other: &LatLon) -> f64 {
        Geodesic
            .bearing(self.to_geo(), other.to_geo())
            .rem_euclid(360.0)
    }

    /// The point `distance_m` away along `bearing_deg`.
    pub fn destination(&self, bearing_deg: f64, distance_m: f64) -> LatLon {
        let p = Geodesic.destination(self.to_geo(), bearing_deg, distance_m);
        LatLon {
            lat: p.y(),
            lon: p.x(),
        }
    }

    /// As a georust point (x = lon, y = lat).
    pub fn to_geo(&self) -> geo::Point<f64> {
        geo::Point::new(self.lon, self.lat)
    }
}

/// A WGS84 position with altitude above mean sea level and relative to home, as MAVLink's
/// GLOBAL_POSITION_INT carries both.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoPoint {
    pub lat: f64,
    pub lon: f64,
    /// Altitude above mean sea level, metres.
    pub alt_amsl_m: f64,
    /// Altitude relative to the home position, metres.
    pub alt_rel_m: f64,
}

impl GeoPoint {
    pub const fn new(lat: f64, lon: f64, alt_amsl_m: f64, alt_rel_m: f64) -> Self {
        Self {
            lat,
            lon,
            alt_amsl_m,
            alt_rel_m,
        }
    }

    pub fn latlon(&self) -> LatLon {
        LatLon {
            lat: self.lat,
            lon: self.lon,
        }
    }

    /// Whether coordinates are in range and altitudes finite.
    pub fn is_valid(&self) -> bool {
        self.latlon().is_valid() && self.alt_amsl_m.is_finite() && self.alt_rel_m.is_finite()
    }

    /// Horizontal geodesic distance in metres.
    pub fn distance_m(&self, other: &GeoPoint) -> f64 {
        self.latlon().distance_m(&other.latlon())
    }

    /// Initial bearing to `other`, degrees from north.
    pub fn bearing_deg(&self, other: &GeoPoint) -> f64 {
        self.latlon().bearing_deg(&other.latlon())
    }

    /// Earth-centred, earth-fixed coordinates, metres.
    pub fn to_ecef(&self) -> Vector3<f64> {
        let (lat, lon) = (self.lat.to_radians(), self.lon.to_radians());
        let (slat, clat) = lat.sin_cos();
        let (slon, clon) = lon.sin_cos();
        let n = WGS84_A / (1.0 - WGS84_E2 * slat * slat).sqrt();
        let h = self.alt_amsl_m;
        Vector3::new(
            (n + h) * clat * clon,
            (n + h) * clat * slon,
            (n * (1.0 - WGS84_E2) + h) * slat,
        )
    }

    /// Geodetic position of an ECEF point (Bowring's method refined by Newton steps; sub-mm
    /// near the Earth's surface). `alt_rel_m` is set relative to `home_amsl_m`.
    pub fn from_ecef(ecef: &Vector3<f64>, home_amsl_m: f64) -> GeoPoint {
        let (x, y, z) = (ecef.x, ecef.y, ecef.z);
        let p = (x * x + y * y).sqrt();
        let lon = y.atan2(x);
        let theta = (z * WGS84_A).atan2(p * WGS84_B);
        let (st, ct) = theta.sin_cos();
        let mut lat =
            (z + WGS84_EP2 * WGS84_B * st.powi(3)).atan2(p - WGS84_E2 * WGS84_A * ct.powi(3));
        let mut h = 0.0;
        for _ in 0..3 {
            let slat = lat.sin();
            let n = WGS84_A / (1.0 - WGS84_E2 * slat * slat).sqrt();
            h = if lat.cos().abs() > 1e-9 {
                p / lat.cos() - n
            } else {
                z.abs() / slat.abs() - n * (1.0 - WGS84_E2)
            };
            lat = z.atan2(p * (1.0 - WGS84_E2 * n / (n + h)));
        }
        GeoPoint {
            lat: lat.to_degrees(),
            lon: lon.to_degrees(),
            alt_amsl_m: h,
            alt_rel_m: h - home_amsl_m,
        }
    }
}

/// A point in the local East-North-Up frame, metres from the frame origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Enu {
    pub e: f64,
    pub n: f64,
    pub u: f64,
}

impl Enu {
    pub const fn new(e: f64, n: f64, u: f64) -> Self {
        Self { e, n, u }
    }
    /// Horizontal distance to another ENU point.
    pub fn horizontal_distance(&self, other: &Enu) -> f64 {
        (self.e - other.e).hypot(self.n - other.n)
    }
    pub fn norm(&self) -> f64 {
        (self.e * self.e + self.n * self.n + self.u * self.u).sqrt()
    }
}

/// A local tangent-plane frame anchored at the mission origin (normally home).
#[derive(Debug, Clone, PartialEq)]
pub struct EnuFrame {
    origin: GeoPoint,
    origin_ecef: Vector3<f64>,
    /// Rotates ECEF offsets into ENU.
    ecef_to_enu: Matrix3<f64>,
}

impl EnuFrame {
    pub fn new(origin: GeoPoint) -> Self {
        let (slat, clat) = origin.lat.to_radians().sin_cos();
        let (slon, clon) = origin.lon.to_radians().sin_cos();
        let ecef_to_enu = Matrix3::new(
            -slon,
            clon,
            0.0, //
            -slat * clon,
            -slat * slon,
            clat, //
            clat * clon,
            clat * slon,
            slat,
        );
        Self {
            origin,
            origin_ecef: origin.to_ecef(),
            ecef_to_enu,
        }
    }

    pub fn origin(&self) -> &GeoPoint {
        &self.origin
    }

    /// Home altitude AMSL that `alt_rel_m` is measured from.
    fn home_amsl(&self) -> f64 {
        self.origin.alt_amsl_m - self.origin.alt_rel_m
    }

    pub fn to_enu(&self, p: &GeoPoint) -> Enu {
        let v = self.ecef_to_enu * (p.to_ecef() - self.origin_ecef);
        Enu {
            e: v.x,
            n: v.y,
            u: v.z,
        }
    }

    pub fn to_geo(&self, p: &Enu) -> GeoPoint {
        let ecef = self.origin_ecef + self.ecef_to_enu.transpose() * Vector3::new(p.e, p.n, p.u);
        GeoPoint::from_ecef(&ecef, self.home_amsl())
    }

    /// A horizontal position at the origin's altitude, in ENU (for 2-D geometry).
    pub fn latlon_to_enu(&self, p: &LatLon) -> Enu {
        self.to_enu(&GeoPoint::new(
            p.lat,
            p.lon,
            self.origin.alt_amsl_m,
            self.origin.alt_rel_m,
        ))
    }

    pub fn enu_to_latlon(&self, p: &Enu) -> LatLon {
        self.to_geo(p).latlon()
    }
}

/// A polygon in WGS84: an outer ring and optional holes (an island in a lake, a clearing in
/// a forest); rings need not repeat their first vertex.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoPolygon {
    pub exterior: Vec<LatLon>,
    /// Interior rings; absent on the wire when there are none (geofences and sweep areas).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub holes: Vec<Vec<LatLon>>,
}

impl GeoPolygon {
    pub fn new(exterior: Vec<LatLon>) -> Self {
        Self {
            exterior,
            holes: Vec::new(),
        }
    }

    pub fn with_holes(exterior: Vec<LatLon>, holes: Vec<Vec<LatLon>>) -> Self {
        Self { exterior, holes }
    }

    /// As a georust polygon (x = lon, y = lat), holes included.
    pub fn to_geo(&self) -> geo::Polygon<f64> {
        let ring = |r: &[LatLon]| -> geo::LineString<f64> {
            r.iter()
                .map(|p| geo::coord! { x: p.lon, y: p.lat })
                .collect()
        };
        geo::Polygon::new(
            ring(&self.exterior),
            self.holes.iter().map(|h| ring(h)).collect(),
        )
    }

    /// Checks vertex count and coordinate ranges.
    pub fn check(&self) -> Result<(), PolygonError> {
        if self.exterior.len() < 3 {
            return Err(PolygonError::TooFewVertices {
                vertices: self.exterior.len(),
            });
        }
        if let Some(i) = self.exterior.iter().position(|p| !p.is_valid()) {
            return Err(PolygonError::InvalidVertex { vertex: i });
        }
        for (h, hole) in self.holes.iter().enumerate() {
            if hole.len() < 3 {
                return Err(PolygonError::HoleTooFewVertices {
                    hole: h,
                    vertices: hole.len(),
                });
            }
            if let Some(i) = hole.iter().position(|p| !p.is_valid()) {
                return Err(PolygonError::HoleInvalidVertex { hole: h, vertex: i });
            }
        }
        Ok(())
    }
}

/// Why a [`GeoPolygon`] is unusable (from [`GeoPolygon::check`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PolygonError {
    #[error("polygon has {vertices} vertices, needs at least 3")]
    TooFewVertices { vertices: usize },
    #[error("vertex {vertex} is not a valid WGS84 position")]
    InvalidVertex { vertex: usize },
    #[error("hole {hole} has {vertices} vertices, needs at least 3")]
    HoleTooFewVertices { hole: usize, vertices: usize },
    #[error("hole {hole} vertex {vertex} is not a valid WGS84 position")]
    HoleInvalidVertex { hole: usize, vertex: usize },
}

#[cfg(test)]
mod tests {
    use super::*;

    const HOME: GeoPoint = GeoPoint::new(40.3428, -105.6836, 2900.0, 0.0);

    #[test]
    fn ecef_of_equator_prime_meridian_is_semi_major_axis() {
        let v = GeoPoint::new(0.0, 0.0, 0.0, 0.0).to_ecef();
        assert!((v.x - WGS84_A).abs() < 1e-6 && v.y.abs() < 1e-6 && v.z.abs() < 1e-6);
        let pole = GeoPoint::new(90.0, 0.0, 0.0, 0.0).to_ecef();
        assert!((pole.z - WGS84_B).abs() < 1e-6);
    }

    #[test]
    fn enu_axes_point_east_north_up() {
        let f = EnuFrame::new(HOME);
        let north = f.to_enu(&GeoPoint::new(
            HOME.lat + 0.001,
            HOME.lon,
            HOME.alt_amsl_m,
            0.0,
        ));
        assert!(
            north.n > 110.0 && north.n < 112.0 && north.e.abs() < 1e-6,
            "{north:?}"
        );
        let east = f.to_enu(&GeoPoint::new(
            HOME.lat,
            HOME.lon + 0.001,
            HOME.alt_amsl_m,
            0.0,
        ));
        assert!(
            east.e > 84.0 && east.e < 86.0 && east.n.abs() < 0.01,
            "{east:?}"
        );
        let up = f.to_enu(&GeoPoint::new(
            HOME.lat,
            HOME.lon,
            HOME.alt_amsl_m + 30.0,
            30.0,
        ));
        assert!((up.u - 30.0).abs() < 1e-6 && up.e.abs() < 1e-6);
    }

    #[test]
    fn relative_altitude_follows_home() {
        let f = EnuFrame::new(HOME);
        let p = f.to_geo(&Enu::new(100.0, -200.0, 45.0));
        assert!((p.alt_rel_m - p.alt_amsl_m + HOME.alt_amsl_m).abs() < 1e-9);
    }

    #[test]
    fn distance_and_bearing_agree_with_enu_nearby() {
        // At sea level, so the tangent plane and the ellipsoid surface share a scale.
        let home = GeoPoint::new(HOME.lat, HOME.lon, 0.0, 0.0);
        let f = EnuFrame::new(home);
        let target = f.to_geo(&Enu::new(300.0, 400.0, 0.0));
        assert!(
            (home.distance_m(&target) - 500.0).abs() < 0.05,
            "{}",
            home.distance_m(&target)
        );
        let expected = 300.0f64.atan2(400.0).to_degrees();
        assert!((home.bearing_deg(&target) - expected).abs() < 0.01);
        let back = home.latlon().destination(expected, 500.0);
        assert!(back.distance_m(&target.latlon()) < 0.05);
    }

    #[test]
    fn polygon_check_reports_bad_vertex() {
        let p = GeoPolygon::new(vec![
            LatLon::new(0.0, 0.0),
            LatLon::new(1.0, 0.0),
            LatLon::new(91.0, 1.0),
        ]);
        assert!(p.check().unwrap_err().to_string().contains("vertex 2"));
        assert_eq!(p.check(), Err(PolygonError::InvalidVertex { vertex: 2 }));
    }
}
