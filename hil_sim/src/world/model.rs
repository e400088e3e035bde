//! [`World`]: a map indexed for fast queries in a local East-North-Up plane (R-trees over
//! land-cover and lake bounding boxes and over line segments), plus the objects the simulator
//! places in it (clues and the lost person). Sans-IO: built from values, queried by value.

use cairn_kb::{ClueTemplate, KnowledgeBase, Size};
use cairn_proto::{EnuFrame, GeoPoint, LatLon};
use geo::{Contains, Coord, LineString, Polygon};
use rstar::primitives::{GeomWithData, Line as RLine, Rectangle};
use rstar::{AABB, RTree};
use std::collections::BTreeMap;

use super::map::{Cover, MapData, MapFeature, StructureCategory};
use super::scenario::GroundTruth;

type Seg = GeomWithData<RLine<[f64; 2]>, usize>;
type Boxed = GeomWithData<Rectangle<[f64; 2]>, usize>;

/// What a placed object is.
#[derive(Debug, Clone, PartialEq)]
pub enum WorldObjectKind {
    /// A clue; `relevant` is ground truth for scoring only.
    Clue { relevant: bool },
    /// The lost person.
    Person,
}

/// An object the camera can see.
#[derive(Debug, Clone, PartialEq)]
pub struct WorldObject {
    /// Clue library id.
    pub clue_id: String,
    pub kind: WorldObjectKind,
    pub position: LatLon,
    /// Ground elevation at the object, metres AMSL.
    pub ground_amsl_m: f64,
    /// Position in the world's ENU frame (metres; `u` at ground level).
    pub enu: [f64; 3],
    /// Largest dimension seen from above, metres (from the library's size class).
    pub size_m: f64,
    pub label: String,
    pub description: String,
    pub attributes: BTreeMap<String, String>,
    /// Fixed detector confidence (the scenario's), if any.
    pub c_cv: Option<f64>,
    /// Canopy over the object, [0, 1].
    pub canopy: f64,
    /// Extra occlusion beyond the canopy, [0, 1].
    pub extra_occlusion: f64,
}

/// Errors building a world from ground truth.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    #[error("{field}: no clue `{id}` in the clue library")]
    UnknownClue { field: String, id: String },
}

/// Typical overhead size of a library size class, metres.
pub fn size_class_m(s: Size) -> f64 {
    match s {
        Size::Tiny => 0.12,
        Size::Small => 0.35,
        Size::Medium => 0.8,
        Size::Large => 1.6,
    }
}

struct Structure {
    enu: [f64; 2],
    category: StructureCategory,
    shelter: bool,
}

/// The indexed map and the objects in it.
pub struct World {
    map: MapData,
    frame: EnuFrame,
    landcover: Vec<(Polygon<f64>, Cover, f64)>,
    landcover_index: RTree<Boxed>,
    lakes: Vec<Polygon<f64>>,
    lake_index: RTree<Boxed>,
    trails: RTree<Seg>,
    roads: RTree<Seg>,
    streams: RTree<Seg>,
    shores: RTree<Seg>,
    structures: Vec<Structure>,
    objects: Vec<WorldObject>,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("map", &self.map.name)
            .field("objects", &self.objects.len())
            .finish()
    }
}

fn bbox_of(p: &Polygon<f64>, i: usize) -> Boxed {
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for c in p.exterior().coords() {
        lo = [lo[0].min(c.x), lo[1].min(c.y)];
        hi = [hi[0].max(c.x), hi[1].max(c.y)];
    }
    GeomWithData::new(Rectangle::from_corners(lo, hi), i)
}

