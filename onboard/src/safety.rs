//! The hard safety envelope (DESIGN.md principle 3), modelled on ArduPilot's `AC_Fence`:
//! [`SafetyEnvelope::check_target`] / [`SafetyEnvelope::check_path`] vet a destination before it
//! is used, [`SafetyEnvelope::check`] returns the set of breaches (actual, and predicted from
//! the stopping distance at the current speed), and breach actions are the [`FailsafeAction`]
//! enum. A failsafe latches and overrides the mission until cleared.
//!
//! Only this module can construct an [`ApprovedCommand`], the one type the MAVLink link accepts.
//! The envelope depends on nothing that plans or reasons; it is sans-IO (time is an input).
//!
//! Geometry runs in the local ENU frame anchored at home (`cairn_proto::EnuFrame`), with
//! georust `geo` polygons whose x = east and y = north, in metres.

use crate::vehicle_state::VehicleState;
use cairn_proto::{EnuFrame, GeoPoint, GeoPolygon, GpsFix, LatLon, MissionTime};
use geo::{
    BooleanOps, BoundingRect, Contains, Distance, Euclidean, Line, LineString, MultiPolygon,
    Polygon, Rect, coord,
};
use serde::{Deserialize, Serialize};
use std::fmt;

/// What to do about a breach. Ordered by severity: a latched failsafe only escalates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeAction {
    /// Stop and hold position (brake).
    Hold,
    /// Return to launch and land there.
    Rtl,
    /// Land where it is.
    Land,
}

impl fmt::Display for FailsafeAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FailsafeAction::Hold => "hold",
            FailsafeAction::Rtl => "rtl",
            FailsafeAction::Land => "land",
        })
    }
}

/// Whether a target above the ceiling (or below the floor) is moved to the limit or refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AltitudePolicy {
    #[default]
    Clamp,
    Refuse,
}

/// Breach actions per kind of breach.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BreachActions {
    /// Outside the inclusion area, inside an exclusion zone, or beyond max range.
    pub fence: FailsafeAction,
    /// Above the ceiling.
    pub altitude: FailsafeAction,
    /// The stopping point at the current velocity lies outside the envelope.
    pub predicted: FailsafeAction,
    /// Battery at the reserve (percentage plus energy to return home).
    pub battery_reserve: FailsafeAction,
    /// Battery at the critical level.
    pub battery_critical: FailsafeAction,
    /// GPS fix lost (below 3-D) while flying.
    pub gps_loss: FailsafeAction,
}

impl Default for BreachActions {
    fn default() -> Self {
        Self {
            fence: FailsafeAction::Rtl,
            altitude: FailsafeAction::Rtl,
            predicted: FailsafeAction::Hold,
            battery_reserve: FailsafeAction::Rtl,
            battery_critical: FailsafeAction::Land,
            gps_loss: FailsafeAction::Land,
        }
    }
}

/// Safety envelope configuration (`[safety]` in the TOML file).
///
/// Accepted ranges ([`SafetyConfig::validate`]): altitudes `max_alt_rel_m` (0, 10000] m and
/// `min_alt_rel_m` [0, max_alt_rel_m), `return_climb_alt_m` [0, 10000] m; `max_range_m`
/// (0, 100000] m; `fence_margin_m` [0, 10000] m; speeds (0, 100] m/s; `max_decel_m_s2`
/// (0, 100] m/s²; `reaction_time_s` [0, 60] s; `return_loiter_s` [0, 3600] s; percentages
/// [0, 100); `battery_drain_pct_per_min` (0, 100].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Lowest target altitude above home, m (takeoff and landing are exempt).
    pub min_alt_rel_m: f64,
    /// Highest altitude above home, m. Default 120 m: the FAA Part 107 400 ft limit.
    pub max_alt_rel_m: f64,
    /// Clamp out-of-range target altitudes to the limit, or refuse the target.
    pub altitude_policy: AltitudePolicy,
    /// Largest horizontal distance from home, m.
    pub max_range_m: f64,
    /// Inclusion polygons (WGS84): the allowed area is their union (overlapping polygons
    /// join, so a path may cross from one into another); empty = range limit only.
    pub inclusion: Vec<GeoPolygon>,
    /// Exclusion polygons (WGS84): no target or path may enter them.
    pub exclusion: Vec<GeoPolygon>,
    /// Targets and paths keep this distance from every fence edge, m.
    pub fence_margin_m: f64,
    /// Fastest commanded horizontal speed, m/s; faster requests are clamped.
    pub max_speed_m_s: f64,
    /// Deceleration assumed for the stopping distance, m/s².
    pub max_decel_m_s2: f64,
    /// Delay before braking starts, s (adds `v * t` to the stopping distance).
    pub reaction_time_s: f64,
    /// Battery percentage that must remain on landing.
    pub battery_reserve_pct: f64,
    /// Battery percentage at which the aircraft lands where it is.
    pub battery_critical_pct: f64,
    /// Assumed battery drain, percent per minute, until a faster drain is observed.
    pub battery_drain_pct_per_min: f64,
    /// Extra percentage on top of the energy to return home.
    pub return_margin_pct: f64,
    /// The return-energy estimate flies the autopilot's RTL profile: climb to
    /// `return_climb_alt_m` (PX4 RTL_RETURN_ALT 60 m; ArduPilot RTL_ALT 15 m) at
    /// `climb_speed_m_s`, fly home at `return_speed_m_s`, hover `return_loiter_s`, descend
    /// at `descent_speed_m_s` (PX4 MPC_LAND_SPEED 0.7 m/s).
    pub return_climb_alt_m: f64,
    pub climb_speed_m_s: f64,
    pub return_speed_m_s: f64,
    pub return_loiter_s: f64,
    pub descent_speed_m_s: f64,
    /// Failsafe action per breach kind.
    pub actions: BreachActions,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            min_alt_rel_m: 5.0,
            max_alt_rel_m: 120.0,
            altitude_policy: AltitudePolicy::Clamp,
            max_range_m: 2000.0,
            inclusion: Vec::new(),
            exclusion: Vec::new(),
            fence_margin_m: 10.0,
            max_speed_m_s: 12.0,
            max_decel_m_s2: 3.0,
            reaction_time_s: 0.5,
            battery_reserve_pct: 25.0,
            battery_critical_pct: 12.0,
            battery_drain_pct_per_min: 2.0,
            return_margin_pct: 3.0,
            return_climb_alt_m: 60.0,
            climb_speed_m_s: 2.5,
            return_speed_m_s: 5.0,
            return_loiter_s: 5.0,
            descent_speed_m_s: 0.7,
            actions: BreachActions::default(),
        }
    }
}

/// A configuration value that does not make sense, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct SafetyConfigError {
    pub field: String,
    pub reason: String,
}

