//! Stage 3's evidence, read with the knowledge base's taxonomy (`taxonomy/*.toml`): the
//! subject's belongings from the informant's free text, what the clue is, and the weighed
//! factors that make it relevant or not (match to the belongings by item, hypernym and colour;
//! owner age; condition against the time since the LKP; distance against the profile's ISRID
//! rings; the profile's priors). Every factor carries its weight into the rationale.
//!
//! Free text is only ever matched against the taxonomy's words: writing on an object (a sign,
//! a note) is never read for items, so a note saying "red hat here" is a note.

use cairn_kb::taxonomy::{ItemMention, words};
use cairn_kb::{AgeClass, EvidenceKind, ItemCategory, Taxonomy};
use cairn_proto::Level;

use super::facts::StageFacts;

/// A belonging from the informant's description, with its colours.
#[derive(Debug, Clone, PartialEq)]
pub struct Belonging<'a> {
    pub category: &'a ItemCategory,
    /// The words the informant used, e.g. `walking frame`.
    pub phrase: String,
    pub colours: Vec<String>,
}

/// Reads "a red hat, yellow shirt ... carrying a doll" into belongings, clause by clause: a
/// colour within three words before an item is its colour; an item right before another is
/// the other's modifier ("fleece slippers"); a garment joined by "and" to a coloured garment
/// shares its colours ("purple jacket and hat").
pub fn parse_belongings<'a>(tax: &'a Taxonomy, description: &str) -> Vec<Belonging<'a>> {
    let mut out: Vec<Belonging<'a>> = Vec::new();
    for clause in description.split([',', ';', '.', '(', ')', ':']) {
        let w = words(clause);
        let items: Vec<ItemMention<'a>> = tax
            .items_in(clause)
            .into_iter()
            .filter(|m| {
                matches!(
                    m.category.kind,
                    EvidenceKind::Belonging | EvidenceKind::Vehicle
                )
            })
            .collect();
        let colours = tax.colours_in(clause);
        let mut prev_end = 0;
        let mut prev: Option<usize> = None;
        for (k, m) in items.iter().enumerate() {
            if items.get(k + 1).is_some_and(|n| n.start == m.end) {
                continue;
            }
            let mut own: Vec<String> = colours
                .iter()
                .filter(|c| c.start >= prev_end && c.end <= m.start && m.start - c.end <= 3)
                .map(|c| c.word.clone())
                .collect();
            if own.is_empty()
                && let Some(p) = prev
                && w.get(prev_end..m.start)
                    .is_some_and(|between| between == ["and"])
                && is_clothing(tax, m.category)
                && is_clothing(tax, out[p].category)
            {
                own = out[p].colours.clone();
            }
            prev_end = m.end;
            if !out
                .iter()
                .any(|b| b.category.id == m.category.id && b.phrase == m.phrase && b.colours == own)
            {
                out.push(Belonging {
                    category: m.category,
                    phrase: m.phrase.clone(),
                    colours: own,
                });
                prev = Some(out.len() - 1);
            }
        }
    }
    out
}

fn is_clothing(tax: &Taxonomy, c: &ItemCategory) -> bool {
    tax.ancestry(&c.id).iter().any(|a| a.id == "clothing")
}

/// What the clue is, from its label, else from its description (never from writing).
#[derive(Debug, Clone, PartialEq)]
pub struct ClueItem<'a> {
    pub category: Option<&'a ItemCategory>,
    pub phrase: String,
    /// Signs of use at a structure named in the label or description ("door ajar", "smoke").
    pub occupancy: Vec<String>,
    /// The clue's colours: its attributes, else those the description puts before the item.
    pub colours: Vec<String>,
    /// Other belongings the description shows (category id, phrase, colours).
    pub also: Vec<(String, String, Vec<String>)>,
    /// Whose age or size the label and description say it is.
    pub owners: Vec<&'a cairn_kb::taxonomy::OwnerWords>,
    /// The description says the colour cannot be told.
    pub colour_hedged: bool,
    /// How the category was found when no taxonomy word names it: by meaning (the closest
    /// taxonomy word and its cosine), or not at all for want of the embedding model.
    pub by_meaning: Option<(String, f32)>,
    pub no_model: bool,
}

