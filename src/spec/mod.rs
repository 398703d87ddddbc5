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

/// Read and parse one TOML file.
pub(crate) fn read_toml(path: &Path) -> Result<(Arc<SourceFile>, Table)> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Read { path: path.to_path_buf(), source })?;
    parse_file(path, text).map_err(Error::Spec)
}