impl World {
    /// Indexes a map; the ENU origin is the map's centre at its terrain elevation.
    pub fn new(map: MapData) -> World {
        let (s, w, n, e) = map.bounds();
        let centre = LatLon::new((s + n) / 2.0, (w + e) / 2.0);
        let z0 = map
            .elevation
            .as_ref()
            .and_then(|g| g.elevation_at(centre))
            .unwrap_or(0.0);
        let frame = EnuFrame::new(GeoPoint::new(centre.lat, centre.lon, z0, 0.0));
        let to = |p: &LatLon| {
            let v = frame.latlon_to_enu(p);
            Coord { x: v.e, y: v.n }
        };
        let ring = |r: &[LatLon]| LineString::from(r.iter().map(to).collect::<Vec<_>>());
        let poly = |p: &cairn_proto::GeoPolygon| {
            Polygon::new(ring(&p.exterior), p.holes.iter().map(|h| ring(h)).collect())
        };
        let segs = |lines: Vec<&Vec<LatLon>>| {
            let mut v = Vec::new();
            for (i, l) in lines.iter().enumerate() {
                for w in l.windows(2) {
                    let (a, b) = (to(&w[0]), to(&w[1]));
                    v.push(GeomWithData::new(RLine::new([a.x, a.y], [b.x, b.y]), i));
                }
            }
            RTree::bulk_load(v)
        };
        let mut landcover = Vec::new();
        let mut lakes = Vec::new();
        let mut structures = Vec::new();
        let (mut trails, mut roads, mut streams) = (Vec::new(), Vec::new(), Vec::new());
        for f in &map.features {
            match f {
                MapFeature::Landcover {
                    cover,
                    canopy,
                    area,
                    ..
                } => landcover.push((poly(area), *cover, *canopy)),
                MapFeature::Lake { outline, .. } => lakes.push(poly(outline)),
                MapFeature::Trail { line, .. } => trails.push(line),
                MapFeature::Road { line, .. } => roads.push(line),
                MapFeature::Waterway { line, .. } => streams.push(line),
                MapFeature::Structure {
                    location,
                    category,
                    shelter,
                    ..
                } => {
                    let c = to(location);
                    structures.push(Structure {
                        enu: [c.x, c.y],
                        category: *category,
                        shelter: *shelter,
                    })
                }
                MapFeature::Shoreline { .. } | MapFeature::Contour { .. } => {}
            }
        }
        let shorelines = map.shorelines();
        let landcover_index = RTree::bulk_load(
            landcover
                .iter()
                .enumerate()
                .map(|(i, l)| bbox_of(&l.0, i))
                .collect(),
        );
        let lake_index = RTree::bulk_load(
            lakes
                .iter()
                .enumerate()
                .map(|(i, l)| bbox_of(l, i))
                .collect(),
        );
        World {
            trails: segs(trails),
            roads: segs(roads),
            streams: segs(streams),
            shores: segs(shorelines.iter().collect()),
            map,
            frame,
            landcover,
            landcover_index,
            lakes,
            lake_index,
            structures,
            objects: Vec::new(),
        }
    }

    /// A world with the scenario's (or the generator's) person and clues placed.
    pub fn with_truth(
        map: MapData,
        truth: &GroundTruth,
        kb: &KnowledgeBase,
    ) -> Result<World, WorldError> {
        let mut w = World::new(map);
        let person = kb
            .clue(&truth.person_clue)
            .ok_or_else(|| WorldError::UnknownClue {
                field: "truth.person_clue".into(),
                id: truth.person_clue.clone(),
            })?;
        let p = w.place(
            person,
            truth.final_location,
            WorldObjectKind::Person,
            None,
            0.0,
        );
        // The scenario's own description of this person (an adult, an elderly man): the
        // camera must not report the library's picture (a child) with its owner age.
        if let Some(d) = &truth.person_description {
            w.objects[p].description = d.clone();
            w.objects[p].attributes.remove("owner_age");
        }
        for (i, c) in truth.clues.iter().enumerate() {
            let t = kb.clue(&c.clue).ok_or_else(|| WorldError::UnknownClue {
                field: format!("truth.clues[{i}].clue"),
                id: c.clue.clone(),
            })?;
            w.place(
                t,
                c.latlon(),
                WorldObjectKind::Clue {
                    relevant: c.relevant,
                },
                c.c_cv,
                c.extra_occlusion.unwrap_or(0.0),
            );
        }
        Ok(w)
    }

    /// Places one object from a library template.
    pub fn place(
        &mut self,
        t: &ClueTemplate,
        at: LatLon,
        kind: WorldObjectKind,
        c_cv: Option<f64>,
        extra_occlusion: f64,
    ) -> usize {
        let ground = self.elevation_at(at);
        let v = self
            .frame
            .to_enu(&GeoPoint::new(at.lat, at.lon, ground, 0.0));
        let canopy = if self.in_water(at) {
            0.0
        } else {
            self.canopy_at(at)
        };
        self.objects.push(WorldObject {
            clue_id: t.id.clone(),
            kind,
            position: at,
            ground_amsl_m: ground,
            enu: [v.e, v.n, v.u],
            size_m: size_class_m(t.size),
            label: t.label.clone(),
            description: t.description.clone(),
            attributes: t.attributes().into_iter().collect(),
            c_cv,
            canopy,
            extra_occlusion: extra_occlusion.clamp(0.0, 1.0),
        });
        self.objects.len() - 1
    }