impl SafetyConfig {
    /// Checks every field; `prefix` is prepended to field names (e.g. `safety`).
    pub fn validate(&self, prefix: &str) -> Result<(), SafetyConfigError> {
        let err = |f: &str, r: String| {
            Err(SafetyConfigError {
                field: format!("{prefix}.{f}"),
                reason: r,
            })
        };
        let pos = |f: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                err(f, format!("{v} must be a positive number"))
            }
        };
        pos("max_alt_rel_m", self.max_alt_rel_m)?;
        if !(self.min_alt_rel_m.is_finite()
            && self.min_alt_rel_m >= 0.0
            && self.min_alt_rel_m < self.max_alt_rel_m)
        {
            return err(
                "min_alt_rel_m",
                format!("{} must be in [0, max_alt_rel_m)", self.min_alt_rel_m),
            );
        }
        pos("max_range_m", self.max_range_m)?;
        if !(self.fence_margin_m.is_finite() && self.fence_margin_m >= 0.0) {
            return err(
                "fence_margin_m",
                format!("{} must be >= 0", self.fence_margin_m),
            );
        }
        pos("max_speed_m_s", self.max_speed_m_s)?;
        pos("max_decel_m_s2", self.max_decel_m_s2)?;
        if !(self.reaction_time_s.is_finite() && self.reaction_time_s >= 0.0) {
            return err(
                "reaction_time_s",
                format!("{} must be >= 0", self.reaction_time_s),
            );
        }
        for (f, v) in [
            ("battery_reserve_pct", self.battery_reserve_pct),
            ("battery_critical_pct", self.battery_critical_pct),
            ("return_margin_pct", self.return_margin_pct),
        ] {
            if !(v.is_finite() && (0.0..100.0).contains(&v)) {
                return err(f, format!("{v} must be in [0, 100)"));
            }
        }
        if self.battery_critical_pct > self.battery_reserve_pct {
            return err(
                "battery_critical_pct",
                "must not exceed battery_reserve_pct".into(),
            );
        }
        pos("battery_drain_pct_per_min", self.battery_drain_pct_per_min)?;
        pos("return_speed_m_s", self.return_speed_m_s)?;
        pos("climb_speed_m_s", self.climb_speed_m_s)?;
        if !(self.return_climb_alt_m.is_finite() && self.return_climb_alt_m >= 0.0) {
            return err(
                "return_climb_alt_m",
                format!("{} must be >= 0", self.return_climb_alt_m),
            );
        }
        if !(self.return_loiter_s.is_finite() && self.return_loiter_s >= 0.0) {
            return err(
                "return_loiter_s",
                format!("{} must be >= 0", self.return_loiter_s),
            );
        }
        pos("descent_speed_m_s", self.descent_speed_m_s)?;
        // Upper bounds (issue 18: any finite value passed, e.g. a range of 1e300 m), each in
        // its unit; the lower bounds are the checks above.
        for (f, v, lo, hi, unit) in [
            ("max_alt_rel_m", self.max_alt_rel_m, 0.0, 10_000.0, "m"),
            ("max_range_m", self.max_range_m, 0.0, 100_000.0, "m"),
            ("fence_margin_m", self.fence_margin_m, 0.0, 10_000.0, "m"),
            ("max_speed_m_s", self.max_speed_m_s, 0.0, 100.0, "m/s"),
            ("max_decel_m_s2", self.max_decel_m_s2, 0.0, 100.0, "m/s²"),
            ("reaction_time_s", self.reaction_time_s, 0.0, 60.0, "s"),
            (
                "battery_drain_pct_per_min",
                self.battery_drain_pct_per_min,
                0.0,
                100.0,
                "%/min",
            ),
            (
                "return_climb_alt_m",
                self.return_climb_alt_m,
                0.0,
                10_000.0,
                "m",
            ),
            ("climb_speed_m_s", self.climb_speed_m_s, 0.0, 100.0, "m/s"),
            ("return_speed_m_s", self.return_speed_m_s, 0.0, 100.0, "m/s"),
            ("return_loiter_s", self.return_loiter_s, 0.0, 3600.0, "s"),
            (
                "descent_speed_m_s",
                self.descent_speed_m_s,
                0.0,
                100.0,
                "m/s",
            ),
        ] {
            if let Err(r) = cairn_proto::time::check_range(v, lo, hi, unit) {
                return err(f, r.to_string());
            }
        }
        for (name, list) in [
            ("inclusion", &self.inclusion),
            ("exclusion", &self.exclusion),
        ] {
            for (i, p) in list.iter().enumerate() {
                if let Err(r) = p.check() {
                    return err(&format!("{name}[{i}]"), r.to_string());
                }
            }
        }
        Ok(())
    }
}

/// Why a target, a path or a command was refused.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Refusal {
    InvalidCoordinates,
    AboveCeiling {
        alt_rel_m: f64,
        max_m: f64,
    },
    BelowFloor {
        alt_rel_m: f64,
        min_m: f64,
    },
    BeyondRange {
        distance_m: f64,
        max_m: f64,
    },
    OutsideInclusion {
        margin_m: f64,
    },
    InsideExclusion {
        zone: usize,
        margin_m: f64,
    },
    PathLeavesInclusion {
        leg: usize,
        margin_m: f64,
    },
    PathCrossesExclusion {
        leg: usize,
        zone: usize,
        margin_m: f64,
    },
    FailsafeActive {
        action: FailsafeAction,
    },
    NotReady {
        what: String,
    },
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Refusal::InvalidCoordinates => {
                write!(f, "target coordinates are not a valid WGS84 position")
            }
            Refusal::AboveCeiling { alt_rel_m, max_m } => {
                write!(
                    f,
                    "target altitude {alt_rel_m:.1} m is above the {max_m:.0} m ceiling"
                )
            }
            Refusal::BelowFloor { alt_rel_m, min_m } => {
                write!(
                    f,
                    "target altitude {alt_rel_m:.1} m is below the {min_m:.0} m floor"
                )
            }
            Refusal::BeyondRange { distance_m, max_m } => {
                write!(
                    f,
                    "target is {distance_m:.0} m from home, beyond the {max_m:.0} m range"
                )
            }
            Refusal::OutsideInclusion { margin_m } => {
                write!(
                    f,
                    "target is outside the geofence (or within its {margin_m:.0} m margin)"
                )
            }
            Refusal::InsideExclusion { zone, margin_m } => {
                write!(
                    f,
                    "target is inside exclusion zone {zone} (or within its {margin_m:.0} m margin)"
                )
            }
            Refusal::PathLeavesInclusion { leg, margin_m } => {
                write!(
                    f,
                    "path leg {leg} leaves the geofence (or comes within its {margin_m:.0} m margin)"
                )
            }
            Refusal::PathCrossesExclusion {
                leg,
                zone,
                margin_m,
            } => {
                write!(
                    f,
                    "path leg {leg} crosses exclusion zone {zone} (or comes within its {margin_m:.0} m margin)"
                )
            }
            Refusal::FailsafeActive { action } => {
                write!(f, "failsafe `{action}` is active and overrides the mission")
            }
            Refusal::NotReady { what } => write!(f, "not ready: {what}"),
        }
    }
}

/// The envelope's verdict on one target, with its reason.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "verdict", rename_all = "snake_case")]
pub enum TargetDecision {
    Approved {
        target: GeoPoint,
    },
    /// Approved after moving the altitude into the allowed band.
    Clamped {
        target: GeoPoint,
        requested_alt_rel_m: f64,
        reason: String,
    },
    Refused {
        refusal: Refusal,
        reason: String,
    },
}

impl TargetDecision {
    fn refused(refusal: Refusal) -> Self {
        let reason = refusal.to_string();
        TargetDecision::Refused { refusal, reason }
    }
    /// The target to fly to, when approved (possibly clamped).
    pub fn target(&self) -> Option<GeoPoint> {
        match self {
            TargetDecision::Approved { target } | TargetDecision::Clamped { target, .. } => {
                Some(*target)
            }
            TargetDecision::Refused { .. } => None,
        }
    }
    pub fn reason(&self) -> String {
        match self {
            TargetDecision::Approved { .. } => "inside the envelope".into(),
            TargetDecision::Clamped { reason, .. } | TargetDecision::Refused { reason, .. } => {
                reason.clone()
            }
        }
    }
}

/// A flight-affecting action the envelope approved.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Approved {
    Arm,
    Disarm,
    Takeoff {
        alt_rel_m: f64,
    },
    /// Fly to `target` (altitude relative to home) at up to `speed_m_s`.
    Goto {
        target: GeoPoint,
        speed_m_s: f64,
    },
    /// Stop and hold at `at`.
    Hold {
        at: GeoPoint,
    },
    ReturnToLaunch,
    Land,
}

/// The only value the MAVLink link accepts as a flight command. Its fields are private and it
/// has no public constructor: only [`SafetyEnvelope`] makes one. It is not `Clone` and
/// [`crate::autopilot::AutopilotLink::execute`] takes it by value, so an approval is sent at
/// most once; and it goes stale after `[autopilot] approval_max_age_s` (one telemetry
/// interval by default), so an old approval cannot be sent later.
///
/// ```compile_fail
/// use cairn_onboard::safety::ApprovedCommand;
/// fn send_twice(c: ApprovedCommand) -> (ApprovedCommand, ApprovedCommand) {
///     (c.clone(), c)
/// }
/// ```
#[derive(Debug, PartialEq, Serialize)]
pub struct ApprovedCommand {
    action: Approved,
    approved_at: MissionTime,
    reason: String,
}