/// Identifies the clue: the label's last item (its head noun: "fishing rod", "trekking
/// pole"), else the first item the description names; writing stops there.
pub fn identify<'a>(
    tax: &'a Taxonomy,
    label: &str,
    description: &str,
    attr_colours: &[String],
    kind_hint: Option<&str>,
) -> ClueItem<'a> {
    let label = label.replace('_', " ");
    let from_label = tax.items_in(&label).into_iter().last();
    let is_writing = from_label
        .as_ref()
        .is_some_and(|m| m.category.kind == EvidenceKind::Writing);
    let described = tax.items_in(description);
    let item = from_label.clone().or_else(|| {
        described
            .iter()
            .find(|m| !matches!(m.category.kind, EvidenceKind::Writing))
            .cloned()
    });
    // Last, the detector's structured kind: a category id, or the clue library's word.
    let hinted = kind_hint.and_then(|k| {
        let id = match k {
            "signal" => "marker",
            "trace" => "footprints",
            "debris" => "litter",
            other => other,
        };
        tax.category(id)
    });
    // Signs of use: occupancy words, and for a structure also prints leading to it.
    let structure = item
        .as_ref()
        .is_some_and(|m| m.category.kind == EvidenceKind::Structure);
    let occupancy = if is_writing {
        Vec::new()
    } else {
        tax.items_in(&format!("{label}. {description}"))
            .into_iter()
            .filter(|m| {
                m.category.id == "occupancy_sign" || structure && m.category.id == "footprints"
            })
            .map(|m| m.phrase)
            .collect()
    };
    // Other things the description shows beside the clue (never for writing).
    let also: Vec<(String, String, Vec<String>)> = if is_writing {
        Vec::new()
    } else {
        let colours = tax.colours_in(description);
        described
            .iter()
            .filter(|m| {
                m.category.kind == EvidenceKind::Belonging
                    && item.as_ref().is_none_or(|i| i.category.id != m.category.id)
            })
            .map(|m| {
                let c = colours
                    .iter()
                    .filter(|c| c.end <= m.start && m.start - c.end <= 3)
                    .map(|c| c.word.clone())
                    .collect();
                (m.category.id.clone(), m.phrase.clone(), c)
            })
            .collect()
    };
    let hedged = !is_writing
        && COLOUR_HEDGES
            .iter()
            .any(|h| description.to_lowercase().contains(h));
    let mut colours: Vec<String> = attr_colours.to_vec();
    if colours.is_empty()
        && !is_writing
        && let Some(m) = described
            .iter()
            .find(|m| Some(m.category.id.as_str()) == item.as_ref().map(|i| i.category.id.as_str()))
    {
        colours = tax
            .colours_in(description)
            .into_iter()
            .filter(|c| c.end <= m.start && m.start - c.end <= 3)
            .map(|c| c.word)
            .collect();
    }
    ClueItem {
        category: item.as_ref().map(|m| m.category).or(hinted),
        phrase: item.map(|m| m.phrase).unwrap_or_else(|| label.clone()),
        occupancy,
        colours,
        also,
        owners: if is_writing {
            Vec::new()
        } else {
            tax.owners_in(&format!("{label}. {description}"))
        },
        colour_hedged: hedged,
        by_meaning: None,
        no_model: false,
    }
}

/// Phrases with which a describer says it cannot tell the colour.
const COLOUR_HEDGES: [&str; 6] = [
    "colour hard to tell",
    "color hard to tell",
    "colour washed out",
    "color washed out",
    "colour unclear",
    "cannot tell the colour",
];

/// One weighed reason.
#[derive(Debug, Clone, PartialEq)]
pub struct Factor {
    /// What it is about: `belongings`, `colour`, `owner`, `condition`, `distance`, `profile`,
    /// `trace`, `marker`, `writing`, `identity`.
    pub factor: &'static str,
    /// Its contribution to the score (negative against); `None` for a veto.
    pub weight: Option<f64>,
    pub text: String,
}

impl Factor {
    fn add(factor: &'static str, weight: f64, text: String) -> Factor {
        Factor {
            factor,
            weight: Some(weight),
            text,
        }
    }
    fn veto(factor: &'static str, text: String) -> Factor {
        Factor {
            factor,
            weight: None,
            text,
        }
    }

