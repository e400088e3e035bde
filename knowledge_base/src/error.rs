//! Load and render errors. Every load error names the file, and where it can, the entry and
//! the field (DESIGN.md principle 5).

use std::path::PathBuf;

/// Why the knowledge base could not be loaded, or a prompt could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum KbError {
    /// A file or directory could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML (or has the wrong top-level shape).
    #[error("{file}: {message}")]
    Syntax { file: String, message: String },
    /// An entry does not match its schema: missing field, wrong type, unknown variant.
    #[error("{file}: entry `{entry}` (line {line}): field `{field}`: {message}")]
    Field {
        file: String,
        entry: String,
        line: usize,
        field: String,
        message: String,
    },
    /// An entry parsed but breaks a rule the validator checks (range, format, reference).
    #[error("{file}: entry `{entry}`: field `{field}`: {message}")]
    Invalid {
        file: String,
        entry: String,
        field: String,
        message: String,
    },
    /// Two entries of one kind share an id.
    #[error("{file}: entry `{id}`: duplicate {kind} id (first defined in {first_file})")]
    Duplicate {
        kind: &'static str,
        id: String,
        file: String,
        first_file: String,
    },
    /// A required file or data set is missing.
    #[error("{file}: {message}")]
    Missing { file: String, message: String },
    /// A prompt could not be rendered (unknown stage prompt, unfilled placeholder).
    #[error("prompt `{prompt}`: {message}")]
    Render { prompt: String, message: String },
}

impl KbError {
    pub(crate) fn invalid(
        file: &str,
        entry: &str,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        KbError::Invalid {
            file: file.to_owned(),
            entry: entry.to_owned(),
            field: field.into(),
            message: message.into(),
        }
    }
}
