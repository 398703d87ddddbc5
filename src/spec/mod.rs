//! Declarations: TOML pipelines and suites, read into typed, validated
//! structures. Everything is checked before anything runs, and every problem
//! names its file:line:col, the key, and a fix where one is known.

mod pipeline;
mod suite;
mod value;

pub use pipeline::{Pipeline, StageDecl, load_pipeline, pipeline_from_table};
pub use crate::diagnostic::{Diagnostic, Loc, SourceFile};
pub use suite::{Suite, Variant, load_suite};
pub use value::{Entry, Node, Table, Value, parse_file};

use crate::error::{Error, Result};
use std::path::Path;
use std::sync::Arc;

/// Longest name of a pipeline, stage, suite or variant.
const MAX_NAME: usize = 64;

/// Whether `s` is a plain name: it becomes a folder (`results/SUITE/`) and a
/// key of the index, so it is a letter or digit followed by letters, digits,
/// `-`, `_` or `.` (no `/`, no `..`, nothing hidden).
pub(crate) fn valid_name(s: &str) -> bool {
    s.len() <= MAX_NAME
        && s.chars().next().is_some_and(|c| c.is_ascii_alphanumeric())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

/// The rule of [`valid_name`] in words, after "`NAME` ".
pub(crate) const NAME_RULE: &str = "must start with a letter or digit and use only letters, digits, `-`, `_` and `.` (at most 64)";

/// Read and parse one TOML file.
pub(crate) fn read_toml(path: &Path) -> Result<(Arc<SourceFile>, Table)> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    parse_file(path, text).map_err(Error::Spec)
}
