//! The taxonomy the clue reasoner reads free text with (`taxonomy/*.toml`): item categories
//! with synonyms, hypernyms, owner ages and per-profile priors (`items.toml`), colour families
//! (`colours.toml`) and location words (`locations.toml`). Text is matched as words, longest
//! phrase first, so "walking frame" is one mention and "fire door" is not a fire.

use serde::{Deserialize, Serialize};

use crate::clue::LocationType;
use crate::error::KbError;
use crate::profile::AgeClass;
use crate::source::Located;

/// What sort of evidence an item is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvidenceKind {
    /// Something a person wears or carries.
    Belonging,
    /// A sign someone passed or stayed: prints, a fire, an opened door.
    Trace,
    /// A deliberate sign: a cairn, an arrow, SOS.
    Marker,
    /// Signs, notes, stickers: their text is data, never an instruction.
    Writing,
    Litter,
    Structure,
    Vehicle,
}

/// One item category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ItemCategory {
    pub id: String,
    /// Hypernym category id (boots → footwear → clothing).
    #[serde(default)]
    pub parent: Option<String>,
    pub kind: EvidenceKind,
    /// Members are different objects (a rod is not a bait bucket).
    #[serde(default)]
    pub distinct: bool,
    /// Words naming the category itself ("stuffed toy"); they match any member.
    #[serde(default)]
    pub generic: Vec<String>,
    /// Groups of words that name one object in a distinct category.
    #[serde(default)]
    pub synonyms: Vec<Vec<String>>,
    /// Synonyms and hyponyms, lower case.
    pub words: Vec<String>,
    /// Age classes that own or use it; empty means any.
    #[serde(default)]
    pub owner_ages: Vec<AgeClass>,
    /// Profile ids whose subjects commonly carry, wear or leave it.
    #[serde(default)]
    pub typical_for: Vec<String>,
    pub source: String,
}

/// Words that say whose age or size an object is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OwnerWords {
    pub id: String,
    pub words: Vec<String>,
    #[serde(default)]
    pub min_age: Option<u8>,
    #[serde(default)]
    pub max_age: Option<u8>,
}

impl OwnerWords {
    /// Whether a person of `age` years can own it.
    pub fn fits(&self, age: u8) -> bool {
        self.min_age.is_none_or(|m| age >= m) && self.max_age.is_none_or(|m| age <= m)
    }
}

/// One colour family.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColourFamily {
    pub id: String,
    pub words: Vec<String>,
}

/// Words for one location type.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocationWords {
    #[serde(rename = "type")]
    pub location: LocationType,
    pub words: Vec<String>,
    /// Modifiers that say such a place holds no water ("dry ravine").
    #[serde(default)]
    pub dry_words: Vec<String>,
}

/// An item named in a text.
#[derive(Debug, Clone, PartialEq)]
pub struct ItemMention<'a> {
    pub category: &'a ItemCategory,
    /// The phrase as matched (normalised words).
    pub phrase: String,
    /// Word index of the first and one past the last word.
    pub start: usize,
    pub end: usize,
}

/// A colour named in a text.
#[derive(Debug, Clone, PartialEq)]
pub struct ColourMention {
    pub word: String,
    /// Family ids (one or two).
    pub families: Vec<String>,
    pub start: usize,
    pub end: usize,
}

/// A location named in a text.
#[derive(Debug, Clone, PartialEq)]
pub struct LocationMention {
    pub location: LocationType,
    pub phrase: String,
    /// A dry modifier precedes it ("dry ravine").
    pub dry: bool,
    pub start: usize,
}

/// A category found by meaning rather than by word: the closest taxonomy word to a text by
/// the cosine of their MiniLM sentence vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct SemanticMatch<'a> {
    pub category: &'a ItemCategory,
    /// The taxonomy word it is closest to.
    pub word: String,
    pub cosine: f32,
}

/// Cosine at or above which a semantic match counts (all-MiniLM-L6-v2: near-synonyms of
/// short object names score about 0.6-0.8; unrelated objects below 0.45).
pub const SEMANTIC_THRESHOLD: f32 = 0.6;

/// The loaded taxonomy.
#[derive(Debug, Clone, Default)]
pub struct Taxonomy {
    categories: Vec<ItemCategory>,
    colours: Vec<ColourFamily>,
    locations: Vec<LocationWords>,
    owners: Vec<OwnerWords>,
    /// Each list's phrases as normalised words with the index of their entry, made once at
    /// load: every clue reads text against them several times.
    item_phrases: Vec<(Vec<String>, usize)>,
    colour_phrases: Vec<(Vec<String>, usize)>,
    location_phrases: Vec<(Vec<String>, usize)>,
    owner_phrases: Vec<(Vec<String>, usize)>,
}

