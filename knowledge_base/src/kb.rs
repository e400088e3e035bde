//! The loaded, validated knowledge base.

use std::collections::HashMap;
use std::path::Path;

use crate::clue::{ClueTemplate, Scenario};
use crate::error::KbError;
use crate::guidance::GuidanceEntry;
use crate::profile::Profile;
use crate::prompts::Prompts;
use crate::source::{Located, SourceFile, parse_entries};
use crate::taxonomy::{ColourFamily, ItemCategory, LocationWords, OwnerWords, Taxonomy};

pub use crate::data_dirs::DATA_DIRS;

/// Profiles, guidance, clue library, scenarios and prompts, validated.
#[derive(Debug, Clone)]
pub struct KnowledgeBase {
    profiles: Vec<Profile>,
    guidance: Vec<GuidanceEntry>,
    clues: Vec<ClueTemplate>,
    scenarios: Vec<Scenario>,
    prompts: Prompts,
    taxonomy: Taxonomy,
    entry_files: HashMap<String, String>,
}

impl KnowledgeBase {
    /// Loads and validates the knowledge base under `dir` (the folder that holds
    /// `profiles/`, `guidance/`, `clues/`, `scenarios/` and `prompts/`).
    pub fn load(dir: impl AsRef<Path>) -> Result<KnowledgeBase, KbError> {
        let dir = dir.as_ref();
        let mut files = Vec::new();
        for sub in DATA_DIRS {
            let path = dir.join(sub);
            let read = std::fs::read_dir(&path).map_err(|source| KbError::Io {
                path: path.clone(),
                source,
            })?;
            let mut names = Vec::new();
            for e in read {
                let e = e.map_err(|source| KbError::Io {
                    path: path.clone(),
                    source,
                })?;
                let name = e.file_name().to_string_lossy().into_owned();
                let is_file = e.file_type().is_ok_and(|t| t.is_file());
                if is_file && is_data_file(sub, &name) {
                    names.push(name);
                }
            }
            names.sort();
            for name in names {
                let p = path.join(&name);
                let text = std::fs::read_to_string(&p).map_err(|source| KbError::Io {
                    path: p.clone(),
                    source,
                })?;
                files.push(SourceFile {
                    path: format!("{sub}/{name}"),
                    text,
                });
            }
        }
        Self::from_sources(files)
    }

    /// The default knowledge base, compiled into the binary (the files under
    /// `knowledge_base/` at build time), so binaries work from any directory.
    pub fn embedded() -> Result<KnowledgeBase, KbError> {
        let files = crate::embedded::FILES
            .iter()
            .map(|(path, text)| SourceFile {
                path: (*path).to_owned(),
                text: (*text).to_owned(),
            })
            .collect();
        Self::from_sources(files)
    }

