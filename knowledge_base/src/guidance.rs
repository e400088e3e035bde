//! SAR guidance entries: the curated knowledge the pipeline retrieves (paper Sec. 3: "73
//! entries ... organized using a hierarchical tag structure").
//!
//! File format (`guidance/*.toml`), one `[[entry]]` table per entry:
//!
//! ```toml
//! [[entry]]
//! id = "tactics.water.clue_in_water"          # unique, [a-z0-9_.-]
//! tags = ["tactics/water/shoreline"]          # hierarchical tag paths, >= 1
//! stages = ["tactics", "plan"]                # the pipeline stages it serves, >= 1
//! strategies = ["waterways"]                  # optional: strategies it supports
//! text = "If a clue is found in a body of water, ..."
//! source = "Koester, Lost Person Behavior (2008), ..."
//! ```

use cairn_proto::Strategy;
use serde::{Deserialize, Serialize};

use crate::error::KbError;
use crate::stage::Stage;

/// The tag roots an entry's tag path may start with.
pub const TAG_ROOTS: [&str; 9] = [
    "tactics",
    "behavior",
    "clue",
    "relevance",
    "planning",
    "regulation",
    "safety",
    "ethics",
    "autonomy",
];

/// One piece of SAR guidance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuidanceEntry {
    /// Unique id, e.g. `tactics.water.clue_in_water`.
    pub id: String,
    /// Hierarchical tag paths, e.g. `tactics/water/shoreline`.
    pub tags: Vec<String>,
    /// The pipeline stages this entry informs.
    pub stages: Vec<Stage>,
    /// The search strategies this entry argues for, if any (lets the deterministic reasoner
    /// map guidance to Eq. 2's `s_k`).
    #[serde(default)]
    pub strategies: Vec<Strategy>,
    /// The guidance, in our own words.
    pub text: String,
    /// Where it comes from: book and chapter, manual, or regulation section.
    pub source: String,
}

impl GuidanceEntry {
    /// Whether any tag equals `prefix` or lies below it (`tactics/water` matches
    /// `tactics/water/shoreline`, not `tactics/waterfall`).
    pub fn has_tag_prefix(&self, prefix: &str) -> bool {
        let prefix = prefix.trim_end_matches('/');
        self.tags.iter().any(|t| {
            t == prefix || (t.starts_with(prefix) && t.as_bytes().get(prefix.len()) == Some(&b'/'))
        })
    }

    /// Whether this entry serves `stage`.
    pub fn serves(&self, stage: Stage) -> bool {
        self.stages.contains(&stage)
    }

    /// The text the retriever indexes: tags (as words) and text.
    pub fn index_text(&self) -> String {
        let mut s = String::new();
        for t in &self.tags {
            s.push_str(&t.replace(['/', '_'], " "));
            s.push_str(". ");
        }
        s.push_str(&self.text);
        s
    }

    pub(crate) fn validate(&self, file: &str) -> Result<(), KbError> {
        let bad = |field: &str, msg: String| KbError::invalid(file, &self.id, field, msg);
        check_id(&self.id).map_err(|m| bad("id", m.to_string()))?;
        if self.tags.is_empty() {
            return Err(bad("tags", "at least one tag path is required".into()));
        }
        for (i, tag) in self.tags.iter().enumerate() {
            check_tag(tag).map_err(|m| bad(&format!("tags[{i}]"), m.to_string()))?;
        }
        if self.stages.is_empty() {
            return Err(bad("stages", "at least one stage is required".into()));
        }
        if self.text.split_whitespace().count() < 6 {
            return Err(bad(
                "text",
                "guidance text must be a sentence (at least 6 words)".into(),
            ));
        }
        if self.source.trim().len() < 4 {
            return Err(bad("source", "a source citation is required".into()));
        }
        Ok(())
    }
}

/// Why an id or a tag path is malformed ([`check_id`], [`check_tag`]); the message of a
/// [`crate::KbError::Invalid`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum NameError {
    #[error("must not be empty")]
    EmptyId,
    #[error("`{id}` contains `{c}`; ids use a-z, 0-9, `_`, `.`, `-`")]
    IdChar { id: String, c: char },
    #[error("tag `{tag}` needs at least two segments, e.g. `tactics/water`")]
    TagSegments { tag: String },
    #[error("tag `{tag}`: segments use a-z, 0-9 and `_`, separated by `/`")]
    TagChars { tag: String },
    #[error("tag `{tag}`: root must be one of {}", TAG_ROOTS.join(", "))]
    TagRoot { tag: String },
}

/// Ids: non-empty, lowercase ASCII letters, digits, `_`, `.`, `-`.
pub(crate) fn check_id(id: &str) -> Result<(), NameError> {
    if id.is_empty() {
        return Err(NameError::EmptyId);
    }
    if let Some(c) = id
        .chars()
        .find(|c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || matches!(c, '_' | '.' | '-')))
    {
        return Err(NameError::IdChar {
            id: id.to_owned(),
            c,
        });
    }
    Ok(())
}

/// Tag paths: two or more `/`-separated segments of `[a-z0-9_]`, rooted in [`TAG_ROOTS`].
pub(crate) fn check_tag(tag: &str) -> Result<(), NameError> {
    let segments: Vec<&str> = tag.split('/').collect();
    let tag_owned = || tag.to_owned();
    if segments.len() < 2 {
        return Err(NameError::TagSegments { tag: tag_owned() });
    }
    if segments.iter().any(|s| {
        s.is_empty()
            || !s
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
    }) {
        return Err(NameError::TagChars { tag: tag_owned() });
    }
    if !TAG_ROOTS.contains(&segments[0]) {
        return Err(NameError::TagRoot { tag: tag_owned() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(tags: &[&str]) -> GuidanceEntry {
        GuidanceEntry {
            id: "x".into(),
            tags: tags.iter().map(|s| s.to_string()).collect(),
            stages: vec![Stage::Tactics],
            strategies: vec![],
            text: "a b c d e f".into(),
            source: "test".into(),
        }
    }

    #[test]
    fn tag_prefix_matches_at_segment_boundaries_only() {
        let e = entry(&["tactics/water/shoreline"]);
        assert!(e.has_tag_prefix("tactics"));
        assert!(e.has_tag_prefix("tactics/water"));
        assert!(e.has_tag_prefix("tactics/water/"));
        assert!(e.has_tag_prefix("tactics/water/shoreline"));
        assert!(!e.has_tag_prefix("tactics/wat"));
        assert!(!e.has_tag_prefix("behavior"));
    }

    #[test]
    fn tag_rules() {
        assert!(check_tag("tactics/water").is_ok());
        assert!(check_tag("tactics").is_err());
        assert!(check_tag("Tactics/water").is_err());
        assert!(check_tag("tactics//water").is_err());
        assert!(check_tag("weather/rain").is_err());
        assert_eq!(
            check_tag("weather/rain").unwrap_err().to_string(),
            format!(
                "tag `weather/rain`: root must be one of {}",
                TAG_ROOTS.join(", ")
            )
        );
        assert_eq!(
            check_id("a b").unwrap_err().to_string(),
            "`a b` contains ` `; ids use a-z, 0-9, `_`, `.`, `-`"
        );
        assert_eq!(check_id("").unwrap_err().to_string(), "must not be empty");
    }
}