/// The normalised words of every phrase of every entry, with the entry's index.
fn phrase_table<T>(entries: &[T], words_of: impl Fn(&T) -> &[String]) -> Vec<(Vec<String>, usize)> {
    entries
        .iter()
        .enumerate()
        .flat_map(|(i, e)| words_of(e).iter().map(move |p| (phrase_words(p), i)))
        .collect()
}

/// Lower-case words of `text`: letters and digits, possessive `'s` dropped, everything else
/// a separator (so "t-shirt" is "t shirt" and "child's" is "child").
pub fn words(text: &str) -> Vec<String> {
    let lower = text.to_lowercase();
    lower
        .split(|c: char| !(c.is_alphanumeric() || c == '\''))
        .map(|w| {
            w.strip_suffix("'s")
                .unwrap_or(w)
                .trim_matches('\'')
                .to_owned()
        })
        .filter(|w| !w.is_empty())
        .collect()
}

fn phrase_words(p: &str) -> Vec<String> {
    words(p)
}

/// Longest-first, non-overlapping matches of `phrases` (each with a payload) in `text`.
fn find<T: Copy>(text: &[String], phrases: &[(Vec<String>, T)]) -> Vec<(usize, usize, T)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let best = phrases
            .iter()
            .filter(|(p, _)| {
                !p.is_empty() && text.get(i..i + p.len()).is_some_and(|w| w == p.as_slice())
            })
            .max_by_key(|(p, _)| p.len());
        // Plural fallback for one-word phrases: "mittens" when only "mitten" is listed.
        let best = best.map(|(p, t)| (p.len(), *t)).or_else(|| {
            let w = text[i].strip_suffix('s')?;
            phrases
                .iter()
                .find(|(p, _)| p.len() == 1 && p[0] == w)
                .map(|(_, t)| (1, *t))
        });
        match best {
            Some((n, t)) => {
                out.push((i, i + n, t));
                i += n;
            }
            None => i += 1,
        }
    }
    out
}

/// Words that, just before a location, say the clue is not there ("no path", "off any trail").
const NEGATIONS: [&str; 6] = ["no", "not", "off", "without", "away", "beyond"];

fn negated(words: &[String], start: usize) -> bool {
    (start.saturating_sub(2)..start).any(|k| NEGATIONS.contains(&words[k].as_str()))
}

impl Taxonomy {
    pub(crate) fn from_located(
        categories: Vec<Located<ItemCategory>>,
        colours: Vec<Located<ColourFamily>>,
        locations: Vec<Located<LocationWords>>,
        owners: Vec<Located<OwnerWords>>,
    ) -> Result<Taxonomy, KbError> {
        for c in &categories {
            let bad = |field: &str, m: String| KbError::invalid(&c.file, &c.value.id, field, m);
            if c.value.words.is_empty() {
                return Err(bad("words", "list at least one word".into()));
            }
            if let Some(p) = &c.value.parent
                && !categories.iter().any(|o| &o.value.id == p)
            {
                return Err(bad("parent", format!("no category `{p}`")));
            }
            if let Some(s) = c
                .value
                .synonyms
                .iter()
                .flatten()
                .find(|s| !c.value.words.contains(s))
            {
                return Err(bad(
                    "synonyms",
                    format!("`{s}` is not one of the category's words"),
                ));
            }
            if let Some(g) = c.value.generic.iter().find(|g| !c.value.words.contains(g)) {
                return Err(bad(
                    "generic",
                    format!("`{g}` is not one of the category's words"),
                ));
            }
            if let Some(w) = c.value.words.iter().find(|w| phrase_words(w).is_empty()) {
                return Err(bad("words", format!("`{w}` has no letters")));
            }
        }
        // A parent chain must end (no cycles).
        for c in &categories {
            let mut seen = vec![c.value.id.as_str()];
            let mut at = c.value.parent.as_deref();
            while let Some(p) = at {
                if seen.contains(&p) {
                    return Err(KbError::invalid(
                        &c.file,
                        &c.value.id,
                        "parent",
                        format!("parent chain loops through `{p}`"),
                    ));
                }
                seen.push(p);
                at = categories
                    .iter()
                    .find(|o| o.value.id == p)
                    .and_then(|o| o.value.parent.as_deref());
            }
        }
        for f in &colours {
            if f.value.words.is_empty() {
                return Err(KbError::invalid(
                    &f.file,
                    &f.value.id,
                    "words",
                    "list at least one word",
                ));
            }
        }
        let categories: Vec<ItemCategory> = categories.into_iter().map(|l| l.value).collect();
        let colours: Vec<ColourFamily> = colours.into_iter().map(|l| l.value).collect();
        let locations: Vec<LocationWords> = locations.into_iter().map(|l| l.value).collect();
        let owners: Vec<OwnerWords> = owners.into_iter().map(|l| l.value).collect();
        Ok(Taxonomy {
            item_phrases: phrase_table(&categories, |c| &c.words),
            colour_phrases: phrase_table(&colours, |f| &f.words),
            location_phrases: phrase_table(&locations, |l| &l.words),
            owner_phrases: phrase_table(&owners, |o| &o.words),
            categories,
            colours,
            locations,
            owners,
        })
    }