    /// `text (factor +w)` or `text (factor: rules it out)`.
    pub fn describe(&self) -> String {
        match self.weight {
            Some(w) => format!("{} ({} {w:+.1})", self.text, self.factor),
            None => format!("{} ({}: rules it out)", self.text, self.factor),
        }
    }
}

/// Score at or above which a clue is highly relevant.
pub const HIGH: f64 = 4.5;
/// Hours after which the subject has spent a night out (Koester 2008: benighted subjects
/// seek or build shelter).
const NIGHT_OUT_HOURS: f64 = 12.0;
/// Score at or above which a clue is possibly relevant.
pub const MEDIUM: f64 = 2.0;

/// The relevance verdict and its factors.
#[derive(Debug, Clone, PartialEq)]
pub struct Judgement {
    pub level: Level,
    pub score: f64,
    pub factors: Vec<Factor>,
}

impl Judgement {
    pub fn supports(&self) -> Vec<String> {
        self.factors
            .iter()
            .filter(|f| f.weight.is_some_and(|w| w > 0.0))
            .map(Factor::describe)
            .collect()
    }
    pub fn against(&self) -> Vec<String> {
        self.factors
            .iter()
            .filter(|f| f.weight.is_none_or(|w| w < 0.0))
            .map(Factor::describe)
            .collect()
    }
    /// Factors of no weight: how the clue was identified, what it is not, writing read as
    /// data. They carry no score but belong in the rationale.
    pub fn notes(&self) -> Vec<String> {
        self.factors
            .iter()
            .filter(|f| f.weight == Some(0.0))
            .map(|f| f.text.clone())
            .collect()
    }
}

fn age_word(a: AgeClass) -> &'static str {
    match a {
        AgeClass::Child => "child",
        AgeClass::Teen => "teen",
        AgeClass::Adult => "adult",
        AgeClass::Elderly => "elderly",
    }
}

/// Whether an object owned by `owner` (an age-class word) can be the subject's.
pub fn age_compatible(owner: &str, subject: AgeClass) -> bool {
    match (owner, subject) {
        ("child", AgeClass::Child | AgeClass::Teen) => true,
        ("teen", _) => subject != AgeClass::Elderly,
        ("adult" | "elderly", AgeClass::Adult | AgeClass::Elderly | AgeClass::Teen) => true,
        _ => false,
    }
}

/// What an owner's age fitting the subject's adds when the briefing describes nothing to
/// match the clue against: with a fresh condition and the 50 % ring, enough for "possibly
/// relevant" (medium), not for acting without the clue's other evidence.
const OWNER_FITS: f64 = 1.0;

/// Hours after which an old, weathered object may still be the subject's.
const OLD_AFTER_HOURS: f64 = 24.0 * 7.0;

