//! OSM elements in memory (nodes, ways, relations with their tags) and the two readers that fill
//! them: `.osm.pbf` through `osmpbf`, `.osm` XML through `quick-xml`.

use super::OsmError;
use std::collections::HashMap;
use std::path::Path;

/// Tags of one element, key → value.
pub type Tags = HashMap<String, String>;

/// A node with tags (a point feature candidate). Untagged nodes only keep a position.
#[derive(Debug, Clone, PartialEq)]
pub struct TaggedNode {
    pub id: i64,
    pub lat: f64,
    pub lon: f64,
    pub tags: Tags,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Way {
    pub id: i64,
    /// Node ids in order.
    pub refs: Vec<i64>,
    pub tags: Tags,
}

/// What a relation member refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemberType {
    Node,
    Way,
    Relation,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub kind: MemberType,
    pub id: i64,
    pub role: String,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Relation {
    pub id: i64,
    pub members: Vec<Member>,
    pub tags: Tags,
}

/// Every element of an OSM file: the element-level API (build one by hand in tests, or read a
/// file with [`OsmData::read`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OsmData {
    /// Position of every node, tagged or not: id → (lat, lon).
    pub positions: HashMap<i64, (f64, f64)>,
    /// The nodes that carry tags.
    pub tagged_nodes: Vec<TaggedNode>,
    pub ways: Vec<Way>,
    pub relations: Vec<Relation>,
}

/// Builds [`Tags`] from pairs: `tags(&[("highway", "path")])`.
pub fn tags(pairs: &[(&str, &str)]) -> Tags {
    pairs
        .iter()
        .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
        .collect()
}

impl OsmData {
    pub fn new() -> OsmData {
        OsmData::default()
    }

    /// Adds a node; it is a point feature candidate when it has tags.
    pub fn add_node(&mut self, id: i64, lat: f64, lon: f64, tags: Tags) {
        self.positions.insert(id, (lat, lon));
        if !tags.is_empty() {
            self.tagged_nodes.push(TaggedNode { id, lat, lon, tags });
        }
    }

    pub fn add_way(&mut self, id: i64, refs: Vec<i64>, tags: Tags) {
        self.ways.push(Way { id, refs, tags });
    }

    /// Adds a relation; `members` are (type, id, role).
    pub fn add_relation(&mut self, id: i64, members: &[(MemberType, i64, &str)], tags: Tags) {
        let members = members
            .iter()
            .map(|&(kind, id, role)| Member {
                kind,
                id,
                role: role.to_owned(),
            })
            .collect();
        self.relations.push(Relation { id, members, tags });
    }

    /// Reads a file by its extension: `.pbf` (`.osm.pbf`) or `.osm` (XML).
    pub fn read(path: &Path) -> Result<OsmData, OsmError> {
        let name = path.to_string_lossy().to_ascii_lowercase();
        if !path.exists() {
            return Err(OsmError::Io {
                path: path.to_owned(),
                message: "no such file".into(),
            });
        }
        if name.ends_with(".pbf") {
            OsmData::read_pbf(path)
        } else if name.ends_with(".osm") || name.ends_with(".xml") {
            OsmData::read_xml(path)
        } else {
            Err(OsmError::Format {
                path: path.to_owned(),
            })
        }
    }

