//! Reading data files: one TOML array of tables per file, each table one entry, each entry
//! deserialised on its own so that an error names the file, the entry, its line and the field.

use std::collections::BTreeMap;

use serde::de::DeserializeOwned;
use toml::Spanned;

use crate::error::KbError;

/// One data file: its path relative to the knowledge-base root (e.g. `guidance/tactics.toml`)
/// and its text.
#[derive(Debug, Clone)]
pub(crate) struct SourceFile {
    pub path: String,
    pub text: String,
}

/// An entry as read: the value and the file it came from.
#[derive(Debug, Clone)]
pub(crate) struct Located<T> {
    pub value: T,
    pub file: String,
}

/// Parses `file` as `[[key]]` tables and deserialises each into `T`.
pub(crate) fn parse_entries<T: DeserializeOwned>(
    file: &str,
    text: &str,
    key: &str,
) -> Result<Vec<Located<T>>, KbError> {
    let doc: BTreeMap<String, Vec<Spanned<toml::Table>>> =
        toml::from_str(text).map_err(|e| KbError::Syntax {
            file: file.to_owned(),
            message: format!("expected `[[{key}]]` tables: {}", e.to_string().trim_end()),
        })?;
    if let Some(other) = doc.keys().find(|k| k.as_str() != key) {
        return Err(KbError::Syntax {
            file: file.to_owned(),
            message: format!(
                "unexpected top-level key `{other}` (only `[[{key}]]` tables belong here)"
            ),
        });
    }
    let mut out = Vec::new();
    for (index, spanned) in doc.into_values().flatten().enumerate() {
        let line = line_of(text, spanned.span().start);
        let table = spanned.into_inner();
        let entry = match table.get("id").and_then(|v| v.as_str()) {
            Some(id) => id.to_owned(),
            None => format!("#{} ({key})", index + 1),
        };
        let value: T =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
                let field = e.path().to_string();
                KbError::Field {
                    file: file.to_owned(),
                    entry,
                    line,
                    field: if field == "." {
                        "(entry)".to_owned()
                    } else {
                        field
                    },
                    message: e.into_inner().to_string().trim_end().replace('\n', " "),
                }
            })?;
        out.push(Located {
            value,
            file: file.to_owned(),
        });
    }
    Ok(out)
}

fn line_of(text: &str, byte: usize) -> usize {
    text.get(..byte).map_or(0, |s| s.matches('\n').count()) + 1
}