impl ApprovedCommand {
    fn new(action: Approved, approved_at: MissionTime, reason: impl Into<String>) -> Self {
        Self {
            action,
            approved_at,
            reason: reason.into(),
        }
    }
    pub fn action(&self) -> &Approved {
        &self.action
    }
    pub fn approved_at(&self) -> MissionTime {
        self.approved_at
    }
    pub fn reason(&self) -> &str {
        &self.reason
    }
}

/// A mission (waypoint list) the envelope vetted leg by leg, for upload to the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ApprovedMission {
    waypoints: Vec<GeoPoint>,
    approved_at: MissionTime,
}

impl ApprovedMission {
    pub fn waypoints(&self) -> &[GeoPoint] {
        &self.waypoints
    }
    pub fn approved_at(&self) -> MissionTime {
        self.approved_at
    }
}

/// Why the latched failsafe was not cleared: a breach (the first found) is still active.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("breach still active: {0}")]
pub struct BreachActive(pub Breach);

/// One way the vehicle is (or is about to be) outside the envelope.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Breach {
    AboveCeiling {
        alt_rel_m: f64,
    },
    BeyondRange {
        distance_m: f64,
    },
    OutsideInclusion,
    InsideExclusion {
        zone: usize,
    },
    /// The stopping point (position + stopping distance along the velocity) is outside.
    Predicted {
        stopping_distance_m: f64,
        cause: Box<Breach>,
    },
    BatteryReserve {
        battery_pct: f64,
        needed_pct: f64,
    },
    BatteryCritical {
        battery_pct: f64,
    },
    GpsLoss,
}

impl Breach {
    fn kind(&self) -> &'static str {
        match self {
            Breach::AboveCeiling { .. } => "above_ceiling",
            Breach::BeyondRange { .. } => "beyond_range",
            Breach::OutsideInclusion => "outside_inclusion",
            Breach::InsideExclusion { .. } => "inside_exclusion",
            Breach::Predicted { .. } => "predicted",
            Breach::BatteryReserve { .. } => "battery_reserve",
            Breach::BatteryCritical { .. } => "battery_critical",
            Breach::GpsLoss => "gps_loss",
        }
    }
}

impl fmt::Display for Breach {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Breach::AboveCeiling { alt_rel_m } => {
                write!(f, "altitude {alt_rel_m:.1} m above the ceiling")
            }
            Breach::BeyondRange { distance_m } => {
                write!(f, "{distance_m:.0} m from home, beyond max range")
            }
            Breach::OutsideInclusion => write!(f, "outside the geofence"),
            Breach::InsideExclusion { zone } => write!(f, "inside exclusion zone {zone}"),
            Breach::Predicted {
                stopping_distance_m,
                cause,
            } => {
                write!(
                    f,
                    "predicted breach within stopping distance {stopping_distance_m:.1} m: {cause}"
                )
            }
            Breach::BatteryReserve {
                battery_pct,
                needed_pct,
            } => {
                write!(
                    f,
                    "battery {battery_pct:.1} % at the return reserve ({needed_pct:.1} % needed to return home)"
                )
            }
            Breach::BatteryCritical { battery_pct } => {
                write!(f, "battery {battery_pct:.1} % critical")
            }
            Breach::GpsLoss => write!(f, "GPS fix lost"),
        }
    }
}

/// The result of one continuous check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnvelopeStatus {
    pub breaches: Vec<Breach>,
    /// The action that now overrides the mission, if any (latched).
    pub failsafe: Option<FailsafeAction>,
    /// Set when this check latched or escalated the failsafe.
    pub newly_triggered: Option<(FailsafeAction, String)>,
}

/// A fence polygon in local ENU metres with its bounding box, for a cheap pre-test.
#[derive(Debug, Clone)]
struct Zone {
    poly: Polygon<f64>,
    bbox: Rect<f64>,
}

impl Zone {
    /// The polygon in the local frame (exterior ring only; fence polygons have no holes).
    fn enu_polygon(frame: &EnuFrame, p: &GeoPolygon) -> Polygon<f64> {
        let ring: Vec<_> = p
            .exterior
            .iter()
            .map(|ll| {
                let e = frame.latlon_to_enu(ll);
                coord! { x: e.e, y: e.n }
            })
            .collect();
        Polygon::new(LineString::new(ring), vec![])
    }

    fn new(frame: &EnuFrame, p: &GeoPolygon) -> Option<Zone> {
        Zone::from_polygon(Zone::enu_polygon(frame, p))
    }

    fn from_polygon(poly: Polygon<f64>) -> Option<Zone> {
        let bbox = poly.bounding_rect()?;
        Some(Zone { poly, bbox })
    }

    /// The union of the inclusion polygons as disjoint zones (a union can have holes, e.g.
    /// four strips around a square).
    fn union(frame: &EnuFrame, polys: &[GeoPolygon]) -> Vec<Zone> {
        let mut parts = polys.iter().map(|p| Zone::enu_polygon(frame, p));
        let Some(first) = parts.next() else {
            return Vec::new();
        };
        let merged = parts.fold(MultiPolygon::new(vec![first]), |acc, p| {
            acc.union(&MultiPolygon::new(vec![p]))
        });
        merged.into_iter().filter_map(Zone::from_polygon).collect()
    }

    /// Every boundary edge: the exterior and the holes' rings.
    fn edges(&self) -> impl Iterator<Item = Line<f64>> + '_ {
        std::iter::once(self.poly.exterior())
            .chain(self.poly.interiors())
            .flat_map(|r| r.lines())
    }

    /// Whether the box grown by `m` touches the segment's box (if not, distance > m).
    fn near(&self, a: geo::Coord<f64>, b: geo::Coord<f64>, m: f64) -> bool {
        let (min, max) = (self.bbox.min(), self.bbox.max());
        a.x.max(b.x) >= min.x - m
            && a.x.min(b.x) <= max.x + m
            && a.y.max(b.y) >= min.y - m
            && a.y.min(b.y) <= max.y + m
    }

    /// Whether the segment stays inside the polygon with at least `m` to its edge.
    fn segment_inside(&self, a: geo::Coord<f64>, b: geo::Coord<f64>, m: f64) -> bool {
        if !self.poly.contains(&a) || !self.poly.contains(&b) {
            return false;
        }
        // Both ends inside: the segment stays inside unless it crosses an edge (of the
        // exterior or of a hole), and keeps the margin unless some edge comes within `m`.
        // Edges whose box (grown by m) misses the segment's box are skipped cheaply.
        let seg = Line::new(a, b);
        let (lo_x, hi_x) = (a.x.min(b.x) - m, a.x.max(b.x) + m);
        let (lo_y, hi_y) = (a.y.min(b.y) - m, a.y.max(b.y) + m);
        self.edges().all(|e| {
            let (s, t) = (e.start, e.end);
            s.x.max(t.x) < lo_x
                || s.x.min(t.x) > hi_x
                || s.y.max(t.y) < lo_y
                || s.y.min(t.y) > hi_y
                || Euclidean.distance(&seg, &e) >= m
        })
    }

    /// Whether the segment keeps at least `m` from the polygon (0 when it crosses or is inside).
    fn segment_clear(&self, a: geo::Coord<f64>, b: geo::Coord<f64>, m: f64) -> bool {
        if !self.near(a, b, m) {
            return true;
        }
        if a == b {
            return Euclidean.distance(&geo::Point(a), &self.poly) >= m;
        }
        Euclidean.distance(&Line::new(a, b), &self.poly) >= m
    }
}

/// The hard safety envelope. Build it once home is known.
#[derive(Debug, Clone)]
pub struct SafetyEnvelope {
    config: SafetyConfig,
    frame: EnuFrame,
    home: GeoPoint,
    inclusion: Vec<Zone>,
    exclusion: Vec<Zone>,
    failsafe: Option<(FailsafeAction, String)>,
    /// (time, battery %) at the start of the drain window (airborne samples only).
    drain_anchor: Option<(MissionTime, f64)>,
    /// The drain over closed 30 s windows, smoothed.
    observed_drain_pct_per_min: Option<f64>,
    /// Whether the last check saw the vehicle airborne (a change starts a new window).
    drain_airborne: bool,
    /// The drain over the open window once it is 10 s long (or the last closed one's), when
    /// at least 3 points went.
    window_drain_pct_per_min: Option<f64>,
    /// When [`SafetyEnvelope::check`] last ran: the next check is about as far away, so the
    /// predicted stopping point looks that much further ahead.
    last_check: Option<MissionTime>,
}

