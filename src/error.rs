//! The crate's error type: every user mistake becomes one of these, with a one-line message
//! that names the field or path and the expected form.

use std::path::PathBuf;

/// Everything that can go wrong in a run, as the user sees it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A config value is missing, mistyped, unknown or out of range.
    #[error("{file}: {field}: {message}")]
    Config {
        /// The config file (or `<cli>` for a command-line option).
        file: String,
        /// The dotted path of the field, e.g. `gridworld.q_lambda.lambda`.
        field: String,
        /// What is wrong and what is expected.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path involved.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A directory or file is not what the command expects (e.g. not a run directory).
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The path involved.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A run diverged or hit an internal inconsistency.
    #[error("{0}")]
    Run(String),
    /// An environment could not be made or driven: an unknown id, an action of the wrong shape,
    /// or MuJoCo not set up (the message names the fix).
    #[error("{0}")]
    Env(String),
    /// The run stopped on SIGINT or SIGTERM after checkpointing every running unit
    /// ([`crate::run::interrupt`]).
    #[error(
        "stopped by {}: every running unit wrote a checkpoint; `cascade resume {}` continues",
        crate::run::interrupt::name(*signal),
        root.display()
    )]
    Interrupted {
        /// The signal's number.
        signal: i32,
        /// The run directory.
        root: PathBuf,
    },
}

/// `Result` with [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error at `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// A config error for `field` in `file`.
    pub fn config(
        file: impl Into<String>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Config {
            file: file.into(),
            field: field.into(),
            message: message.into(),
        }
    }
}
