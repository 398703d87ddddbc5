//! The one error type of the `don` library, with exit codes and suggestions.
//!
//! Exit codes: 0 success; 1 a stage failed (its log says why); 2 bad input
//! (a declaration, a command line, a missing file): nothing was written;
//! 3 the cache is damaged or unusable; 130 interrupted.

use crate::spec::Diagnostic;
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
    #[error("stage `{stage}` failed: {reason}")]
    StageFailed { stage: String, reason: String, log: Option<PathBuf> },
    #[error("{} stage(s) failed: {}", .0.len(), .0.join(", "))]
    StagesFailed(Vec<String>),
    #[error("interrupted; finished stages are kept")]
    Interrupted,
    #[error("cache at {}: {message}", path.display())]
    Cache { path: PathBuf, message: String },
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0:#}")]
    Other(#[from] anyhow::Error),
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
    s.push_str(&format!("\n{n} error{} in the declaration; nothing was run or written", if n == 1 { "" } else { "s" }));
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
            Error::Spec(_) | Error::Usage { .. } | Error::Read { .. } => 2,
            Error::StageFailed { .. } | Error::StagesFailed(_) | Error::Other(_) | Error::Io(_) => 1,
            Error::Cache { .. } => 3,
            Error::Interrupted => 130,
        }
    }

    /// A hint printed after the message, when there is one.
    pub fn help(&self) -> Option<String> {
        match self {
            Error::Usage { help, .. } => help.clone(),
            Error::StageFailed { log: Some(log), .. } => Some(format!("the whole log is at {}", log.display())),
            Error::Cache { .. } => Some("`don cache verify` lists damaged artifacts; deleting `index/` in the cache rebuilds the index from the store".into()),
            _ => None,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// The closest candidate by edit distance, if it is close enough to be a
/// plausible typo ("did you mean `learning_rate`?").
pub fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        let d = edit_distance(word, c);
        if best.is_none_or(|(bd, _)| d < bd) {
            best = Some((d, c));
        }
    }
    let (d, c) = best?;
    let limit = (word.chars().count().max(c.chars().count()) / 3).max(1);
    (d <= limit || c.starts_with(word) || word.starts_with(c)).then_some(c)
}

/// Edit distance over chars, counting an adjacent swap as one edit
/// (optimal string alignment), since swaps are the commonest typo.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut d = vec![vec![0usize; b.len() + 1]; a.len() + 1];
    for (i, row) in d.iter_mut().enumerate() {
        row[0] = i;
    }
    for j in 0..=b.len() {
        d[0][j] = j;
    }
    for i in 1..=a.len() {
        for j in 1..=b.len() {
            let cost = usize::from(a[i - 1] != b[j - 1]);
            d[i][j] = (d[i - 1][j] + 1).min(d[i][j - 1] + 1).min(d[i - 1][j - 1] + cost);
            if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                d[i][j] = d[i][j].min(d[i - 2][j - 2] + 1);
            }
        }
    }
    d[a.len()][b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn edit_distance_by_hand() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
        assert_eq!(edit_distance("lr", "lr"), 0);
        assert_eq!(edit_distance("setps", "steps"), 1);
    }
    #[test]
    fn closest_finds_typos_only() {
        let c = ["learning_rate", "steps", "descriptor_dim"];
        assert_eq!(closest("learning_rat", c), Some("learning_rate"));
        assert_eq!(closest("setps", c), Some("steps"));
        assert_eq!(closest("banana", c), None);
    }
}
