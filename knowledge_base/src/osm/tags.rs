//! OSM tags → CAIRN map classes (the table is in the module doc of [`super`]).

use super::data::Tags;
use crate::map::{Cover, StructureCategory};

/// What an OSM element becomes on the map.
#[derive(Debug, Clone, PartialEq)]
pub enum Class {
    Trail {
        surface: Option<String>,
    },
    Road {
        surface: Option<String>,
    },
    Waterway,
    /// A water area (`kind = "lake"`).
    Water,
    /// `natural=coastline`: a shoreline, and the sea closed against the bbox.
    Coastline,
    Structure {
        category: StructureCategory,
        shelter: bool,
    },
    Landcover {
        cover: Cover,
        canopy: f64,
    },
}

impl Class {
    /// Whether the element is an area (closed way or multipolygon) rather than a line.
    pub fn is_area(&self) -> bool {
        matches!(
            self,
            Class::Water | Class::Structure { .. } | Class::Landcover { .. }
        )
    }
}

/// Canopy of a forest polygon: OSM does not say how dense it is; 0.7 is a closed temperate
/// canopy seen from above (the synthetic maps use 0.6-0.85 for forest).
pub const CANOPY_FOREST: f64 = 0.7;
/// Scrub and heath: low woody cover that hides a sitting or lying person part of the time.
pub const CANOPY_SHRUB: f64 = 0.3;
/// Grass, meadow, fields, parks: nearly nothing between the camera and the ground.
pub const CANOPY_OPEN: f64 = 0.05;
/// Sand, beach, bare rock, scree: nothing.
pub const CANOPY_BARE: f64 = 0.0;

const TRAILS: &[&str] = &["path", "footway", "track", "bridleway", "steps", "cycleway"];
const ROADS: &[&str] = &[
    "motorway",
    "motorway_link",
    "trunk",
    "trunk_link",
    "primary",
    "primary_link",
    "secondary",
    "secondary_link",
    "tertiary",
    "tertiary_link",
    "unclassified",
    "residential",
    "living_street",
    "service",
    "pedestrian",
    "road",
    "busway",
];
const WATERWAYS: &[&str] = &["river", "stream", "canal", "drain", "ditch"];

/// The CAIRN surface word for an OSM `surface` value, or the OSM value itself when CAIRN has no
/// word for it.
pub fn surface(tags: &Tags) -> Option<String> {
    let s = tags.get("surface")?;
    let word = match s.as_str() {
        "asphalt" | "concrete" | "paved" | "paving_stones" | "sett" | "cobblestone"
        | "concrete:plates" | "concrete:lanes" | "metal" | "chipseal" | "unhewn_cobblestone" => {
            "paved"
        }
        "dirt" | "earth" | "ground" | "mud" | "unpaved" | "compacted" | "fine_gravel"
        | "gravel" | "pebblestone" | "grass" | "woodchips" | "grass_paver" => "dirt",
        "sand" => "sand",
        "rock" | "stone" => "rock",
        "wood" => "boardwalk",
        other => other,
    };
    Some(word.to_owned())
}

fn is(tags: &Tags, key: &str, values: &[&str]) -> bool {
    tags.get(key).is_some_and(|v| values.contains(&v.as_str()))
}

/// The class of an element with these tags, if CAIRN maps it. One class per element, in this
/// order: coastline, water, waterway, highway, shelters and other structures, buildings, land
/// cover.
pub fn classify(tags: &Tags) -> Option<Class> {
    use StructureCategory as S;
    let get = |k: &str| tags.get(k).map(String::as_str);
    if get("natural") == Some("coastline") {
        return Some(Class::Coastline);
    }
    if get("natural") == Some("water")
        || tags.contains_key("water")
        || is(tags, "landuse", &["reservoir", "basin"])
        || get("waterway") == Some("riverbank")
    {
        return Some(Class::Water);
    }
    if is(tags, "waterway", WATERWAYS) {
        return Some(Class::Waterway);
    }
    if let Some(h) = get("highway") {
        if get("area") != Some("yes") {
            if TRAILS.contains(&h) {
                return Some(Class::Trail {
                    surface: surface(tags),
                });
            }
            if ROADS.contains(&h) {
                return Some(Class::Road {
                    surface: surface(tags),
                });
            }
        }
        if h == "trailhead" {
            return Some(Class::Structure {
                category: S::Trailhead,
                shelter: false,
            });
        }
    }
    let structure = |category, shelter| Some(Class::Structure { category, shelter });
    if get("amenity") == Some("shelter") {
        return match get("shelter_type") {
            Some("picnic_shelter") | Some("gazebo") | Some("pavilion") => {
                structure(S::PicnicShelter, true)
            }
            Some("basic_hut") | Some("wildlife_hide") => structure(S::Cabin, true),
            _ => structure(S::LeanTo, true),
        };
    }
    if is(tags, "tourism", &["alpine_hut", "wilderness_hut"])
        || is(tags, "building", &["hut", "cabin"])
    {
        return structure(S::Cabin, true);
    }
    if get("leisure") == Some("pavilion") || get("building") == Some("pavilion") {
        return structure(S::PicnicShelter, true);
    }
    if get("amenity") == Some("toilets") {
        // The synthetic maps count restrooms as shelters: a roofed building anyone may enter.
        return structure(S::Restroom, true);
    }
    if get("amenity") == Some("ranger_station") {
        return structure(S::RangerStation, false);
    }
    if get("amenity") == Some("parking") {
        return structure(S::Parking, false);
    }
    if get("tourism") == Some("information") {
        return match get("information") {
            Some("office") | Some("visitor_centre") => structure(S::Office, false),
            _ => structure(S::Trailhead, false),
        };
    }
    if get("man_made") == Some("tower") {
        return structure(S::Tower, false);
    }
    if let Some(b) = get("building").filter(|b| *b != "no") {
        return match b {
            "shed" | "barn" => structure(S::Shed, true),
            "office" => structure(S::Office, false),
            _ => structure(S::Building, false),
        };
    }
    let cover = |cover, canopy| Some(Class::Landcover { cover, canopy });
    if get("landuse") == Some("forest") || get("natural") == Some("wood") {
        return cover(Cover::Forest, CANOPY_FOREST);
    }
    if is(tags, "natural", &["scrub", "heath"]) {
        return cover(Cover::Shrub, CANOPY_SHRUB);
    }
    if is(tags, "landuse", &["grass", "meadow", "farmland"])
        || is(tags, "leisure", &["park", "pitch"])
        || get("natural") == Some("grassland")
    {
        return cover(Cover::Open, CANOPY_OPEN);
    }
    if is(tags, "natural", &["sand", "beach"]) {
        return cover(Cover::Sand, CANOPY_BARE);
    }
    if is(tags, "natural", &["bare_rock", "scree", "cliff"]) {
        return cover(Cover::Rock, CANOPY_BARE);
    }
    None
}