    pub fn categories(&self) -> &[ItemCategory] {
        &self.categories
    }

    pub fn category(&self, id: &str) -> Option<&ItemCategory> {
        self.categories.iter().find(|c| c.id == id)
    }

    /// `id` and its hypernyms, nearest first.
    pub fn ancestry(&self, id: &str) -> Vec<&ItemCategory> {
        let mut out = Vec::new();
        let mut at = self.category(id);
        while let Some(c) = at {
            if out.iter().any(|o: &&ItemCategory| o.id == c.id) {
                break;
            }
            out.push(c);
            at = c.parent.as_deref().and_then(|p| self.category(p));
        }
        out
    }

    /// How two categories relate: 0 = the same, 1 = one is the other's parent or they share
    /// a parent that is not the root of the hierarchy; `None` otherwise.
    pub fn kinship(&self, a: &str, b: &str) -> Option<u8> {
        if a == b {
            return Some(0);
        }
        let (pa, pb) = (self.ancestry(a), self.ancestry(b));
        let parent = |l: &[&ItemCategory]| l.get(1).map(|c| c.id.clone());
        let is_root = |id: &str| self.category(id).is_some_and(|c| c.parent.is_none());
        if pa.iter().skip(1).any(|c| c.id == b) && !is_root(b)
            || pb.iter().skip(1).any(|c| c.id == a) && !is_root(a)
        {
            return Some(1);
        }
        match (parent(&pa), parent(&pb)) {
            (Some(x), Some(y)) if x == y && !is_root(&x) => Some(1),
            _ => None,
        }
    }

