//! Checks that a decoded message makes sense (ranges, finiteness, sizes), so that no core
//! ever sees a NaN position or a confidence of 7.

use crate::envelope::{Envelope, SCHEMA_VERSION};
use crate::geometry::{GeoPoint, GeoPolygon, LatLon};
use crate::messages::*;

/// A value that failed a check, with the dotted path of the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct ValidationError {
    pub field: String,
    pub reason: String,
}

type Result = std::result::Result<(), ValidationError>;

fn fail(field: impl Into<String>, reason: impl Into<String>) -> Result {
    Err(ValidationError {
        field: field.into(),
        reason: reason.into(),
    })
}

/// Prefixes the field path of an error from a nested check.
fn within(prefix: &str, r: Result) -> Result {
    r.map_err(|e| ValidationError {
        field: format!("{prefix}.{}", e.field),
        reason: e.reason,
    })
}

fn finite(field: &str, v: f64) -> Result {
    if v.is_finite() {
        Ok(())
    } else {
        fail(field, format!("{v} is not a finite number"))
    }
}

fn in_range(field: &str, v: f64, lo: f64, hi: f64) -> Result {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        fail(field, format!("{v} is not in [{lo}, {hi}]"))
    }
}

fn non_negative(field: &str, v: f64) -> Result {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        fail(field, format!("{v} is not a finite non-negative number"))
    }
}

fn text(field: &str, s: &str, max: usize) -> Result {
    if s.len() > max {
        fail(
            field,
            format!("{} bytes, over the {max}-byte limit", s.len()),
        )
    } else {
        Ok(())
    }
}

fn latlon(field: &str, p: &LatLon) -> Result {
    in_range(&format!("{field}.lat"), p.lat, -90.0, 90.0)?;
    in_range(&format!("{field}.lon"), p.lon, -180.0, 180.0)
}

fn geopoint(field: &str, p: &GeoPoint) -> Result {
    latlon(field, &p.latlon())?;
    in_range(
        &format!("{field}.alt_amsl_m"),
        p.alt_amsl_m,
        -500.0,
        12_000.0,
    )?;
    in_range(
        &format!("{field}.alt_rel_m"),
        p.alt_rel_m,
        -5_000.0,
        12_000.0,
    )
}

fn polygon(field: &str, p: &GeoPolygon) -> Result {
    if p.exterior.len() < 3 || p.exterior.len() > 10_000 {
        return fail(
            format!("{field}.exterior"),
            format!("{} vertices, expected 3 to 10000", p.exterior.len()),
        );
    }
    for (i, v) in p.exterior.iter().enumerate() {
        latlon(&format!("{field}.exterior[{i}]"), v)?;
    }
    Ok(())
}

fn optional_speed(field: &str, v: Option<f64>) -> Result {
    match v {
        Some(v) => in_range(field, v, 0.1, 40.0),
        None => Ok(()),
    }
}

/// Types that can check their own values.
pub trait Validate {
    fn validate(&self) -> Result;
}

impl Validate for Envelope {
    fn validate(&self) -> Result {
        if self.schema != SCHEMA_VERSION {
            return fail(
                "schema",
                format!("version {} is not {SCHEMA_VERSION}", self.schema),
            );
        }
        within("message.body", self.message.validate())
    }
}

impl Validate for Message {
    fn validate(&self) -> Result {
        match self {
            Message::Telemetry(m) => m.validate(),
            Message::ClueReport(m) => m.validate(),
            Message::TaskAssignment(m) => m.validate(),
            Message::TaskStatus(m) => m.validate(),
            Message::ApprovalRequest(m) => m.validate(),
            Message::OperatorDecision(m) => text("note", m.note.as_deref().unwrap_or(""), 4096),
            Message::BeliefSnapshot(m) => m.validate(),
            Message::Alert(m) => text("text", &m.text, 4096),
            Message::MissionBriefing(m) => m.validate(),
            Message::MissionCommand(_) | Message::Presence(_) => Ok(()),
            Message::Ack(m) => {
                if m.messages.len() > 1024 {
                    fail("messages", "more than 1024 ids in one ack")
                } else {
                    Ok(())
                }
            }
        }
    }
}

impl Validate for Telemetry {
    fn validate(&self) -> Result {
        geopoint("position", &self.position)?;
        for (i, v) in self.velocity_ned_m_s.iter().enumerate() {
            in_range(&format!("velocity_ned_m_s[{i}]"), *v, -100.0, 100.0)?;
        }
        in_range("heading_deg", self.heading_deg, -360.0, 360.0)?;
        in_range("battery_pct", self.battery_pct, 0.0, 100.0)?;
        non_negative("battery_voltage_v", self.battery_voltage_v)
    }
}

impl Validate for ClueReport {
    fn validate(&self) -> Result {
        if self.label.is_empty() {
            return fail("label", "empty label");
        }
        text("label", &self.label, 64)?;
        in_range("c_cv", self.c_cv, 0.0, 1.0)?;
        geopoint("position", &self.position)?;
        non_negative("error_radius_m", self.error_radius_m)?;
        text(
            "description",
            self.description.as_deref().unwrap_or(""),
            4096,
        )?;
        let b = &self.bbox;
        for (name, v) in [
            ("x", b.x),
            ("y", b.y),
            ("width", b.width),
            ("height", b.height),
        ] {
            non_negative(&format!("bbox.{name}"), v)?;
        }
        if let Some(t) = &self.thumbnail
            && t.jpeg.len() > Thumbnail::MAX_BYTES
        {
            return fail(
                "thumbnail.jpeg",
                format!("{} bytes, over {}", t.jpeg.len(), Thumbnail::MAX_BYTES),
            );
        }
        Ok(())
    }
}

