//! What a stage knows: the mission, the clue, the belief, the retrieved guidance and the
//! earlier stages' outputs; plus the geometry helpers the reasoners share.

use cairn_kb::{AgeClass, LocationType, Profile};
use cairn_proto::{ClueReport, EnuFrame, GeoPolygon, LatLon, Strategy, StrategyDistribution};
use geo::Contains;

use super::types::{PlanOutput, ReclassifyOutput, RelevanceOutput, TacticsOutput};
use crate::context::{FeatureKind, MapFeature, MissionContext};

/// A guidance entry retrieved for a stage.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RetrievedEntry {
    pub id: String,
    pub text: String,
    pub source: String,
    pub strategies: Vec<Strategy>,
    pub score: f64,
}

/// Everything a stage may use.
#[derive(Debug, Clone, Copy)]
pub struct StageFacts<'a> {
    pub ctx: &'a MissionContext,
    pub clue: &'a ClueReport,
    pub profile: Option<&'a Profile>,
    pub belief: &'a StrategyDistribution,
    /// The strategy the swarm is executing now.
    pub active: Strategy,
    pub retrieved: &'a [RetrievedEntry],
    pub reclassified: Option<&'a ReclassifyOutput>,
    pub relevance: Option<&'a RelevanceOutput>,
    pub tactics: Option<&'a TacticsOutput>,
    pub plan: Option<&'a PlanOutput>,
}

impl StageFacts<'_> {
    /// Whether the clue is a person: the detector says so, or stage 2 re-classified it as
    /// one ([`cairn_proto::is_person_label`]).
    pub fn is_person(&self) -> bool {
        self.clue.is_person()
            || self
                .reclassified
                .is_some_and(|r| cairn_proto::is_person_label(&r.label))
    }
}

/// Distance from `p` to segment `a`-`b` in a plane, m.
fn seg_dist(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt()
}

impl<'a> StageFacts<'a> {
    fn frame(&self) -> EnuFrame {
        EnuFrame::new(self.ctx.briefing.lkp)
    }

    /// The subject's age class: from the briefing's age, else the profile's.
    pub fn subject_age(&self) -> AgeClass {
        match self.ctx.briefing.subject.age_years {
            Some(0..=12) => AgeClass::Child,
            Some(13..=17) => AgeClass::Teen,
            Some(18..=64) => AgeClass::Adult,
            Some(_) => AgeClass::Elderly,
            None => self.profile.map_or(AgeClass::Adult, |p| p.age_class),
        }
    }

    /// Distance from a point to a feature (0 inside an area), m.
    pub fn distance_to_feature(&self, p: LatLon, feat: &MapFeature) -> f64 {
        let frame = self.frame();
        let xy = |q: &LatLon| {
            let e = frame.latlon_to_enu(q);
            (e.e, e.n)
        };
        let pp = xy(&p);
        let mut best = f64::INFINITY;
        if let Some(poly) = &feat.polygon {
            if poly.to_geo().contains(&p.to_geo()) {
                return 0.0;
            }
            let pts: Vec<(f64, f64)> = poly.exterior.iter().map(xy).collect();
            for i in 0..pts.len() {
                best = best.min(seg_dist(pp, pts[i], pts[(i + 1) % pts.len()]));
            }
        }
        let pts: Vec<(f64, f64)> = feat.line.iter().map(xy).collect();
        match pts.len() {
            0 => {}
            1 => best = best.min(((pp.0 - pts[0].0).powi(2) + (pp.1 - pts[0].1).powi(2)).sqrt()),
            _ => {
                for w in pts.windows(2) {
                    best = best.min(seg_dist(pp, w[0], w[1]));
                }
            }
        }
        best
    }

    /// Where the clue lies: the `location` attribute if given, else from the map.
    pub fn location(&self) -> Option<LocationType> {
        if let Some(v) = self.clue.attributes.get("location") {
            return serde_json::from_value(serde_json::Value::String(
                v.trim().to_ascii_lowercase(),
            ))
            .ok();
        }
        let p = self.clue.position.latlon();
        let near = |kind: FeatureKind, within: f64| {
            self.ctx
                .map
                .features
                .iter()
                .filter(|f| f.kind == kind)
                .map(|f| self.distance_to_feature(p, f))
                .any(|d| d <= within)
        };
        let inside_water = self.ctx.map.features.iter().any(|f| {
            f.kind == FeatureKind::Water
                && f.polygon
                    .as_ref()
                    .is_some_and(|poly| poly.to_geo().contains(&p.to_geo()))
        });
        if inside_water {
            Some(LocationType::Water)
        } else if near(FeatureKind::Water, 30.0) {
            Some(LocationType::Shoreline)
        } else if near(FeatureKind::Stream, 30.0) {
            Some(LocationType::Stream)
        } else if near(FeatureKind::Trailhead, 50.0) {
            Some(LocationType::Trailhead)
        } else if near(FeatureKind::Trail, 25.0) {
            Some(LocationType::Trail)
        } else if near(FeatureKind::Structure, 30.0) {
            Some(LocationType::Structure)
        } else if near(FeatureKind::Ridge, 40.0) {
            Some(LocationType::Ridge)
        } else if self.clue.position.distance_m(&self.ctx.briefing.lkp) <= 150.0 {
            Some(LocationType::NearLkp)
        } else {
            None
        }
    }

    /// The nearest feature of `kind` within `within` m of the clue: name, centre and the
    /// radius of a circle covering it.
    pub fn nearest_feature(&self, kind: FeatureKind, within: f64) -> Option<(String, LatLon, f64)> {
        let p = self.clue.position.latlon();
        let mut best: Option<(f64, &MapFeature)> = None;
        for f in self.ctx.map.features.iter().filter(|f| f.kind == kind) {
            let d = self.distance_to_feature(p, f);
            if d <= within && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, f));
            }
        }
        let (_, f) = best?;
        let pts: Vec<LatLon> = f
            .polygon
            .as_ref()
            .map(|p| p.exterior.clone())
            .unwrap_or_else(|| f.line.clone());
        let n = pts.len().max(1) as f64;
        let centre = LatLon::new(
            pts.iter().map(|q| q.lat).sum::<f64>() / n,
            pts.iter().map(|q| q.lon).sum::<f64>() / n,
        );
        let radius = pts.iter().map(|q| centre.distance_m(q)).fold(0.0, f64::max);
        Some((f.name.clone(), centre, radius))
    }

    /// Shrinks `radius_m` until the circle fits the mission area (at least 10 m).
    pub fn fit_radius(&self, lat: f64, lon: f64, radius_m: f64) -> f64 {
        let Some(area) = self.ctx.area().map(GeoPolygon::to_geo) else {
            return radius_m.clamp(10.0, 2000.0);
        };
        let c = LatLon::new(lat, lon);
        let mut r = radius_m.clamp(10.0, 2000.0);
        while r > 10.0 {
            let ok = (0..16).all(|i| area.contains(&c.destination(22.5 * i as f64, r).to_geo()));
            if ok {
                break;
            }
            r = (r * 0.8).max(10.0);
        }
        r
    }
}