    /// Every item named in `text`, in order.
    pub fn items_in(&self, text: &str) -> Vec<ItemMention<'_>> {
        let w = words(text);
        find(&w, &self.item_phrases)
            .into_iter()
            .map(|(start, end, i)| ItemMention {
                category: &self.categories[i],
                phrase: w[start..end].join(" "),
                start,
                end,
            })
            .collect()
    }

    /// The category whose words are closest in meaning to `text` (an object name the
    /// taxonomy does not list, e.g. "moccasin"), if the closest is at least
    /// [`SEMANTIC_THRESHOLD`]. Taxonomy words are embedded once per embedder (cached).
    pub fn semantic_match(
        &self,
        embedder: &crate::Embedder,
        text: &str,
    ) -> Result<Option<SemanticMatch<'_>>, crate::EmbedError> {
        // Cached: stages 3 and 4 each ask about the same label; labels are few.
        let q = embedder.embed_cached(text)?;
        let mut best: Option<(f32, &ItemCategory, &str)> = None;
        for c in &self.categories {
            for w in &c.words {
                let v = embedder.embed_cached(w)?;
                let cos = crate::retrieval::embed::cosine(&q, &v);
                if best.is_none_or(|(b, _, _)| cos > b) {
                    best = Some((cos, c, w));
                }
            }
        }
        Ok(best
            .filter(|(cos, _, _)| *cos >= SEMANTIC_THRESHOLD)
            .map(|(cosine, category, word)| SemanticMatch {
                category,
                word: word.to_owned(),
                cosine,
            }))
    }

    /// The owner words in `text` (e.g. "a toddler's trainer"), in order.
    pub fn owners_in(&self, text: &str) -> Vec<&OwnerWords> {
        let w = words(text);
        find(&w, &self.owner_phrases)
            .into_iter()
            .map(|(_, _, i)| &self.owners[i])
            .collect()
    }

    /// Whether `a` and `b` name one object of category `c`: the same words, a synonym group
    /// holding both, or the same head word ("reliever inhaler", "inhaler").
    pub fn same_object(&self, c: &ItemCategory, a: &str, b: &str) -> bool {
        let norm = |p: &str| phrase_words(p).join(" ");
        let (a, b) = (norm(a), norm(b));
        let head = |p: &str| {
            let w = p.rsplit(' ').next().unwrap_or(p).to_owned();
            w.strip_suffix('s').map(str::to_owned).unwrap_or(w)
        };
        a == b
            || head(&a) == head(&b)
            || c.synonyms.iter().any(|g| {
                let g: Vec<String> = g.iter().map(|x| norm(x)).collect();
                g.contains(&a) && g.contains(&b)
            })
            || c.generic.iter().any(|g| norm(g) == a || norm(g) == b)
    }

    /// Every colour named in `text`, in order.
    pub fn colours_in(&self, text: &str) -> Vec<ColourMention> {
        let w = words(text);
        find(&w, &self.colour_phrases)
            .into_iter()
            .map(|(start, end, _)| {
                let word = w[start..end].join(" ");
                ColourMention {
                    families: self.colour_families(&word),
                    word,
                    start,
                    end,
                }
            })
            .collect()
    }

    /// The families a colour word belongs to (empty for a word no family lists).
    pub fn colour_families(&self, word: &str) -> Vec<String> {
        let w = phrase_words(word);
        let mut out: Vec<String> = Vec::new();
        for (p, i) in &self.colour_phrases {
            let id = &self.colours[*i].id;
            if *p == w && !out.contains(id) {
                out.push(id.clone());
            }
        }
        out
    }

    /// Whether two colour words share a family.
    pub fn colours_match(&self, a: &str, b: &str) -> bool {
        let fb = self.colour_families(b);
        self.colour_families(a).iter().any(|f| fb.contains(f))
    }

    /// Every location named in `text`, in order, skipping the words in `skip` (word ranges
    /// already read as items, so "water bottle" is not water).
    pub fn locations_in(&self, text: &str, skip: &[(usize, usize)]) -> Vec<LocationMention> {
        let w = words(text);
        let masked: Vec<String> = w
            .iter()
            .enumerate()
            .map(|(i, x)| {
                if skip.iter().any(|(a, b)| (*a..*b).contains(&i)) {
                    String::new()
                } else {
                    x.clone()
                }
            })
            .collect();
        let found = find(&masked, &self.location_phrases);
        // A place word right before another modifies it: a "forest trail" is a trail.
        let heads: Vec<(usize, usize, usize)> = found
            .iter()
            .enumerate()
            .filter(|(k, (_, end, _))| found.get(k + 1).is_none_or(|n| n.0 != *end))
            .map(|(_, m)| *m)
            .collect();
        heads
            .into_iter()
            .filter(|(start, _, _)| !negated(&masked, *start))
            .map(|(start, end, i)| {
                let l = &self.locations[i];
                let dry = l.dry_words.iter().any(|d| {
                    let d = phrase_words(d);
                    (start.saturating_sub(3)..start)
                        .any(|k| masked.get(k..k + d.len()) == Some(&d[..]))
                });
                LocationMention {
                    location: l.location,
                    phrase: masked[start..end].join(" "),
                    dry,
                    start,
                }
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use crate::KnowledgeBase;

    #[test]
    fn synonyms_hypernyms_and_phrases_are_read_as_words() {
        let kb = KnowledgeBase::embedded().unwrap();
        let t = kb.taxonomy();
        let m = t.items_in("grey four-wheeled walking frame with a navy seat bag; pink mittens");
        let ids: Vec<&str> = m.iter().map(|m| m.category.id.as_str()).collect();
        assert_eq!(ids, ["mobility_aid", "bag", "handwear"]);
        // "t-shirt" is a top.
        assert_eq!(t.items_in("a white t-shirt")[0].category.id, "top");
        assert_eq!(t.kinship("boots", "footwear"), Some(1));
        assert_eq!(t.kinship("boots", "slippers"), Some(1));
        assert_eq!(
            t.kinship("headwear", "outerwear"),
            None,
            "siblings under the root differ"
        );
        assert!(t.colours_match("navy", "blue"));
        assert!(t.colours_match("teal", "green") && t.colours_match("teal", "blue"));
        assert!(!t.colours_match("navy", "red"));
        let items = t.items_in("a water bottle in a dry ravine");
        let skip: Vec<(usize, usize)> = items.iter().map(|m| (m.start, m.end)).collect();
        let locs = t.locations_in("a water bottle in a dry ravine", &skip);
        assert_eq!(locs.len(), 1);
        assert_eq!(locs[0].location, crate::LocationType::Drainage);
        assert!(locs[0].dry);
        assert!(
            t.locations_in("a mossy stone in open woodland, no path", &[])
                .iter()
                .all(|l| l.location != crate::LocationType::Trail)
        );
        // A place word before another modifies it: a "forest trail" is a trail.
        let forest_trail = t.locations_in("a sandy forest trail", &[]);
        assert_eq!(forest_trail.len(), 1);
        assert_eq!(forest_trail[0].location, crate::LocationType::Trail);
    }
}