impl Validate for TaskKind {
    fn validate(&self) -> Result {
        let alt = |v: f64| in_range("altitude_rel_m", v, 0.0, 1000.0);
        match self {
            TaskKind::WaypointPath {
                waypoints,
                speed_m_s,
            } => {
                if waypoints.is_empty() {
                    return fail("waypoints", "no waypoints");
                }
                for (i, w) in waypoints.iter().enumerate() {
                    geopoint(&format!("waypoints[{i}]"), w)?;
                }
                optional_speed("speed_m_s", *speed_m_s)
            }
            TaskKind::AreaSweep {
                area,
                pattern,
                altitude_rel_m,
                speed_m_s,
            } => {
                polygon("area", area)?;
                let spacing = match pattern {
                    SweepPattern::Lawnmower {
                        spacing_m,
                        heading_deg,
                    } => {
                        finite("pattern.heading_deg", *heading_deg)?;
                        *spacing_m
                    }
                    SweepPattern::ExpandingSquare { spacing_m } => *spacing_m,
                };
                in_range("pattern.spacing_m", spacing, 1.0, 1000.0)?;
                alt(*altitude_rel_m)?;
                optional_speed("speed_m_s", *speed_m_s)
            }
            TaskKind::Orbit {
                center,
                radius_m,
                altitude_rel_m,
                turns,
            } => {
                latlon("center", center)?;
                in_range("radius_m", *radius_m, 1.0, 2000.0)?;
                in_range("turns", *turns, 0.0, 100.0)?;
                alt(*altitude_rel_m)
            }
            TaskKind::FollowLine {
                line,
                altitude_rel_m,
                offsets_m,
                speed_m_s,
            } => {
                if line.len() < 2 {
                    return fail("line", "a line needs at least 2 points");
                }
                for (i, p) in line.iter().enumerate() {
                    latlon(&format!("line[{i}]"), p)?;
                }
                for (i, o) in offsets_m.iter().enumerate() {
                    in_range(&format!("offsets_m[{i}]"), *o, -1000.0, 1000.0)?;
                }
                alt(*altitude_rel_m)?;
                optional_speed("speed_m_s", *speed_m_s)
            }
            TaskKind::Hold { duration_s } => match duration_s {
                // At most a day: the agent turns it into a `Duration` (1e300 panicked there).
                Some(d) => in_range("duration_s", *d, 0.0, crate::time::MAX_PERIOD_S),
                None => Ok(()),
            },
            TaskKind::ReturnHome => Ok(()),
        }
    }
}

impl Validate for TaskAssignment {
    fn validate(&self) -> Result {
        text("rationale", &self.rationale, 4096)?;
        within("kind", self.kind.validate())
    }
}

impl Validate for TaskStatus {
    fn validate(&self) -> Result {
        in_range("progress", self.progress, 0.0, 1.0)?;
        non_negative("area_covered_m2", self.area_covered_m2)?;
        non_negative("distance_flown_m", self.distance_flown_m)
    }
}

impl Validate for ApprovalRequest {
    fn validate(&self) -> Result {
        text("question", &self.question, 4096)?;
        text("rationale", &self.rationale, 16_384)?;
        if let ApprovalSubject::CostlyTasks {
            tasks,
            cost_minutes,
        } = &self.subject
        {
            non_negative("subject.cost_minutes", *cost_minutes)?;
            for (i, t) in tasks.iter().enumerate() {
                within(&format!("subject.tasks[{i}]"), t.validate())?;
            }
        }
        Ok(())
    }
}

impl Validate for BeliefSnapshot {
    fn validate(&self) -> Result {
        self.probabilities
            .check_probabilities()
            .or_else(|reason| fail("probabilities", reason.to_string()))?;
        in_range("entropy", self.entropy, 0.0, 1.0 + 1e-9)
    }
}

impl Validate for MissionBriefing {
    fn validate(&self) -> Result {
        if self.subject.profile.is_empty() {
            return fail("subject.profile", "empty profile key");
        }
        geopoint("lkp", &self.lkp)?;
        geopoint("home", &self.home)?;
        non_negative("minutes_since_lkp", self.minutes_since_lkp)?;
        in_range(
            "weather.temperature_c",
            self.weather.temperature_c,
            -80.0,
            60.0,
        )?;
        in_range(
            "weather.wind_speed_m_s",
            self.weather.wind_speed_m_s,
            0.0,
            100.0,
        )?;
        finite("weather.wind_from_deg", self.weather.wind_from_deg)?;
        if let Some(g) = &self.geofence {
            polygon("geofence", g)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 18: a hold of 1e300 s passed and the agent's `Duration::from_secs_f64` panicked.
    #[test]
    fn a_hold_longer_than_a_day_is_refused_naming_the_field_and_range() {
        let hold = |d: f64| TaskKind::Hold {
            duration_s: Some(d),
        };
        assert!(hold(0.0).validate().is_ok());
        assert!(hold(crate::time::MAX_PERIOD_S).validate().is_ok());
        for bad in [1e300, 86_401.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = hold(bad).validate().unwrap_err();
            assert_eq!(e.field, "duration_s", "{bad}");
            assert!(e.reason.contains("[0, 86400]"), "{e}");
        }
        assert!(TaskKind::Hold { duration_s: None }.validate().is_ok());
    }
}
