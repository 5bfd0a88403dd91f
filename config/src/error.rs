//! Why a configuration was refused: the key, the value and what is allowed.

/// One key that failed validation.
#[derive(Clone, Debug, PartialEq)]
pub struct Invalid {
    pub key: String,
    pub value: String,
    pub allowed: String,
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` = {}: {}", self.key, self.value, self.allowed)
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read, or is larger than a configuration is read up to.
    #[error(transparent)]
    Read(#[from] afsmc_common::bounded::BoundedReadError),
    /// The text is not TOML, or a key is unknown or has the wrong type.
    #[error("{origin}: {key_hint}{message}")]
    Parse {
        origin: String,
        key_hint: String,
        message: String,
    },
    /// No profile of that name is built in.
    #[error("unknown profile {name:?}; the built-in profiles are: {available}")]
    UnknownProfile { name: String, available: String },
    /// Values out of range or inconsistent.
    #[error("invalid configuration:\n{}", .0.iter().map(|i| format!("  - {i}")).collect::<Vec<_>>().join("\n"))]
    Invalid(Vec<Invalid>),
}
