//! The configuration's one error type: every problem names its key or file.

use std::path::PathBuf;

/// A configuration problem, always naming the key or file involved.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("reading config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("config {origin} is not valid TOML: {message}")]
    Syntax {
        /// File name or `--set`.
        origin: String,
        /// Parser message.
        message: String,
    },
    /// A key that does not exist.
    #[error("unknown config key `{key}` ({origin}); known keys in [{table}]: {known}")]
    UnknownKey {
        /// Dotted key.
        key: String,
        /// File or `--set`.
        origin: String,
        /// Table of the key.
        table: String,
        /// Keys that table accepts.
        known: String,
    },
    /// A value of the wrong type.
    #[error("config key `{key}` ({origin}): {message}")]
    Type {
        /// Dotted key.
        key: String,
        /// File or `--set`.
        origin: String,
        /// What was expected.
        message: String,
    },
    /// A value outside its range.
    #[error("config key `{key}` = {value} ({origin}): {message}")]
    Range {
        /// Dotted key.
        key: String,
        /// The value given.
        value: String,
        /// File or `--set` that gave it (filled in by [`Config::load`]).
        origin: String,
        /// The valid range.
        message: String,
    },
    /// Keys each valid on its own that do not go together.
    #[error("config ({origin}): {message}")]
    Combination {
        /// The files and `--set`s that gave values.
        origin: String,
        /// What does not fit.
        message: String,
    },
    /// A `--set` argument without `=`.
    #[error("--set expects key=value, got `{arg}`")]
    SetSyntax {
        /// The argument.
        arg: String,
    },
}