    pub fn map(&self) -> &MapData {
        &self.map
    }

    pub fn frame(&self) -> &EnuFrame {
        &self.frame
    }

    pub fn objects(&self) -> &[WorldObject] {
        &self.objects
    }

    /// Horizontal ENU metres of a position.
    pub fn to_xy(&self, p: LatLon) -> [f64; 2] {
        let v = self.frame.latlon_to_enu(&p);
        [v.e, v.n]
    }

    pub fn to_latlon(&self, xy: [f64; 2]) -> LatLon {
        self.frame
            .enu_to_latlon(&cairn_proto::Enu::new(xy[0], xy[1], 0.0))
    }

    /// Terrain elevation AMSL (the grid's; the ENU origin's elevation off the grid).
    pub fn elevation_at(&self, p: LatLon) -> f64 {
        self.map
            .elevation
            .as_ref()
            .and_then(|g| g.elevation_at(p))
            .unwrap_or(self.frame.origin().alt_amsl_m)
    }

    /// The land cover at a point: the last `landcover` polygon in the file that contains it.
    pub fn cover_at(&self, p: LatLon) -> Option<(Cover, f64)> {
        let xy = self.to_xy(p);
        let pt = geo::Point::new(xy[0], xy[1]);
        self.landcover_index
            .locate_all_at_point(xy)
            .map(|b| b.data)
            .filter(|&i| self.landcover[i].0.contains(&pt))
            .max()
            .map(|i| (self.landcover[i].1, self.landcover[i].2))
    }

    /// Canopy cover in [0, 1] (0 where no land cover is mapped).
    pub fn canopy_at(&self, p: LatLon) -> f64 {
        self.cover_at(p).map(|c| c.1).unwrap_or(0.0)
    }

    /// Whether a point is in a lake or pond.
    pub fn in_water(&self, p: LatLon) -> bool {
        self.in_water_xy(self.to_xy(p))
    }

    pub fn in_water_xy(&self, xy: [f64; 2]) -> bool {
        let pt = geo::Point::new(xy[0], xy[1]);
        self.lake_index
            .locate_all_at_point(xy)
            .any(|b| self.lakes[b.data].contains(&pt))
    }

    fn nearest(tree: &RTree<Seg>, xy: [f64; 2]) -> Option<(f64, [f64; 2])> {
        use rstar::PointDistance;
        tree.nearest_neighbor(xy).map(|s| {
            let d2 = s.geom().distance_2(&xy);
            (d2.sqrt(), s.geom().nearest_point(&xy))
        })
    }

    /// Distance (m) to the nearest trail and the nearest trail point, in ENU.
    pub fn nearest_trail_xy(&self, xy: [f64; 2]) -> Option<(f64, [f64; 2])> {
        Self::nearest(&self.trails, xy)
    }

    pub fn nearest_road_xy(&self, xy: [f64; 2]) -> Option<(f64, [f64; 2])> {
        Self::nearest(&self.roads, xy)
    }

    pub fn nearest_stream_xy(&self, xy: [f64; 2]) -> Option<(f64, [f64; 2])> {
        Self::nearest(&self.streams, xy)
    }

    pub fn nearest_shore_xy(&self, xy: [f64; 2]) -> Option<(f64, [f64; 2])> {
        Self::nearest(&self.shores, xy)
    }

    /// Distance (m) to the nearest trail from a WGS84 point.
    pub fn distance_to_trail_m(&self, p: LatLon) -> Option<f64> {
        self.nearest_trail_xy(self.to_xy(p)).map(|n| n.0)
    }

    /// Distance (m) to the nearest lake shore.
    pub fn distance_to_shore_m(&self, p: LatLon) -> Option<f64> {
        self.nearest_shore_xy(self.to_xy(p)).map(|n| n.0)
    }

    /// Structures as (ENU position, category, is shelter).
    pub fn structures_xy(&self) -> impl Iterator<Item = ([f64; 2], StructureCategory, bool)> + '_ {
        self.structures
            .iter()
            .map(|s| (s.enu, s.category, s.shelter))
    }

    /// Trail segments intersecting a box around `xy` (for path following).
    pub fn trail_segments_near(&self, xy: [f64; 2], radius: f64) -> Vec<([f64; 2], [f64; 2])> {
        let env = AABB::from_corners(
            [xy[0] - radius, xy[1] - radius],
            [xy[0] + radius, xy[1] + radius],
        );
        self.trails
            .locate_in_envelope_intersecting(env)
            .map(|s| (s.geom().from, s.geom().to))
            .collect()
    }
}
