//! [`FieldError`]: a bad configuration value, naming the field. The cores' config
//! validators return it (`AutopilotConfig::validate`, `FlightConfig::validate`, …) and
//! `config::OnboardConfig::validate` turns it into `ConfigError::Field` (issue 15). A leaf:
//! it imports nothing from the crate, so every core can use it without an import cycle.

/// A configuration value that does not make sense: the field as the file names it (e.g.
/// `gcs.link_loss.hold_s`) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config field `{field}`: {reason}")]
pub struct FieldError {
    pub field: String,
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
