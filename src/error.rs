//! The one error type of the `don` library, with exit codes and suggestions.
//!
//! Exit codes: 0 success; 1 a stage failed (its log says why); 2 bad input
//! (a declaration, a command line, a missing file): nothing was written;
//! 3 the cache is damaged or unusable; 130 interrupted.

use crate::diagnostic::Diagnostic;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A declaration failed validation. Every problem found is listed.
    #[error("{}", render_diagnostics(.0))]
    Spec(Vec<Diagnostic>),
    /// The command line asked for something that does not exist.
    #[error("{message}")]
    Usage { message: String, help: Option<String> },
    #[error("cannot read {}: {source}", path.display())]
    Read { path: PathBuf, source: std::io::Error },
    /// `bad_input`: the stage refused its input (its worker exited with
    /// `kind::BAD_INPUT_EXIT`): exit 2, since what must change is the data or the declaration.
    #[error("stage `{stage}` failed: {reason}")]
    StageFailed { stage: String, reason: String, log: Option<PathBuf>, bad_input: bool },
    /// The second field: every one of them refused its input.
    #[error("{} stage(s) failed: {}", .0.len(), .0.join(", "))]
    StagesFailed(Vec<String>, bool),
    /// A recomputation of a published key gave other content; the published artifact is kept.
    #[error("recomputed to other content than its published artifact {} (digest {} now, {} published); the published artifact is kept and {kept}", short(.key), short(.rebuilt), short(.published))]
    NotReproducible { key: String, published: String, rebuilt: String, kept: String },
    #[error("interrupted; finished stages are kept")]
    Interrupted,
    #[error("cache at {}: {message}", path.display())]
    Cache { path: PathBuf, message: String },
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0:#}")]
    Other(#[from] anyhow::Error),
}

/// A key or digest as messages show it: its first 12 hex digits.
pub fn short(hex: &str) -> &str {
    &hex[..hex.len().min(12)]
}

fn render_diagnostics(d: &[Diagnostic]) -> String {
    let mut s = String::new();
    for (i, diag) in d.iter().enumerate() {
        if i > 0 {
            s.push('\n');
        }
        s.push_str(&diag.rendered);
    }
    let n = d.len();
    s.push_str(&format!(
        "\n{n} error{} in the declaration; nothing was run or written",
        if n == 1 { "" } else { "s" }
    ));
    s
}

impl Error {
    pub fn usage(message: impl Into<String>) -> Self {
        Error::Usage { message: message.into(), help: None }
    }
    pub fn usage_with_help(message: impl Into<String>, help: impl Into<String>) -> Self {
        Error::Usage { message: message.into(), help: Some(help.into()) }
    }
    pub fn cache(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::Cache { path: path.into(), message: message.into() }
    }

    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Spec(_)
            | Error::Usage { .. }
            | Error::Read { .. }
            | Error::StageFailed { bad_input: true, .. }
            | Error::StagesFailed(_, true) => 2,
            Error::StageFailed { .. }
            | Error::StagesFailed(..)
            | Error::NotReproducible { .. }
            | Error::Other(_)
            | Error::Io(_) => 1,
            Error::Cache { .. } => 3,
            Error::Interrupted => 130,
        }
    }

    /// A hint printed after the message, when there is one.
    pub fn help(&self) -> Option<String> {
        match self {
            Error::Usage { help, .. } => help.clone(),
            Error::StageFailed { log: Some(log), .. } => Some(format!("the whole log is at {}", log.display())),
            Error::NotReproducible { .. } => Some("the stage is not a function of its params and inputs, or its code changed without a new kind version (which gives new keys)".into()),
            Error::Cache { .. } => Some("`don cache verify` lists damaged artifacts; `don cache rebuild-index` makes a new index from the store".into()),
            _ => None,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// "Did you mean": shared with the vocabulary's own parse errors.
pub use don_vocab::{closest, edit_distance};