    pub(crate) fn from_sources(files: Vec<SourceFile>) -> Result<KnowledgeBase, KbError> {
        let mut profiles: Vec<Located<Profile>> = Vec::new();
        let mut guidance: Vec<Located<GuidanceEntry>> = Vec::new();
        let mut clues: Vec<Located<ClueTemplate>> = Vec::new();
        let mut scenarios: Vec<Located<Scenario>> = Vec::new();
        let mut prompts = Prompts::default();
        let mut categories: Vec<Located<ItemCategory>> = Vec::new();
        let mut colours: Vec<Located<ColourFamily>> = Vec::new();
        let mut locations: Vec<Located<LocationWords>> = Vec::new();
        let mut owners: Vec<Located<OwnerWords>> = Vec::new();
        for f in &files {
            let (dir, name) = f.path.split_once('/').unwrap_or(("", f.path.as_str()));
            match dir {
                "profiles" => profiles.extend(parse_entries(&f.path, &f.text, "profile")?),
                "guidance" => guidance.extend(parse_entries(&f.path, &f.text, "entry")?),
                "clues" => clues.extend(parse_entries(&f.path, &f.text, "clue")?),
                "scenarios" => scenarios.extend(parse_entries(&f.path, &f.text, "scenario")?),
                "prompts" => {
                    let stem = name.strip_suffix(".txt").unwrap_or(name);
                    prompts.insert(&f.path, stem, &f.text)?;
                }
                "taxonomy" => match name {
                    "items.toml" => categories.extend(parse_entries(&f.path, &f.text, "category")?),
                    "colours.toml" => colours.extend(parse_entries(&f.path, &f.text, "family")?),
                    "locations.toml" => {
                        locations.extend(parse_entries(&f.path, &f.text, "location")?)
                    }
                    "owners.toml" => owners.extend(parse_entries(&f.path, &f.text, "owner")?),
                    _ => {
                        return Err(KbError::Missing {
                            file: f.path.clone(),
                            message: "taxonomy/ holds items.toml, colours.toml, locations.toml and owners.toml"
                                .into(),
                        });
                    }
                },
                _ => {
                    return Err(KbError::Missing {
                        file: f.path.clone(),
                        message: format!(
                            "not in a knowledge-base data folder ({})",
                            DATA_DIRS.join(", ")
                        ),
                    });
                }
            }
        }

        let mut entry_files = HashMap::new();
        unique("profile", profiles.iter().map(|p| (&p.value.id, &p.file)))?;
        for p in &profiles {
            p.value.validate(&p.file)?;
        }
        unique("guidance", guidance.iter().map(|g| (&g.value.id, &g.file)))?;
        for g in &guidance {
            g.value.validate(&g.file)?;
            entry_files.insert(g.value.id.clone(), g.file.clone());
        }
        unique("clue", clues.iter().map(|c| (&c.value.id, &c.file)))?;
        for c in &clues {
            c.value.validate(&c.file)?;
        }
        unique("scenario", scenarios.iter().map(|s| (&s.value.id, &s.file)))?;
        for s in &scenarios {
            s.value.validate(
                &s.file,
                |id| clues.iter().any(|c| c.value.id == id),
                |id| profiles.iter().any(|p| p.value.id == id),
            )?;
        }
        prompts.validate()?;
        unique(
            "category",
            categories.iter().map(|c| (&c.value.id, &c.file)),
        )?;
        unique(
            "colour family",
            colours.iter().map(|c| (&c.value.id, &c.file)),
        )?;
        let taxonomy = Taxonomy::from_located(categories, colours, locations, owners)?;

        Ok(KnowledgeBase {
            profiles: profiles.into_iter().map(|l| l.value).collect(),
            guidance: guidance.into_iter().map(|l| l.value).collect(),
            clues: clues.into_iter().map(|l| l.value).collect(),
            scenarios: scenarios.into_iter().map(|l| l.value).collect(),
            prompts,
            taxonomy,
            entry_files,
        })
    }

    pub fn profiles(&self) -> &[Profile] {
        &self.profiles
    }

    /// The profile with this id (`Subject::profile`).
    pub fn profile(&self, id: &str) -> Option<&Profile> {
        self.profiles.iter().find(|p| p.id == id)
    }

    pub fn guidance(&self) -> &[GuidanceEntry] {
        &self.guidance
    }

    /// The guidance entry with this id (what [`crate::Hit::entry_id`] names).
    pub fn entry(&self, id: &str) -> Option<&GuidanceEntry> {
        self.guidance.iter().find(|g| g.id == id)
    }

    /// The file a guidance entry was read from, e.g. `guidance/tactics.toml`.
    pub fn entry_file(&self, id: &str) -> Option<&str> {
        self.entry_files.get(id).map(String::as_str)
    }

    pub fn clues(&self) -> &[ClueTemplate] {
        &self.clues
    }

    pub fn clue(&self, id: &str) -> Option<&ClueTemplate> {
        self.clues.iter().find(|c| c.id == id)
    }

    pub fn scenarios(&self) -> &[Scenario] {
        &self.scenarios
    }

    pub fn scenario(&self, id: &str) -> Option<&Scenario> {
        self.scenarios.iter().find(|s| s.id == id)
    }

    pub fn prompts(&self) -> &Prompts {
        &self.prompts
    }

    /// Item categories, colour families and location words (`taxonomy/`).
    pub fn taxonomy(&self) -> &Taxonomy {
        &self.taxonomy
    }
}

pub(crate) fn is_data_file(dir: &str, name: &str) -> bool {
    if dir == "prompts" {
        name.ends_with(".txt")
    } else {
        name.ends_with(".toml")
    }
}

fn unique<'a>(
    kind: &'static str,
    items: impl Iterator<Item = (&'a String, &'a String)>,
) -> Result<(), KbError> {
    let mut seen: HashMap<&str, &str> = HashMap::new();
    for (id, file) in items {
        if let Some(first) = seen.insert(id, file) {
            return Err(KbError::Duplicate {
                kind,
                id: id.clone(),
                file: file.clone(),
                first_file: first.to_owned(),
            });
        }
    }
    Ok(())
}
