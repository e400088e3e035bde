//! What a stage knows: the mission, the clue, the belief, the retrieved guidance and the
//! earlier stages' outputs; plus the geometry helpers the reasoners share.

use cairn_kb::{AgeClass, KnowledgeBase, LocationType, Profile};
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
    /// The knowledge base (taxonomy, profiles) the deterministic stages read.
    pub kb: &'a KnowledgeBase,
    /// The sentence embedder, when the retriever loaded one: semantic matching of objects
    /// the taxonomy does not name.
    pub embedder: Option<&'a cairn_kb::Embedder>,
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

    /// Where the clue lies: the strongest location type of [`super::whereabouts::locate`]
    /// (its words, its description, the map at its position, the LKP).
    pub fn location(&self) -> Option<LocationType> {
        self.whereabouts().locations.first().copied()
    }

    /// The weighed whereabouts of the clue and the strategy they raise.
    pub fn whereabouts(&self) -> super::whereabouts::Whereabouts {
        let item = self.clue_item();
        let spans: Vec<(usize, usize)> = self
            .clue
            .description
            .as_deref()
            .map(|d| {
                self.kb
                    .taxonomy()
                    .items_in(d)
                    .into_iter()
                    .filter(|m| m.category.kind != cairn_kb::EvidenceKind::Structure)
                    .map(|m| (m.start, m.end))
                    .collect()
            })
            .unwrap_or_default();
        let occupied = !item.occupancy.is_empty()
            && item.category.is_some_and(|c| {
                matches!(
                    c.kind,
                    cairn_kb::EvidenceKind::Structure | cairn_kb::EvidenceKind::Trace
                )
            });
        super::whereabouts::locate(self, &spans, occupied)
    }

    /// What the clue is (stage 2's label when it re-classified it).
    pub fn clue_item(&self) -> super::evidence::ClueItem<'a> {
        let attrs = super::deterministic::ClueAttributes::from_map(&self.clue.attributes);
        let label = self
            .reclassified
            .map_or(self.clue.label.as_str(), |r| r.label.as_str());
        let tax = self.kb.taxonomy();
        let mut item = super::evidence::identify(
            tax,
            label,
            self.clue.description.as_deref().unwrap_or(""),
            &attrs.colours,
            attrs.kind.as_deref(),
        );
        let named = !tax.items_in(&label.replace('_', " ")).is_empty();
        if !named {
            match self.embedder {
                Some(e) => match tax.semantic_match(e, &label.replace('_', " ")) {
                    Ok(Some(m)) => {
                        item.category = Some(m.category);
                        item.by_meaning = Some((m.word, m.cosine));
                    }
                    Ok(None) => {}
                    Err(err) => tracing::warn!(error = %err, "semantic match failed: words only"),
                },
                None => item.no_model = item.category.is_none(),
            }
        }
        item
    }

    /// The subject's age in years (the briefing's), else the profile's range.
    pub fn subject_age_range(&self) -> (u8, u8) {
        match (self.ctx.briefing.subject.age_years, self.profile) {
            (Some(a), _) => (a, a),
            (None, Some(p)) => (p.age_min, p.age_max),
            (None, None) => (0, 120),
        }
    }

    /// The profile's ISRID distance rings for this map's eco-region and terrain.
    pub fn rings(&self) -> Option<crate::planner::RingDistances> {
        let terrain = match self.ctx.map.terrain {
            Some(crate::context::Terrain::Mountainous) => cairn_kb::Terrain::Mountainous,
            Some(crate::context::Terrain::Flat) => cairn_kb::Terrain::Flat,
            _ => cairn_kb::Terrain::Any,
        };
        crate::planner::RingDistances::from_profile(
            self.profile?,
            self.ctx.map.eco_region.unwrap_or(cairn_kb::EcoRegion::Any),
            terrain,
            self.ctx.briefing.subject.age_years,
        )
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
