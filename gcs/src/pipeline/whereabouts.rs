//! Where a clue lies and which strategy that raises (stage 4), weighing every source at once
//! rather than taking the first rule that fires. The fallback chain, each source adding
//! evidence for a location type:
//!
//! 1. the clue's `location` attribute: a location type name, or words read with the
//!    knowledge base's location vocabulary (`taxonomy/locations.toml`), the first named
//!    weighing most ("a drainage ditch beside a farm road" is in the ditch, by the road);
//! 2. location words in the clue's description (the vision model describes the scene);
//! 3. every mapped feature at the clue's position (in water, by water, on a trail, at a
//!    structure, on a ridge): the evidence when the report names no place, a lighter
//!    confirmation when it does;
//! 4. within 150 m of the LKP: the area around it;
//! 5. nothing known: open terrain, search the region around the find.
//!
//! A location type raises a strategy (water, shore and stream: Waterways; trail, road and
//! access points: Trail; structures: Shelter; ridge, rock and dry drainages: Contour; open
//! terrain and the LKP: Region), scaled by the profile's behaviour from the knowledge base
//! (its attraction to water, trails and shelter; its elevation tendency for contouring).
//! Signs of use at a shelter raise Shelter whatever the terrain.

use cairn_kb::{ElevationTendency, LocationType};
use cairn_proto::{Level, Strategy};

use super::facts::StageFacts;
use crate::context::FeatureKind;

/// One weighed source for a strategy.
#[derive(Debug, Clone, PartialEq)]
pub struct Evidence {
    pub location: Option<LocationType>,
    pub strategy: Strategy,
    pub weight: f64,
    pub why: String,
}

/// The strategy chosen and what it rests on.
#[derive(Debug, Clone, PartialEq)]
pub struct Whereabouts {
    pub strategy: Strategy,
    /// Total weight behind the strategy and behind the runner-up.
    pub score: f64,
    pub runner_up: f64,
    pub evidence: Vec<Evidence>,
    /// The location types found, strongest first.
    pub locations: Vec<LocationType>,
}

impl Whereabouts {
    /// Whether the place settles the strategy: named or mapped (not only the fallback) and
    /// well ahead of the next.
    pub fn decisive(&self) -> bool {
        self.evidence
            .iter()
            .any(|e| e.strategy == self.strategy && e.location.is_some())
            && self.score >= 1.5 * self.runner_up
    }