/// The longest check interval the look-ahead trusts; a longer gap is a stale link, which
/// the link-loss monitor handles, not a reason to hold at every edge.
const MAX_LOOKAHEAD_S: f64 = 1.0;

impl SafetyEnvelope {
    /// `config` must have passed [`SafetyConfig::validate`].
    pub fn new(config: SafetyConfig, home: GeoPoint) -> Self {
        let frame = EnuFrame::new(GeoPoint::new(home.lat, home.lon, home.alt_amsl_m, 0.0));
        let inclusion = Zone::union(&frame, &config.inclusion);
        let exclusion = config
            .exclusion
            .iter()
            .filter_map(|p| Zone::new(&frame, p))
            .collect();
        Self {
            config,
            frame,
            home,
            inclusion,
            exclusion,
            failsafe: None,
            drain_anchor: None,
            observed_drain_pct_per_min: None,
            window_drain_pct_per_min: None,
            drain_airborne: false,
            last_check: None,
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }
    pub fn home(&self) -> &GeoPoint {
        &self.home
    }
    pub fn frame(&self) -> &EnuFrame {
        &self.frame
    }
    /// The latched failsafe and why.
    pub fn failsafe(&self) -> Option<(FailsafeAction, &str)> {
        self.failsafe.as_ref().map(|(a, r)| (*a, r.as_str()))
    }

    fn xy(&self, p: &LatLon) -> geo::Coord<f64> {
        let e = self.frame.latlon_to_enu(p);
        coord! { x: e.e, y: e.n }
    }

    /// Horizontal checks of one point with margin `m`.
    fn point_refusal(&self, c: geo::Coord<f64>, m: f64) -> Option<Refusal> {
        let range = c.x.hypot(c.y);
        if range > self.config.max_range_m - m.min(self.config.max_range_m) {
            return Some(Refusal::BeyondRange {
                distance_m: range,
                max_m: self.config.max_range_m,
            });
        }
        if !self.inclusion.is_empty() && !self.inclusion.iter().any(|z| z.segment_inside(c, c, m)) {
            return Some(Refusal::OutsideInclusion { margin_m: m });
        }
        if let Some(zone) = self
            .exclusion
            .iter()
            .position(|z| !z.segment_clear(c, c, m))
        {
            return Some(Refusal::InsideExclusion { zone, margin_m: m });
        }
        None
    }

    /// Vets one target point (not the path to it). Altitude is clamped or refused per config.
    pub fn check_target(&self, target: &GeoPoint) -> TargetDecision {
        if !target.is_valid() {
            return TargetDecision::refused(Refusal::InvalidCoordinates);
        }
        let mut t = *target;
        let mut clamp_reason = None;
        let (lo, hi) = (self.config.min_alt_rel_m, self.config.max_alt_rel_m);
        if t.alt_rel_m > hi || t.alt_rel_m < lo {
            if self.config.altitude_policy == AltitudePolicy::Refuse {
                return TargetDecision::refused(if t.alt_rel_m > hi {
                    Refusal::AboveCeiling {
                        alt_rel_m: t.alt_rel_m,
                        max_m: hi,
                    }
                } else {
                    Refusal::BelowFloor {
                        alt_rel_m: t.alt_rel_m,
                        min_m: lo,
                    }
                });
            }
            let alt = t.alt_rel_m.clamp(lo, hi);
            clamp_reason = Some(format!(
                "altitude {:.1} m clamped to {alt:.1} m (allowed {lo:.0} to {hi:.0} m)",
                t.alt_rel_m
            ));
            t.alt_amsl_m += alt - t.alt_rel_m;
            t.alt_rel_m = alt;
        }
        if let Some(r) = self.point_refusal(self.xy(&t.latlon()), self.config.fence_margin_m) {
            return TargetDecision::refused(r);
        }
        match clamp_reason {
            Some(reason) => TargetDecision::Clamped {
                target: t,
                requested_alt_rel_m: target.alt_rel_m,
                reason,
            },
            None => TargetDecision::Approved { target: t },
        }
    }

    fn leg_refusal(&self, leg: usize, a: geo::Coord<f64>, b: geo::Coord<f64>) -> Option<Refusal> {
        let m = self.config.fence_margin_m;
        if !self.inclusion.is_empty() && !self.inclusion.iter().any(|z| z.segment_inside(a, b, m)) {
            return Some(Refusal::PathLeavesInclusion { leg, margin_m: m });
        }
        if let Some(zone) = self
            .exclusion
            .iter()
            .position(|z| !z.segment_clear(a, b, m))
        {
            return Some(Refusal::PathCrossesExclusion {
                leg,
                zone,
                margin_m: m,
            });
        }
        None
    }

    /// Vets a path from `from` (the current position; its own point is not vetted, so a
    /// vehicle near an edge can still leave it inward) through `waypoints`. Returns the
    /// approved (possibly clamped) waypoints, or the first refusal.
    pub fn check_path(
        &self,
        from: &GeoPoint,
        waypoints: &[GeoPoint],
    ) -> Result<Vec<GeoPoint>, Refusal> {
        let mut out = Vec::with_capacity(waypoints.len());
        let mut prev = self.xy(&from.latlon());
        for (leg, w) in waypoints.iter().enumerate() {
            let d = self.check_target(w);
            let Some(t) = d.target() else {
                return Err(match d {
                    TargetDecision::Refused { refusal, .. } => refusal,
                    _ => Refusal::InvalidCoordinates,
                });
            };
            let c = self.xy(&t.latlon());
            if let Some(r) = self.leg_refusal(leg, prev, c) {
                return Err(r);
            }
            prev = c;
            out.push(t);
        }
        Ok(out)
    }

    /// Vets a target and the straight path to it from the vehicle's position, and approves
    /// the move. Refused while a failsafe is active.
    pub fn approve_goto(
        &self,
        state: &VehicleState,
        target: &GeoPoint,
        speed_m_s: f64,
        now: MissionTime,
    ) -> Result<(ApprovedCommand, TargetDecision), Refusal> {
        if let Some((action, _)) = &self.failsafe {
            return Err(Refusal::FailsafeActive { action: *action });
        }
        let Some(from) = state.position else {
            return Err(Refusal::NotReady {
                what: "no vehicle position".into(),
            });
        };
        let decision = self.check_target(target);
        let Some(t) = decision.target() else {
            return Err(match decision {
                TargetDecision::Refused { refusal, .. } => refusal,
                _ => Refusal::InvalidCoordinates,
            });
        };
        if let Some(r) = self.leg_refusal(0, self.xy(&from.latlon()), self.xy(&t.latlon())) {
            return Err(r);
        }
        let speed = if speed_m_s.is_finite() && speed_m_s > 0.0 {
            speed_m_s.min(self.config.max_speed_m_s)
        } else {
            self.config.max_speed_m_s
        };
        let reason = decision.reason();
        Ok((
            ApprovedCommand::new(
                Approved::Goto {
                    target: t,
                    speed_m_s: speed,
                },
                now,
                reason,
            ),
            decision,
        ))
    }

    /// Vets a whole waypoint mission from `from` for upload to the flight controller.
    pub fn approve_mission(
        &self,
        from: &GeoPoint,
        waypoints: &[GeoPoint],
        now: MissionTime,
    ) -> Result<ApprovedMission, Refusal> {
        if let Some((action, _)) = &self.failsafe {
            return Err(Refusal::FailsafeActive { action: *action });
        }
        let waypoints = self.check_path(from, waypoints)?;
        Ok(ApprovedMission {
            waypoints,
            approved_at: now,
        })
    }

    /// Preflight: arming needs a 3-D fix, a position inside the envelope, battery above the
    /// reserve, and the flight controller's own readiness ([`VehicleState::arm_blocker`]).
    pub fn approve_arm(
        &self,
        state: &VehicleState,
        now: MissionTime,
    ) -> Result<ApprovedCommand, Refusal> {
        if let Some((action, _)) = &self.failsafe {
            return Err(Refusal::FailsafeActive { action: *action });
        }
        if matches!(state.gps_fix, GpsFix::NoFix | GpsFix::Fix2d) {
            return Err(Refusal::NotReady {
                what: "no 3-D GPS fix".into(),
            });
        }
        let Some(p) = state.position else {
            return Err(Refusal::NotReady {
                what: "no vehicle position".into(),
            });
        };
        let battery = state.battery_pct.unwrap_or(0.0);
        if battery <= self.config.battery_reserve_pct + self.config.return_margin_pct {
            return Err(Refusal::NotReady {
                what: format!("battery {battery:.0} % is at the reserve"),
            });
        }
        if let Some(r) = self.point_refusal(self.xy(&p.latlon()), 0.0) {
            return Err(r);
        }
        // Never an arm command the flight controller has not said it would take.
        if let Some(why) = state.arm_blocker(now) {
            return Err(Refusal::NotReady {
                what: format!("flight controller not ready: {why}"),
            });
        }
        Ok(ApprovedCommand::new(
            Approved::Arm,
            now,
            "preflight checks passed",
        ))
    }

    pub fn approve_takeoff(
        &self,
        alt_rel_m: f64,
        now: MissionTime,
    ) -> Result<ApprovedCommand, Refusal> {
        if let Some((action, _)) = &self.failsafe {
            return Err(Refusal::FailsafeActive { action: *action });
        }
        if !alt_rel_m.is_finite() || alt_rel_m <= 0.0 {
            return Err(Refusal::BelowFloor {
                alt_rel_m,
                min_m: self.config.min_alt_rel_m,
            });
        }
        let alt = alt_rel_m.min(self.config.max_alt_rel_m);
        Ok(ApprovedCommand::new(
            Approved::Takeoff { alt_rel_m: alt },
            now,
            "takeoff below the ceiling",
        ))
    }

    /// Holding where the vehicle is, returning home and landing are always safe actions.
    pub fn approve_hold(&self, at: GeoPoint, now: MissionTime) -> ApprovedCommand {
        ApprovedCommand::new(Approved::Hold { at }, now, "hold is always allowed")
    }
    pub fn approve_rtl(&self, now: MissionTime) -> ApprovedCommand {
        ApprovedCommand::new(
            Approved::ReturnToLaunch,
            now,
            "return to launch is always allowed",
        )
    }
    pub fn approve_land(&self, now: MissionTime) -> ApprovedCommand {
        ApprovedCommand::new(Approved::Land, now, "landing is always allowed")
    }
    /// Disarming is only approved on the ground.
    pub fn approve_disarm(
        &self,
        state: &VehicleState,
        now: MissionTime,
    ) -> Result<ApprovedCommand, Refusal> {
        if state.airborne() {
            return Err(Refusal::NotReady {
                what: "vehicle is in the air".into(),
            });
        }
        Ok(ApprovedCommand::new(Approved::Disarm, now, "on the ground"))
    }

    /// Stopping distance at horizontal speed `v`: `v·t_react + v²/(2a)`.
    pub fn stopping_distance(&self, v: f64) -> f64 {
        v * self.config.reaction_time_s + v * v / (2.0 * self.config.max_decel_m_s2)
    }

    /// The battery drain observed, % per minute (windows restart at take-off and landing): the larger of the smoothed 30 s
    /// windows and the latest window once it is 10 s long and 3 points down (an over-estimate only brings the
    /// drone home early; an under-estimate from a smoothed average that still remembers the
    /// hover before a climb brought 40 Wh packs down to the critical level away from home).
    pub fn observed_drain_pct_per_min(&self) -> Option<f64> {
        match (
            self.observed_drain_pct_per_min,
            self.window_drain_pct_per_min,
        ) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }

    /// Battery percentage needed to fly home from `p` and land, plus margin and reserve.
    pub fn battery_needed_pct(&self, p: &GeoPoint) -> f64 {
        let c = self.xy(&p.latlon());
        let cfg = &self.config;
        let alt = p.alt_rel_m.max(0.0);
        let secs = (cfg.return_climb_alt_m - alt).max(0.0) / cfg.climb_speed_m_s
            + c.x.hypot(c.y) / cfg.return_speed_m_s
            + cfg.return_loiter_s
            + alt.max(cfg.return_climb_alt_m) / cfg.descent_speed_m_s;
        let drain = self
            .observed_drain_pct_per_min()
            .unwrap_or(0.0)
            .max(cfg.battery_drain_pct_per_min);
        cfg.battery_reserve_pct + cfg.return_margin_pct + secs / 60.0 * drain
    }

    fn update_drain(&mut self, pct: f64, now: MissionTime) {
        match self.drain_anchor {
            None => self.drain_anchor = Some((now, pct)),
            Some((t0, p0)) => {
                let dt = now.since(t0).as_secs_f64();
                let rate = (p0 - pct).max(0.0) / dt.max(1e-9) * 60.0;
                // Flight controllers report whole percent: a window's own rate counts once
                // it has seen 3 points go (a third off at most), the smoothed one always.
                let resolved = p0 - pct >= 3.0;
                if pct > p0 + 1.0 {
                    self.drain_anchor = Some((now, pct)); // battery swapped or estimate reset
                    self.window_drain_pct_per_min = None;
                } else if dt >= 30.0 {
                    self.observed_drain_pct_per_min = Some(match self.observed_drain_pct_per_min {
                        Some(r) => 0.7 * r + 0.3 * rate,
                        None => rate,
                    });
                    self.window_drain_pct_per_min = resolved.then_some(rate);
                    self.drain_anchor = Some((now, pct));
                } else if dt >= 10.0 && resolved {
                    // The last closed window's rate stays until the open one is as drained.
                    let last = self.window_drain_pct_per_min.unwrap_or(0.0);
                    self.window_drain_pct_per_min = Some(last.max(rate));
                }
            }
        }
    }

    /// Breaches of the current position at `c` / altitude (no margin).
    fn position_breaches(&self, c: geo::Coord<f64>, alt_rel_m: f64, out: &mut Vec<Breach>) {
        if alt_rel_m > self.config.max_alt_rel_m {
            out.push(Breach::AboveCeiling { alt_rel_m });
        }
        let range = c.x.hypot(c.y);
        if range > self.config.max_range_m {
            out.push(Breach::BeyondRange { distance_m: range });
        }
        if !self.inclusion.is_empty() && !self.inclusion.iter().any(|z| z.poly.contains(&c)) {
            out.push(Breach::OutsideInclusion);
        }
        for (zone, z) in self.exclusion.iter().enumerate() {
            if z.near(c, c, 0.0) && z.poly.contains(&c) {
                out.push(Breach::InsideExclusion { zone });
            }
        }
    }

    fn action_for(&self, b: &Breach) -> FailsafeAction {
        let a = &self.config.actions;
        match b {
            Breach::AboveCeiling { .. } => a.altitude,
            Breach::BeyondRange { .. }
            | Breach::OutsideInclusion
            | Breach::InsideExclusion { .. } => a.fence,
            Breach::Predicted { .. } => a.predicted,
            Breach::BatteryReserve { .. } => a.battery_reserve,
            Breach::BatteryCritical { .. } => a.battery_critical,
            Breach::GpsLoss => a.gps_loss,
        }
    }

    /// The continuous check (call on every position update). Only an airborne vehicle
    /// breaches. Latches or escalates the failsafe; never clears it.
    pub fn check(&mut self, state: &VehicleState, now: MissionTime) -> EnvelopeStatus {
        let mut breaches = Vec::new();
        // Windows start again at take-off and landing: time on the ground (waiting to arm)
        // is not the airframe's drain in flight and would dilute the first window.
        if std::mem::replace(&mut self.drain_airborne, state.airborne()) != state.airborne() {
            self.drain_anchor = None;
        }
        if let Some(pct) = state.battery_pct {
            self.update_drain(pct, now);
        }
        let lookahead_s = self
            .last_check
            .map_or(0.0, |t| now.since(t).as_secs_f64().min(MAX_LOOKAHEAD_S));
        self.last_check = Some(now);
        if state.airborne() {
            if let Some(p) = state.position {
                let c = self.xy(&p.latlon());
                self.position_breaches(c, p.alt_rel_m, &mut breaches);
                if breaches.is_empty() {
                    let v = state.ground_speed();
                    // Where it would stop if the hold were sent at the next check.
                    let d = self.stopping_distance(v) + v * lookahead_s;
                    if v > 0.1 {
                        let (vn, ve) = (state.velocity_ned_m_s[0], state.velocity_ned_m_s[1]);
                        let s = coord! { x: c.x + ve / v * d, y: c.y + vn / v * d };
                        // Vertical: climbing stops after v_up·t + v_up²/(2a).
                        let vu = -state.velocity_ned_m_s[2];
                        let alt_stop = p.alt_rel_m
                            + if vu > 0.0 {
                                self.stopping_distance(vu)
                            } else {
                                0.0
                            };
                        let mut predicted = Vec::new();
                        self.position_breaches(s, alt_stop, &mut predicted);
                        if let Some(cause) = predicted.into_iter().next() {
                            breaches.push(Breach::Predicted {
                                stopping_distance_m: d,
                                cause: Box::new(cause),
                            });
                        }
                    }
                }
                if let Some(pct) = state.battery_pct {
                    if pct <= self.config.battery_critical_pct {
                        breaches.push(Breach::BatteryCritical { battery_pct: pct });
                    } else {
                        let needed = self.battery_needed_pct(&p);
                        if pct <= needed {
                            breaches.push(Breach::BatteryReserve {
                                battery_pct: pct,
                                needed_pct: needed,
                            });
                        }
                    }
                }
            }
            // A reported fix below 3-D. Not yet heard is not lost: an agent restarted over
            // a flying vehicle hears its position before its first GPS report (the fault
            // campaign's agent-restart-unacked landed one that way).
            if state.gps_at.is_some() && matches!(state.gps_fix, GpsFix::NoFix | GpsFix::Fix2d) {
                breaches.push(Breach::GpsLoss);
            }
        }
        let mut newly_triggered = None;
        if let Some((b, action)) = breaches
            .iter()
            .map(|b| (b, self.action_for(b)))
            .max_by_key(|(_, a)| *a)
        {
            let escalate = self.failsafe.as_ref().is_none_or(|(cur, _)| action > *cur);
            if escalate {
                let reason = format!("{}: {b}", b.kind());
                self.failsafe = Some((action, reason.clone()));
                newly_triggered = Some((action, reason));
            }
        }
        EnvelopeStatus {
            breaches,
            failsafe: self.failsafe.as_ref().map(|(a, _)| *a),
            newly_triggered,
        }
    }

    /// Clears the latched failsafe (operator resume) if no breach is active now. Battery
    /// breaches can never be cleared in flight.
    pub fn clear_failsafe(
        &mut self,
        state: &VehicleState,
        now: MissionTime,
    ) -> Result<(), BreachActive> {
        let was = self.failsafe.take();
        let mut status = self.check(state, now);
        if status.breaches.is_empty() {
            self.failsafe = None;
            Ok(())
        } else {
            self.failsafe = was.or(self.failsafe.take());
            Err(BreachActive(status.breaches.swap_remove(0)))
        }
    }

    /// The command that carries out the latched failsafe.
    pub fn failsafe_command(
        &self,
        state: &VehicleState,
        now: MissionTime,
    ) -> Option<ApprovedCommand> {
        let (action, reason) = self.failsafe.as_ref()?;
        let action = match action {
            FailsafeAction::Hold => match state.position {
                Some(at) => Approved::Hold { at },
                None => Approved::Land,
            },
            FailsafeAction::Rtl => Approved::ReturnToLaunch,
            FailsafeAction::Land => Approved::Land,
        };
        Some(ApprovedCommand::new(action, now, reason.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle_state::{Flavour, FlightMode, LandedState, TelemetryUpdate};

    const HOME: GeoPoint = GeoPoint::new(47.3977, 8.5456, 488.0, 0.0);

    fn frame() -> EnuFrame {
        EnuFrame::new(HOME)
    }
    fn at(e: f64, n: f64, u: f64) -> GeoPoint {
        let mut p = frame().to_geo(&cairn_proto::Enu::new(e, n, u));
        p.alt_rel_m = u;
        p
    }
    fn square(cx: f64, cy: f64, half: f64) -> GeoPolygon {
        let f = frame();
        GeoPolygon::new(
            [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                .iter()
                .map(|(x, y)| {
                    f.enu_to_latlon(&cairn_proto::Enu::new(cx + x * half, cy + y * half, 0.0))
                })
                .collect(),
        )
    }
    fn envelope() -> SafetyEnvelope {
        let cfg = SafetyConfig {
            inclusion: vec![square(0.0, 0.0, 500.0)],
            exclusion: vec![square(200.0, 0.0, 50.0)],
            ..SafetyConfig::default()
        };
        cfg.validate("safety").unwrap();
        SafetyEnvelope::new(cfg, HOME)
    }
    fn flying(p: GeoPoint, vel_ne: (f64, f64), battery: f64) -> VehicleState {
        let mut s = VehicleState::default();
        let t = MissionTime::ZERO;
        s.apply(
            &TelemetryUpdate::Heartbeat {
                flavour: Flavour::Px4,
                mode: FlightMode::Offboard,
                armed: true,
            },
            t,
        );
        s.apply(&TelemetryUpdate::Landed(LandedState::InAir), t);
        s.apply(
            &TelemetryUpdate::Gps {
                fix: GpsFix::Fix3d,
                satellites: 12,
            },
            t,
        );
        s.apply(
            &TelemetryUpdate::Battery {
                remaining_pct: Some(battery),
                voltage_v: Some(16.0),
            },
            t,
        );
        s.apply(
            &TelemetryUpdate::Position {
                position: p,
                velocity_ned_m_s: [vel_ne.0, vel_ne.1, 0.0],
                heading_deg: 0.0,
            },
            t,
        );
        s
    }

    #[test]
    fn a_vehicle_flying_before_its_first_gps_report_is_not_a_gps_loss_and_a_reported_loss_is() {
        let mut env = envelope();
        let mut s = flying(at(100.0, 100.0, 40.0), (0.0, 0.0), 80.0);
        // What a freshly started agent knows of a vehicle already in the air.
        s.gps_fix = GpsFix::NoFix;
        s.gps_at = None;
        let t = MissionTime::from_millis(1_000);
        let status = env.check(&s, t);
        assert!(env.failsafe().is_none(), "{status:?}");
        // Arming still needs a reported 3-D fix.
        assert!(env.approve_arm(&s, t).is_err());
        s.apply(
            &TelemetryUpdate::Gps {
                fix: GpsFix::NoFix,
                satellites: 0,
            },
            t,
        );
        env.check(&s, MissionTime::from_millis(1_100));
        assert_eq!(env.failsafe().map(|(a, _)| a), Some(FailsafeAction::Land));
    }

    #[test]
    fn target_inside_is_approved_and_outside_refused_with_reason() {
        let env = envelope();
        assert!(matches!(
            env.check_target(&at(100.0, 100.0, 40.0)),
            TargetDecision::Approved { .. }
        ));
        let d = env.check_target(&at(600.0, 0.0, 40.0));
        assert!(
            matches!(
                d,
                TargetDecision::Refused {
                    refusal: Refusal::BeyondRange { .. } | Refusal::OutsideInclusion { .. },
                    ..
                }
            ),
            "{d:?}"
        );
        // Within the 10 m margin of the inclusion edge.
        let d = env.check_target(&at(0.0, 495.0, 40.0));
        assert!(
            d.reason().contains("outside the geofence"),
            "{}",
            d.reason()
        );
        let d = env.check_target(&at(200.0, 0.0, 40.0));
        assert!(matches!(
            d,
            TargetDecision::Refused {
                refusal: Refusal::InsideExclusion { zone: 0, .. },
                ..
            }
        ));
        // Near, but outside, the exclusion margin.
        assert!(env.check_target(&at(200.0, 65.0, 40.0)).target().is_some());
        assert!(env.check_target(&at(200.0, 55.0, 40.0)).target().is_none());
    }

    #[test]
    fn altitude_is_clamped_or_refused_per_policy() {
        let env = envelope();
        let d = env.check_target(&at(10.0, 10.0, 200.0));
        let TargetDecision::Clamped {
            target,
            requested_alt_rel_m,
            reason,
        } = d
        else {
            panic!("{d:?}")
        };
        assert_eq!(target.alt_rel_m, 120.0);
        assert!(
            (target.alt_amsl_m - (HOME.alt_amsl_m + 120.0)).abs() < 0.1,
            "{}",
            target.alt_amsl_m
        );
        assert_eq!(requested_alt_rel_m, 200.0);
        assert!(reason.contains("clamped"));
        let mut cfg = env.config().clone();
        cfg.altitude_policy = AltitudePolicy::Refuse;
        let env = SafetyEnvelope::new(cfg, HOME);
        assert!(matches!(
            env.check_target(&at(10.0, 10.0, 200.0)),
            TargetDecision::Refused {
                refusal: Refusal::AboveCeiling { .. },
                ..
            }
        ));
        assert!(matches!(
            env.check_target(&at(10.0, 10.0, 1.0)),
            TargetDecision::Refused {
                refusal: Refusal::BelowFloor { .. },
                ..
            }
        ));
    }

    #[test]
    fn path_through_exclusion_is_refused_even_if_endpoints_are_fine() {
        let env = envelope();
        let from = at(0.0, 0.0, 30.0);
        let r = env.check_path(&from, &[at(400.0, 0.0, 30.0)]).unwrap_err();
        assert!(
            matches!(
                r,
                Refusal::PathCrossesExclusion {
                    leg: 0,
                    zone: 0,
                    ..
                }
            ),
            "{r:?}"
        );
        assert!(r.to_string().contains("crosses exclusion zone 0"));
        // Around it is fine.
        let ok = env
            .check_path(&from, &[at(0.0, 150.0, 30.0), at(400.0, 150.0, 30.0)])
            .unwrap();
        assert_eq!(ok.len(), 2);
        // Second leg refused, named.
        let r = env
            .check_path(
                &from,
                &[
                    at(0.0, 150.0, 30.0),
                    at(400.0, 0.0, 30.0),
                    at(400.0, -150.0, 30.0),
                ],
            )
            .unwrap_err();
        assert!(
            matches!(r, Refusal::PathCrossesExclusion { leg: 1, .. }),
            "{r:?}"
        );
    }

    #[test]
    fn overlapping_inclusion_polygons_are_one_area_and_a_ring_keeps_its_hole() {
        let rect = |e0: f64, n0: f64, e1: f64, n1: f64| {
            let f = frame();
            let ll = |e: f64, n: f64| f.enu_to_latlon(&cairn_proto::Enu::new(e, n, 0.0));
            GeoPolygon::new(vec![ll(e0, n0), ll(e1, n0), ll(e1, n1), ll(e0, n1)])
        };
        let cfg = |inclusion| SafetyConfig {
            inclusion,
            ..SafetyConfig::default()
        };
        // Two overlapping squares: a path from deep in one to deep in the other crosses the
        // shared edges, yet never leaves the union.
        let env = SafetyEnvelope::new(
            cfg(vec![
                rect(-300.0, -300.0, 50.0, 300.0),
                rect(-50.0, -300.0, 300.0, 300.0),
            ]),
            HOME,
        );
        assert!(
            env.check_path(&at(-250.0, 0.0, 30.0), &[at(250.0, 0.0, 30.0)])
                .is_ok()
        );
        // Four strips around a square: the middle is a hole in the union.
        let env = SafetyEnvelope::new(
            cfg(vec![
                rect(-400.0, -400.0, 400.0, -200.0),
                rect(-400.0, 200.0, 400.0, 400.0),
                rect(-400.0, -400.0, -200.0, 400.0),
                rect(200.0, -400.0, 400.0, 400.0),
            ]),
            HOME,
        );
        assert!(env.check_target(&at(0.0, 0.0, 30.0)).target().is_none());
        assert!(env.check_target(&at(-300.0, 0.0, 30.0)).target().is_some());
        // Along the ring is fine; straight across the hole is not.
        assert!(
            env.check_path(
                &at(-300.0, -300.0, 30.0),
                &[at(300.0, -300.0, 30.0), at(300.0, 300.0, 30.0)]
            )
            .is_ok()
        );
        let r = env
            .check_path(&at(-300.0, 0.0, 30.0), &[at(300.0, 0.0, 30.0)])
            .unwrap_err();
        assert!(
            matches!(r, Refusal::PathLeavesInclusion { leg: 0, .. }),
            "{r:?}"
        );
    }

    #[test]
    fn the_predicted_stop_looks_ahead_by_one_check_interval() {
        let mut env = envelope();
        let v = 10.0;
        let d = env.stopping_distance(v);
        // Heading north: with no earlier check the stop point alone is 1 m inside the edge.
        let p = at(0.0, 500.0 - d - 1.0, 30.0);
        let s = flying(p, (v, 0.0), 90.0);
        let t0 = MissionTime::from_millis(1_000);
        assert!(env.check(&s, t0).breaches.is_empty());
        // The next check comes 0.2 s later: by then it would be 2 m further, so it holds now.
        let mut env2 = envelope();
        env2.check(&flying(at(0.0, 0.0, 30.0), (0.0, 0.0), 90.0), t0);
        let st = env2.check(&s, MissionTime::from_millis(1_200));
        assert!(
            st.breaches
                .iter()
                .any(|b| matches!(b, Breach::Predicted { .. })),
            "{:?}",
            st.breaches
        );
    }

    #[test]
    fn path_leaving_a_concave_inclusion_is_refused() {
        let f = frame();
        let ll = |e: f64, n: f64| f.enu_to_latlon(&cairn_proto::Enu::new(e, n, 0.0));
        // A U shape: the notch between the arms is outside.
        let u = GeoPolygon::new(vec![
            ll(-300.0, -300.0),
            ll(300.0, -300.0),
            ll(300.0, 300.0),
            ll(100.0, 300.0),
            ll(100.0, -100.0),
            ll(-100.0, -100.0),
            ll(-100.0, 300.0),
            ll(-300.0, 300.0),
        ]);
        let env = SafetyEnvelope::new(
            SafetyConfig {
                inclusion: vec![u],
                ..SafetyConfig::default()
            },
            HOME,
        );
        let from = at(-200.0, 200.0, 30.0);
        assert!(env.check_target(&at(200.0, 200.0, 30.0)).target().is_some());
        let r = env
            .check_path(&from, &[at(200.0, 200.0, 30.0)])
            .unwrap_err();
        assert!(
            matches!(r, Refusal::PathLeavesInclusion { leg: 0, .. }),
            "{r:?}"
        );
        assert!(
            env.check_path(
                &from,
                &[
                    at(-200.0, -200.0, 30.0),
                    at(200.0, -200.0, 30.0),
                    at(200.0, 200.0, 30.0)
                ]
            )
            .is_ok()
        );
    }

    #[test]
    fn predicted_breach_uses_stopping_distance() {
        let mut env = envelope();
        // 50 m inside the edge; at 3 m/s stop in 3 m: fine. At 15 m/s stop in 45 m: fine.
        // At 20 m/s: 10 + 66.7 m > 50 m: predicted breach.
        let p = at(0.0, 450.0, 30.0);
        assert!(
            env.check(&flying(p, (3.0, 0.0), 90.0), MissionTime::ZERO)
                .breaches
                .is_empty()
        );
        let s = env.check(&flying(p, (20.0, 0.0), 90.0), MissionTime::ZERO);
        assert!(
            matches!(s.breaches.as_slice(), [Breach::Predicted { .. }]),
            "{s:?}"
        );
        assert_eq!(s.failsafe, Some(FailsafeAction::Hold));
        // Flying away from the edge at the same speed is fine (after clearing).
        assert!(
            env.clear_failsafe(&flying(p, (-20.0, 0.0), 90.0), MissionTime::ZERO)
                .is_ok()
        );
        assert!(env.failsafe().is_none());
    }

    #[test]
    fn failsafe_latches_escalates_and_refuses_mission_commands() {
        let mut env = envelope();
        let outside = at(200.0, 0.0, 30.0);
        let s = env.check(&flying(outside, (0.0, 0.0), 90.0), MissionTime::ZERO);
        assert_eq!(s.breaches, vec![Breach::InsideExclusion { zone: 0 }]);
        assert_eq!(s.failsafe, Some(FailsafeAction::Rtl));
        assert!(s.newly_triggered.is_some());
        // Back inside: still latched, goto refused until cleared.
        let inside = flying(at(0.0, 0.0, 30.0), (0.0, 0.0), 90.0);
        assert_eq!(
            env.check(&inside, MissionTime::ZERO).failsafe,
            Some(FailsafeAction::Rtl)
        );
        let r = env
            .approve_goto(&inside, &at(10.0, 0.0, 30.0), 5.0, MissionTime::ZERO)
            .unwrap_err();
        assert!(matches!(
            r,
            Refusal::FailsafeActive {
                action: FailsafeAction::Rtl
            }
        ));
        assert_eq!(
            env.failsafe_command(&inside, MissionTime::ZERO)
                .map(|c| c.action().clone()),
            Some(Approved::ReturnToLaunch)
        );
        // Critical battery escalates to land; a hold-level breach does not downgrade.
        let s = env.check(
            &flying(at(0.0, 0.0, 30.0), (0.0, 0.0), 5.0),
            MissionTime::ZERO,
        );
        assert_eq!(s.failsafe, Some(FailsafeAction::Land));
        assert!(
            env.clear_failsafe(
                &flying(at(0.0, 0.0, 30.0), (0.0, 0.0), 5.0),
                MissionTime::ZERO
            )
            .is_err()
        );
        assert!(env.clear_failsafe(&inside, MissionTime::ZERO).is_ok());
    }

    #[test]
    fn battery_reserve_includes_energy_to_return_home() {
        let mut env = envelope();
        // Near home at 10 m: climb to 60 m, hover, descend at 0.7 m/s: ~2 min = 3.8 %.
        // 33 % is above reserve (25) + margin (3) + that.
        assert!(
            env.check(
                &flying(at(10.0, 0.0, 10.0), (0.0, 0.0), 33.0),
                MissionTime::ZERO
            )
            .breaches
            .is_empty()
        );
        // 450 m out at 60 m: 90 s home + 5 s loiter + 86 s descent at 2 %/min = 6 % more.
        let far = at(0.0, 450.0, 60.0);
        let needed = env.battery_needed_pct(&far);
        assert!(needed > 33.5 && needed < 34.5, "{needed}");
        let s = env.check(&flying(far, (0.0, 0.0), 30.0), MissionTime::ZERO);
        assert!(
            matches!(s.breaches.as_slice(), [Breach::BatteryReserve { .. }]),
            "{s:?}"
        );
        assert_eq!(s.failsafe, Some(FailsafeAction::Rtl));
    }

    #[test]
    fn observed_drain_raises_the_estimate() {
        let mut env = envelope();
        let p = at(0.0, 450.0, 60.0);
        let before = env.battery_needed_pct(&p);
        for (i, pct) in [90.0, 84.0, 78.0].iter().enumerate() {
            let s = flying(p, (0.0, 0.0), *pct);
            env.check(&s, MissionTime::from_millis(i as u64 * 30_000));
        }
        // 6 % per 30 s = 12 %/min, far above the 2 %/min prior.
        assert!(env.battery_needed_pct(&p) > before + 10.0);
    }

    #[test]
    fn a_small_pack_s_drain_is_seen_within_seconds_of_take_off_not_diluted_by_ground_time() {
        // A 40 Wh pack: 45 %/min in flight, after 20 s on the ground waiting to arm.
        let mut env = envelope();
        let p = at(0.0, 100.0, 30.0);
        for i in 0..20u64 {
            let mut s = flying(at(0.0, 0.0, 0.0), (0.0, 0.0), 100.0);
            s.apply(
                &TelemetryUpdate::Landed(LandedState::OnGround),
                MissionTime::ZERO,
            );
            env.check(&s, MissionTime::from_millis(i * 1000));
        }
        for i in 0..=12u64 {
            // The flight controller reports whole percent.
            let pct = (100.0 - 0.75 * i as f64).floor();
            env.check(
                &flying(p, (0.0, 0.0), pct),
                MissionTime::from_millis(20_000 + i * 1000),
            );
        }
        let seen = env.observed_drain_pct_per_min().unwrap_or(0.0);
        assert!(seen > 38.0 && seen < 60.0, "{seen}");
        // And a hover at a lower drain after a climb does not bring the estimate below the
        // last full window at once.
        for i in 13..=45u64 {
            let pct = (91.0 - 0.2 * (i - 12) as f64).floor();
            env.check(
                &flying(p, (0.0, 0.0), pct),
                MissionTime::from_millis(20_000 + i * 1000),
            );
        }
        assert!(env.observed_drain_pct_per_min().unwrap_or(0.0) > 12.0);
    }

    #[test]
    fn a_big_pack_s_whole_percent_steps_do_not_inflate_the_drain() {
        // 1.7 %/min, reported in whole percent: a 1-point step within 10 s must not read as
        // 6 %/min (drones would come home with a third of their battery unused).
        let mut env = envelope();
        let p = at(0.0, 100.0, 30.0);
        for i in 0..=120u64 {
            let pct = (80.0 - 1.7 * i as f64 / 60.0).ceil();
            env.check(
                &flying(p, (0.0, 0.0), pct),
                MissionTime::from_millis(i * 1000),
            );
        }
        let seen = env.observed_drain_pct_per_min().unwrap_or(0.0);
        assert!(seen < 2.5, "{seen}");
    }

    #[test]
    fn arming_needs_fix_battery_and_position() {
        use crate::vehicle_state::{
            EstimatorFlags, EstimatorSource, Flavour, FlightMode, SensorBits, TelemetryUpdate,
            sensor,
        };
        let env = envelope();
        let mut s = flying(at(0.0, 0.0, 0.0), (0.0, 0.0), 95.0);
        // The flight controller has not said it is ready: no arm command.
        assert!(
            env.approve_arm(&s, MissionTime::ZERO)
                .unwrap_err()
                .to_string()
                .contains("flight controller not ready")
        );
        let t = MissionTime::ZERO;
        s.apply(
            &TelemetryUpdate::Heartbeat {
                flavour: Flavour::ArduPilot,
                mode: FlightMode::Manual,
                armed: false,
            },
            t,
        );
        let all = sensor::GPS | sensor::AHRS | sensor::PREARM_CHECK;
        s.apply(
            &TelemetryUpdate::Sensors(SensorBits {
                present: all,
                enabled: all,
                health: all,
            }),
            t,
        );
        // ArduPilot's pre-arm bit passes in STABILIZE before its EKF has a position.
        s.apply(
            &TelemetryUpdate::Estimator(EstimatorFlags::decode(
                EstimatorSource::EkfStatusReport,
                0xa7,
            )),
            t,
        );
        let e = env.approve_arm(&s, t).unwrap_err().to_string();
        assert!(e.contains("no absolute horizontal position"), "{e}");
        s.apply(
            &TelemetryUpdate::Estimator(EstimatorFlags::decode(
                EstimatorSource::EkfStatusReport,
                0x33f,
            )),
            t,
        );
        assert!(env.approve_arm(&s, MissionTime::ZERO).is_ok());
        // Old health reports do not count.
        let e = env
            .approve_arm(&s, MissionTime::from_millis(6_000))
            .unwrap_err()
            .to_string();
        assert!(e.contains("SYS_STATUS is 6 s old"), "{e}");
        s.gps_fix = GpsFix::Fix2d;
        assert!(
            env.approve_arm(&s, MissionTime::ZERO)
                .unwrap_err()
                .to_string()
                .contains("GPS")
        );
        s.gps_fix = GpsFix::Fix3d;
        s.battery_pct = Some(20.0);
        assert!(env.approve_arm(&s, MissionTime::ZERO).is_err());
    }

    #[test]
    fn config_errors_name_the_field() {
        let cfg = SafetyConfig {
            max_alt_rel_m: -1.0,
            ..SafetyConfig::default()
        };
        assert_eq!(
            cfg.validate("safety").unwrap_err().field,
            "safety.max_alt_rel_m"
        );
        let cfg = SafetyConfig {
            battery_critical_pct: 30.0,
            ..SafetyConfig::default()
        };
        assert_eq!(
            cfg.validate("safety").unwrap_err().field,
            "safety.battery_critical_pct"
        );
        let cfg = SafetyConfig {
            exclusion: vec![GeoPolygon::new(vec![LatLon::new(0.0, 0.0)])],
            ..SafetyConfig::default()
        };
        assert_eq!(
            cfg.validate("safety").unwrap_err().field,
            "safety.exclusion[0]"
        );
    }
}