    /// Reads an OpenStreetMap PBF file.
    pub fn read_pbf(path: &Path) -> Result<OsmData, OsmError> {
        use osmpbf::{Element, ElementReader, RelMemberType};
        let pbf_err = |e: osmpbf::Error| OsmError::Pbf {
            path: path.to_owned(),
            message: e.to_string(),
        };
        let reader = ElementReader::from_path(path).map_err(|e| OsmError::Io {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let mut data = OsmData::new();
        let own = |it: osmpbf::TagIter<'_>| -> Tags {
            it.map(|(k, v)| (k.to_owned(), v.to_owned())).collect()
        };
        reader
            .for_each(|element| match element {
                Element::Node(n) => data.add_node(n.id(), n.lat(), n.lon(), own(n.tags())),
                Element::DenseNode(n) => {
                    let tags: Tags = n
                        .tags()
                        .map(|(k, v)| (k.to_owned(), v.to_owned()))
                        .collect();
                    data.add_node(n.id(), n.lat(), n.lon(), tags);
                }
                Element::Way(w) => data.add_way(w.id(), w.refs().collect(), own(w.tags())),
                Element::Relation(r) => {
                    let members = r
                        .members()
                        .map(|m| Member {
                            kind: match m.member_type {
                                RelMemberType::Node => MemberType::Node,
                                RelMemberType::Way => MemberType::Way,
                                RelMemberType::Relation => MemberType::Relation,
                            },
                            id: m.member_id,
                            role: m.role().unwrap_or("").to_owned(),
                        })
                        .collect();
                    data.relations.push(Relation {
                        id: r.id(),
                        members,
                        tags: own(r.tags()),
                    });
                }
            })
            .map_err(pbf_err)?;
        Ok(data)
    }

    /// Reads an OpenStreetMap XML file (`<osm>` with `<node>`, `<way>`, `<relation>`).
    pub fn read_xml(path: &Path) -> Result<OsmData, OsmError> {
        let text = std::fs::read_to_string(path).map_err(|e| OsmError::Io {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        OsmData::parse_xml(&text).map_err(|(offset, message)| OsmError::Xml {
            path: path.to_owned(),
            line: text.as_bytes()[..offset.min(text.len())]
                .iter()
                .filter(|&&b| b == b'\n')
                .count()
                + 1,
            message,
        })
    }

    /// Parses OSM XML text; the error is (byte offset, message).
    pub fn parse_xml(text: &str) -> Result<OsmData, (usize, String)> {
        use quick_xml::XmlVersion;
        use quick_xml::events::{BytesStart, Event};
        let mut reader = quick_xml::Reader::from_str(text);
        let mut data = OsmData::new();
        let mut open = Open::None;
        let attr = |e: &BytesStart<'_>, key: &str| -> Result<Option<String>, String> {
            match e.try_get_attribute(key).map_err(|err| err.to_string())? {
                Some(a) => Ok(Some(
                    a.normalized_value(XmlVersion::Implicit1_0)
                        .map_err(|err| err.to_string())?
                        .into_owned(),
                )),
                None => Ok(None),
            }
        };
        let need = |e: &BytesStart<'_>, key: &str| -> Result<String, String> {
            attr(e, key)?.ok_or_else(|| {
                format!(
                    "<{}> without `{key}`",
                    String::from_utf8_lossy(e.name().as_ref())
                )
            })
        };
        let num = |e: &BytesStart<'_>, key: &str| -> Result<f64, String> {
            let v = need(e, key)?;
            v.parse::<f64>()
                .map_err(|_| format!("`{key}=\"{v}\"` is not a number"))
        };
        let id = |e: &BytesStart<'_>, key: &str| -> Result<i64, String> {
            let v = need(e, key)?;
            v.parse::<i64>()
                .map_err(|_| format!("`{key}=\"{v}\"` is not an id"))
        };
        loop {
            let pos = reader.buffer_position() as usize;
            let event = reader.read_event().map_err(|e| (pos, e.to_string()))?;
            let wrap = |r: Result<(), String>| r.map_err(|m| (pos, m));
            match event {
                Event::Eof => break,
                Event::Start(ref e) | Event::Empty(ref e) => {
                    let empty = matches!(event, Event::Empty(_));
                    wrap((|| {
                        match e.name().as_ref() {
                            b"node" => {
                                open = Open::Node(
                                    id(e, "id")?,
                                    num(e, "lat")?,
                                    num(e, "lon")?,
                                    Tags::new(),
                                )
                            }
                            b"way" => {
                                open = Open::Way(Way {
                                    id: id(e, "id")?,
                                    refs: vec![],
                                    tags: Tags::new(),
                                })
                            }
                            b"relation" => {
                                open = Open::Relation(Relation {
                                    id: id(e, "id")?,
                                    members: vec![],
                                    tags: Tags::new(),
                                })
                            }
                            b"tag" => {
                                let (k, v) = (need(e, "k")?, need(e, "v")?);
                                match &mut open {
                                    Open::Node(_, _, _, t) => t.insert(k, v),
                                    Open::Way(w) => w.tags.insert(k, v),
                                    Open::Relation(r) => r.tags.insert(k, v),
                                    Open::None => None,
                                };
                            }
                            b"nd" => {
                                if let Open::Way(w) = &mut open {
                                    w.refs.push(id(e, "ref")?);
                                }
                            }
                            b"member" => {
                                if let Open::Relation(r) = &mut open {
                                    let kind = match need(e, "type")?.as_str() {
                                        "node" => MemberType::Node,
                                        "way" => MemberType::Way,
                                        "relation" => MemberType::Relation,
                                        other => {
                                            return Err(format!("member type `{other}`"));
                                        }
                                    };
                                    r.members.push(Member {
                                        kind,
                                        id: id(e, "ref")?,
                                        role: attr(e, "role")?.unwrap_or_default(),
                                    });
                                }
                            }
                            _ => {}
                        }
                        Ok(())
                    })())?;
                    if empty {
                        close(&mut data, &mut open, e.name().as_ref());
                    }
                }
                Event::End(ref e) => close(&mut data, &mut open, e.name().as_ref()),
                _ => {}
            }
        }
        Ok(data)
    }
}

/// The element being read in XML.
enum Open {
    None,
    Node(i64, f64, f64, Tags),
    Way(Way),
    Relation(Relation),
}

/// Ends the open element when its tag closes.
fn close(data: &mut OsmData, open: &mut Open, name: &[u8]) {
    if !matches!(name, b"node" | b"way" | b"relation") {
        return;
    }
    match std::mem::replace(open, Open::None) {
        Open::Node(id, lat, lon, tags) => data.add_node(id, lat, lon, tags),
        Open::Way(w) => data.ways.push(w),
        Open::Relation(r) => data.relations.push(r),
        Open::None => {}
    }
}