    /// The reasons, strongest first, with their weights.
    pub fn rationale(&self) -> String {
        let mut ev: Vec<&Evidence> = self.evidence.iter().collect();
        ev.sort_by(|a, b| b.weight.total_cmp(&a.weight));
        ev.iter()
            .map(|e| format!("{} → {} ({:+.1})", e.why, e.strategy, e.weight))
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// The strategy a location type raises, and whether a dry drainage changes it.
fn strategy_of(l: LocationType, dry: bool) -> Vec<(Strategy, f64)> {
    use LocationType as L;
    match l {
        L::Water | L::Shoreline | L::Stream => vec![(Strategy::Waterways, 1.0)],
        L::Trail | L::Trailhead | L::Road | L::ParkingLot => vec![(Strategy::Trail, 1.0)],
        L::Structure => vec![(Strategy::Shelter, 1.0)],
        L::Ridge | L::Rock => vec![(Strategy::Contour, 1.0)],
        L::Drainage if dry => vec![(Strategy::Contour, 1.0)],
        // A drainage may carry water; mostly terrain.
        L::Drainage => vec![(Strategy::Contour, 0.7), (Strategy::Waterways, 0.3)],
        L::NearLkp | L::Woods | L::Field | L::Scrub | L::Tree => vec![(Strategy::Region, 1.0)],
    }
}

fn level_factor(l: Level) -> f64 {
    match l {
        Level::Low => 0.6,
        Level::Medium => 1.0,
        Level::High => 1.3,
    }
}

/// The profile's pull towards a strategy (knowledge-base profile traits).
pub fn affinity(f: &StageFacts<'_>, s: Strategy) -> f64 {
    let Some(p) = f.profile else { return 1.0 };
    match s {
        Strategy::Waterways => level_factor(p.attraction.water),
        Strategy::Trail => level_factor(p.attraction.trails),
        Strategy::Shelter => level_factor(p.attraction.shelter),
        Strategy::Contour => match p.elevation_tendency {
            ElevationTendency::Uphill | ElevationTendency::Downhill => 1.0,
            ElevationTendency::Variable => 0.8,
            ElevationTendency::Level => 0.6,
        },
        Strategy::Region => 1.0,
    }
}

fn parse_type(s: &str) -> Option<LocationType> {
    serde_json::from_value(serde_json::Value::String(s.trim().to_ascii_lowercase())).ok()
}

/// Where the clue lies and the strategy it raises; `occupied` says the clue shows a shelter
/// in use.
pub fn locate(f: &StageFacts<'_>, item_spans: &[(usize, usize)], occupied: bool) -> Whereabouts {
    let tax = f.kb.taxonomy();
    let mut ev: Vec<Evidence> = Vec::new();
    let push = |l: Option<LocationType>, dry: bool, w: f64, why: String, ev: &mut Vec<Evidence>| {
        let raises = match l {
            Some(l) => strategy_of(l, dry),
            None => vec![(Strategy::Region, 1.0)],
        };
        for (s, share) in raises {
            ev.push(Evidence {
                location: l,
                strategy: s,
                weight: w * share * affinity(f, s),
                why: why.clone(),
            });
        }
    };
    // 1. The location attribute.
    let mut seen = Vec::new();
    if let Some(text) = f.clue.attributes.get("location") {
        if let Some(l) = parse_type(text) {
            seen.push(l);
            let why = format!("reported at a {}", text.replace('_', " "));
            push(Some(l), false, 1.2, why, &mut ev);
        } else {
            for m in tax.locations_in(text, &[]) {
                if seen.contains(&m.location) {
                    continue;
                }
                let w = if seen.is_empty() { 1.0 } else { 0.7 };
                seen.push(m.location);
                push(
                    Some(m.location),
                    m.dry,
                    w,
                    format!("\"{}\"", m.phrase),
                    &mut ev,
                );
            }
        }
    }
    // 2. The description's scene words (not the item's own words), for places not named yet.
    if let Some(d) = &f.clue.description {
        for m in tax.locations_in(d, item_spans) {
            if !seen.contains(&m.location) {
                seen.push(m.location);
                let why = format!("described \"{}\"", m.phrase);
                push(Some(m.location), m.dry, 0.5, why, &mut ev);
            }
        }
    }
    // 3. The map at the clue's position: the evidence when the report names no place, a
    // confirmation (lighter) when it does.
    let map_weight = if seen.is_empty() { 0.6 } else { 0.3 };
    for (l, why) in f.map_locations() {
        push(Some(l), false, map_weight, why, &mut ev);
    }
    // 4. Near the LKP.
    let d = f.clue.position.distance_m(&f.ctx.briefing.lkp);
    if d <= 150.0 {
        push(
            Some(LocationType::NearLkp),
            false,
            0.5,
            format!("{d:.0} m from the LKP"),
            &mut ev,
        );
    }
    if occupied {
        ev.push(Evidence {
            location: Some(LocationType::Structure),
            strategy: Strategy::Shelter,
            weight: 2.0 * affinity(f, Strategy::Shelter),
            why: "signs a shelter is in use".into(),
        });
    }
    // 5. Nothing known.
    if ev.is_empty() {
        push(
            None,
            false,
            0.3,
            "open terrain, no direction of travel".into(),
            &mut ev,
        );
    }
    let mut totals: Vec<(Strategy, f64)> = Vec::new();
    for e in &ev {
        match totals.iter_mut().find(|(s, _)| *s == e.strategy) {
            Some((_, w)) => *w += e.weight,
            None => totals.push((e.strategy, e.weight)),
        }
    }
    // Highest total; on a tie the earlier (stronger source) wins.
    let mut order = totals.clone();
    order.sort_by(|a, b| b.1.total_cmp(&a.1));
    let (strategy, score) = order.first().copied().unwrap_or((Strategy::Region, 0.0));
    let runner_up = order.get(1).map_or(0.0, |t| t.1);
    let mut locations: Vec<(LocationType, f64)> = Vec::new();
    for e in &ev {
        if let Some(l) = e.location {
            match locations.iter_mut().find(|(x, _)| *x == l) {
                Some((_, w)) => *w += e.weight,
                None => locations.push((l, e.weight)),
            }
        }
    }
    locations.sort_by(|a, b| b.1.total_cmp(&a.1));
    Whereabouts {
        strategy,
        score,
        runner_up,
        evidence: ev,
        locations: locations.into_iter().map(|(l, _)| l).collect(),
    }
}

impl StageFacts<'_> {
    /// Every location type the map gives at the clue's position, with why.
    pub fn map_locations(&self) -> Vec<(LocationType, String)> {
        let p = self.clue.position.latlon();
        let mut out = Vec::new();
        for (kind, within, l) in [
            (FeatureKind::Water, 0.0, LocationType::Water),
            (FeatureKind::Water, 30.0, LocationType::Shoreline),
            (FeatureKind::Stream, 30.0, LocationType::Stream),
            (FeatureKind::Trailhead, 50.0, LocationType::Trailhead),
            (FeatureKind::Trail, 25.0, LocationType::Trail),
            (FeatureKind::Road, 25.0, LocationType::Road),
            (FeatureKind::Structure, 30.0, LocationType::Structure),
            (FeatureKind::Ridge, 40.0, LocationType::Ridge),
        ] {
            let hit = self
                .ctx
                .map
                .features
                .iter()
                .filter(|feat| feat.kind == kind)
                .map(|feat| (self.distance_to_feature(p, feat), feat))
                .filter(|(d, _)| *d <= within)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((d, feat)) = hit {
                if l == LocationType::Shoreline && d == 0.0 {
                    continue;
                }
                out.push((l, format!("map: {} {:.0} m away", feat.name, d)));
            }
        }
        out
    }
}