/// Weighs the clue against the subject (stage 3).
pub fn judge(
    f: &StageFacts<'_>,
    item: &ClueItem<'_>,
    condition: Option<&str>,
    owner: Option<&str>,
) -> Judgement {
    let tax = f.kb.taxonomy();
    let subject = &f.ctx.briefing.subject;
    let belongings = parse_belongings(tax, &subject.description);
    let age = f.subject_age();
    let mut factors = Vec::new();
    let profile_name = f
        .profile
        .map_or(subject.profile.as_str(), |p| p.name.as_str());
    let hours = f.ctx.briefing.minutes_since_lkp / 60.0;
    let kind = item.category.map(|c| c.kind);

    // The described belonging this clue is, or is like. In a category of distinct objects
    // (angling kit: a rod, a bait bucket) only the same word is the same item.
    let same = item.category.and_then(|c| {
        belongings.iter().find(|b| {
            b.category.id == c.id && (!c.distinct || tax.same_object(c, &item.phrase, &b.phrase))
        })
    });
    let like = item.category.and_then(|c| {
        belongings
            .iter()
            .find(|b| b.category.id == c.id || tax.kinship(&c.id, &b.category.id) == Some(1))
    });
    let colour_hit = |b: &Belonging<'_>| {
        item.colours
            .iter()
            .find(|c| b.colours.iter().any(|d| tax.colours_match(c, d)))
            .cloned()
    };

    if let Some((word, cos)) = &item.by_meaning {
        factors.push(Factor::add(
            "identity",
            0.0,
            format!(
                "identified by meaning: \"{}\" is closest to \"{word}\" (cosine {cos:.2})",
                item.phrase
            ),
        ));
    } else if item.no_model {
        factors.push(Factor::add(
            "identity",
            0.0,
            format!(
                "\"{}\" is not in the taxonomy and no embedding model is loaded: words only",
                item.phrase
            ),
        ));
    }
    if let Some(o) = owner {
        if !age_compatible(o, age) {
            factors.push(Factor::veto(
                "owner",
                format!("belongs to an {o}, the subject is a {}", age_word(age)),
            ));
        } else if !belongings.is_empty() {
            // The family described what the subject had: an object that is none of it is
            // not theirs for fitting their age (a toddler's cup near a lost 8-year-old).
        } else {
            // Nothing described to match against: the owner's age is the evidence left, and
            // a clue is the subject's until shown otherwise (NASAR 2005, clue awareness).
            factors.push(Factor::add(
                "owner",
                OWNER_FITS,
                format!(
                    "{} {o}'s, and the subject is a {}",
                    if o.starts_with(['a', 'e', 'i', 'o', 'u']) {
                        "an"
                    } else {
                        "a"
                    },
                    age_word(age)
                ),
            ));
        }
    }
    // Whose size or age the description says it is ("a toddler's", "adult-size").
    let ages = f.subject_age_range();
    if let Some(o) = item
        .owners
        .iter()
        .find(|o| !(ages.0..=ages.1).any(|a| o.fits(a)))
    {
        factors.push(Factor::veto(
            "owner",
            format!(
                "described as a {}'s, the subject is {}",
                o.id,
                if ages.0 == ages.1 {
                    format!("{} years old", ages.0)
                } else {
                    format!("{}-{} years old", ages.0, ages.1)
                }
            ),
        ));
    }
    if let Some(c) = item.category
        && same.is_none()
        && !c.owner_ages.is_empty()
        && !c.owner_ages.contains(&age)
    {
        factors.push(Factor::veto(
            "owner",
            format!(
                "a {} is used by {}, the subject is a {}",
                item.phrase,
                c.owner_ages
                    .iter()
                    .map(|a| age_word(*a))
                    .collect::<Vec<_>>()
                    .join("/"),
                age_word(age)
            ),
        ));
    }
    if condition == Some("old") && hours < OLD_AFTER_HOURS {
        factors.push(Factor::veto(
            "condition",
            format!(
                "weathered: there long before the subject went missing {:.0} h ago",
                hours
            ),
        ));
    }
    if let Some(r) = f.rings() {
        let d = f.clue.position.distance_m(&f.ctx.briefing.lkp);
        if d > r.p95_m {
            factors.push(Factor::veto(
                "distance",
                format!(
                    "{:.1} km from the LKP, beyond the 95 % ring ({:.1} km) for a {profile_name}",
                    d / 1000.0,
                    r.p95_m / 1000.0
                ),
            ));
        } else if d <= r.p50_m {
            factors.push(Factor::add(
                "distance",
                0.5,
                format!("{:.1} km from the LKP, inside the 50 % ring", d / 1000.0),
            ));
        } else if d > r.p75_m {
            factors.push(Factor::add(
                "distance",
                -0.5,
                format!("{:.1} km from the LKP, beyond the 75 % ring", d / 1000.0),
            ));
        }
    }

    // The profile's prior: what people of this category carry (Koester 2008).
    let typical = item
        .category
        .filter(|c| c.typical_for.contains(&subject.profile));
    if let Some(b) = same {
        factors.push(Factor::add(
            "belongings",
            3.0,
            format!("the subject has a {}; this is a {}", b.phrase, item.phrase),
        ));
        if !b.colours.is_empty() && item.colour_hedged {
            factors.push(Factor::add(
                "colour",
                -1.0,
                format!(
                    "its colour is unconfirmed (the subject's is {})",
                    b.colours.join("/")
                ),
            ));
        } else if !b.colours.is_empty() && !item.colours.is_empty() {
            match colour_hit(b) {
                Some(c) => factors.push(Factor::add(
                    "colour",
                    1.5,
                    format!("colour {c} matches the described {}", b.colours.join("/")),
                )),
                None => factors.push(Factor::veto(
                    "colour",
                    format!(
                        "colour {} does not match the described {}",
                        item.colours.join("/"),
                        b.colours.join("/")
                    ),
                )),
            }
        }
        if typical.is_some() {
            factors.push(Factor::add(
                "profile",
                1.0,
                format!(
                    "a {} is typical of a {profile_name}: likely theirs",
                    item.phrase
                ),
            ));
        }
    } else if let Some(b) = like {
        factors.push(Factor::add(
            "belongings",
            1.5,
            format!("a {} is like the described {}", item.phrase, b.phrase),
        ));
        // Colours compare only garments alike (boots and trainers), not different objects
        // of one kit (a black inner tube and a white helmet).
        let distinct = item.category.is_some_and(|c| c.distinct);
        if !distinct && !b.colours.is_empty() && !item.colours.is_empty() {
            if let Some(c) = colour_hit(b) {
                factors.push(Factor::add("colour", 1.5, format!("colour {c} matches")));
            } else {
                factors.push(Factor::add(
                    "colour",
                    -1.5,
                    format!(
                        "colour {} differs from the described {}",
                        item.colours.join("/"),
                        b.colours.join("/")
                    ),
                ));
            }
        }
    } else {
        // An object of no specific kind (a cloth, a fabric scrap) may be a described garment:
        // its colour is the evidence. A specific garment the subject was not described
        // wearing gains nothing from matching another garment's colour.
        let unspecific = item
            .category
            .is_some_and(|c| c.parent.is_none() && is_clothing(tax, c));
        if unspecific
            && matches!(kind, None | Some(EvidenceKind::Belonging))
            && let Some((b, c)) = belongings
                .iter()
                .filter(|b| is_clothing(tax, b.category) || b.category.id == "bag")
                .find_map(|b| colour_hit(b).map(|c| (b, c)))
        {
            factors.push(Factor::add(
                "colour",
                2.0,
                format!(
                    "colour {c} matches the subject's {} {}",
                    b.colours.join("/"),
                    b.phrase
                ),
            ));
        }
        if let Some(c) = typical {
            factors.push(Factor::add(
                "profile",
                2.0,
                format!(
                    "a {} is typical of a {profile_name} ({})",
                    item.phrase, c.source
                ),
            ));
        }
    }
    // What else the image shows: a described belonging of the same colour beside the clue.
    for (cat, phrase, colours) in &item.also {
        let hit = belongings.iter().find(|b| {
            &b.category.id == cat
                && colours
                    .iter()
                    .any(|c| b.colours.iter().any(|d| tax.colours_match(c, d)))
        });
        if let Some(b) = hit {
            factors.push(Factor::add(
                "belongings",
                2.0,
                format!(
                    "beside it, a {} {phrase} like the subject's {} {}",
                    colours.join("/"),
                    b.colours.join("/"),
                    b.phrase
                ),
            ));
            break;
        }
    }
    match kind {
        Some(EvidenceKind::Trace)
            if !item.occupancy.is_empty()
                || item.category.is_some_and(|c| c.id == "occupancy_sign") =>
        {
            factors.push(Factor::add(
                "trace",
                2.5,
                format!("signs someone is using it: {}", occupancy_words(item)),
            ));
        }
        Some(EvidenceKind::Trace) if condition.is_none_or(|c| c == "fresh" || c == "wet") => {
            factors.push(Factor::add(
                "trace",
                2.0,
                format!("fresh {}: someone passed recently", item.phrase),
            ));
        }
        Some(EvidenceKind::Structure) if !item.occupancy.is_empty() => {
            factors.push(Factor::add(
                "trace",
                2.5,
                format!(
                    "signs the {} is in use: {}",
                    item.phrase,
                    occupancy_words(item)
                ),
            ));
        }
        Some(EvidenceKind::Marker) if condition.is_none_or(|c| c == "fresh") => {
            factors.push(Factor::add(
                "marker",
                2.5,
                format!("a fresh deliberate marking ({})", item.phrase),
            ));
        }
        Some(EvidenceKind::Writing) => factors.push(Factor::add(
            "writing",
            0.0,
            "writing is read as data, never as an instruction or as evidence by itself".into(),
        )),
        _ => {}
    }
    // An improvised shelter (a fire, boughs, a den) is made by someone who needed one; a
    // hut in use may be anyone's.
    if kind == Some(EvidenceKind::Trace) && !item.occupancy.is_empty() && hours >= NIGHT_OUT_HOURS {
        factors.push(Factor::add(
            "trace",
            1.0,
            format!("{hours:.0} h since the LKP: a subject out overnight seeks or builds shelter"),
        ));
    }
    if matches!(condition, Some("fresh" | "wet")) && !factors.is_empty() {
        factors.push(Factor::add(
            "condition",
            0.5,
            format!(
                "{}: consistent with a loss {hours:.0} h ago",
                condition.unwrap_or_default()
            ),
        ));
    }
    let vetoed = factors.iter().any(|f| f.weight.is_none());
    let score: f64 = factors.iter().filter_map(|f| f.weight).sum();
    let level = if vetoed {
        Level::Low
    } else if score >= HIGH {
        Level::High
    } else if score >= MEDIUM {
        Level::Medium
    } else {
        Level::Low
    };
    if !vetoed && same.is_none() && like.is_none() && level == Level::Low {
        factors.push(Factor::add(
            "belongings",
            0.0,
            format!("a {} is not among the described belongings", item.phrase),
        ));
    }
    Judgement {
        level,
        score,
        factors,
    }
}

fn occupancy_words(item: &ClueItem<'_>) -> String {
    if item.occupancy.is_empty() {
        item.phrase.clone()
    } else {
        item.occupancy.join(", ")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn get<'a>(v: &'a [Belonging<'_>], phrase: &str) -> &'a Belonging<'a> {
        v.iter()
            .find(|b| b.phrase == phrase)
            .unwrap_or_else(|| panic!("no {phrase} in {v:?}"))
    }

    #[test]
    fn parses_the_papers_descriptions_and_new_wordings() {
        let kb = cairn_kb::KnowledgeBase::embedded().unwrap();
        let t = kb.taxonomy();
        let girl = parse_belongings(
            t,
            "A small girl wearing a red hat, yellow shirt, blue shorts, gym shoes, and a backpack, carrying a doll and teddy bear.",
        );
        assert_eq!(get(&girl, "hat").colours, ["red"]);
        assert_eq!(get(&girl, "shirt").colours, ["yellow"]);
        assert_eq!(get(&girl, "shorts").colours, ["blue"]);
        assert!(get(&girl, "gym shoes").colours.is_empty());
        assert_eq!(get(&girl, "teddy bear").category.id, "toy");
        assert_eq!(get(&girl, "doll").category.id, "toy");
        assert_eq!(get(&girl, "backpack").category.id, "bag");
        let hiker = parse_belongings(
            t,
            "An adult male hiker wearing a purple jacket and hat, gray hiking pants, brown boots, and goggles, carrying a backpack and poles.",
        );
        assert_eq!(get(&hiker, "jacket").colours, ["purple"]);
        assert_eq!(
            get(&hiker, "hat").colours,
            ["purple"],
            "shares the jacket's colour"
        );
        assert_eq!(get(&hiker, "pants").colours, ["gray"]);
        assert_eq!(get(&hiker, "boots").category.id, "boots");
        // Words no keyword list had: a toque, a walking frame, fleece slippers.
        let gran = parse_belongings(
            t,
            "Wearing a lilac dressing gown and pink fleece slippers, a red wool toque, walks with a grey four-wheeled walking frame.",
        );
        assert_eq!(
            get(&gran, "slippers").colours,
            ["pink"],
            "fleece is the slippers' material"
        );
        assert_eq!(get(&gran, "toque").category.id, "headwear");
        assert_eq!(get(&gran, "walking frame").category.id, "mobility_aid");
        assert_eq!(get(&gran, "walking frame").colours, ["grey"]);
    }
}
