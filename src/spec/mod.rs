//! Declarations: TOML pipelines and suites, read into typed, validated
//! structures. Everything is checked before anything runs, and every problem
//! names its file:line:col, the key, and a fix where one is known.

mod pipeline;
mod suite;
mod value;

pub use crate::diagnostic::{Diagnostic, Loc, SourceFile};
pub use pipeline::{Pipeline, StageDecl, load_pipeline, pipeline_from_table};
pub use suite::{Suite, Variant, load_suite};
pub use value::{Entry, Node, Table, Value, parse_file};

use crate::error::{Error, Result};
use crate::kind::Registry;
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
pub(crate) const NAME_RULE: &str =
    "must start with a letter or digit and use only letters, digits, `-`, `_` and `.` (at most 64)";

/// A declaration file as loaded: one pipeline, or a suite of variants.
pub enum Declaration {
    Pipeline(Pipeline),
    Suite(Suite),
}

impl Declaration {
    /// Its pipeline, or every variant's.
    pub fn pipelines(self) -> Vec<Pipeline> {
        match self {
            Declaration::Pipeline(p) => vec![p],
            Declaration::Suite(s) => s.variants.into_iter().map(|v| v.pipeline).collect(),
        }
    }
}

/// A pipeline file, or a suite file ([`is_suite`]), validated.
pub fn load(file: &Path, registry: &Registry) -> Result<Declaration> {
    if !file.exists() {
        return Err(Error::usage(format!("{} does not exist", file.display())));
    }
    if is_suite(&read_declaration(file)?) {
        Ok(Declaration::Suite(load_suite(file, registry)?))
    } else {
        Ok(Declaration::Pipeline(load_pipeline(file, registry)?))
    }
}

/// A suite file has a top-level `suite` table (decided by the parsed
/// tables, so a `[suite]` line inside a string is not one). Text that does
/// not parse goes to the pipeline loader, which says where it breaks.
pub fn is_suite(text: &str) -> bool {
    toml::de::DeTable::parse(text).is_ok_and(|t| t.get_ref().contains_key("suite"))
}

/// Declarations are small; a bigger file is not one (and quoting from it,
/// or parsing a 10 MB string, only wastes the user's time).
pub const MAX_DECLARATION_BYTES: u64 = 1 << 20;

/// The text of a declaration file: a regular file of at most
/// [`MAX_DECLARATION_BYTES`] of UTF-8 (else an error at the first bad byte).
pub fn read_declaration(path: &Path) -> Result<String> {
    let read_err = |source| Error::Read { path: path.to_path_buf(), source };
    let meta = std::fs::metadata(path).map_err(read_err)?;
    if !meta.is_file() {
        return Err(Error::usage_with_help(
            format!("{} is not a regular file", path.display()),
            "a declaration is a TOML text file",
        ));
    }
    if meta.len() > MAX_DECLARATION_BYTES {
        return Err(Error::usage_with_help(
            format!(
                "{} is {:.1} MB; a declaration is at most {} MB",
                path.display(),
                meta.len() as f64 / 1e6,
                MAX_DECLARATION_BYTES >> 20
            ),
            "declarations are TOML text of a few kB; is this the file you meant?",
        ));
    }
    let bytes = std::fs::read(path).map_err(read_err)?;
    String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let text = String::from_utf8_lossy(e.as_bytes()).into_owned();
        // The lossy text has the same bytes up to `at`, so the span is right.
        let loc =
            Loc { file: Arc::new(SourceFile { path: path.to_path_buf(), text }), span: at..at + 1 };
        let byte = e.as_bytes()[at];
        Error::Spec(vec![Diagnostic::at_with_help(
            &loc,
            format!("not UTF-8 text: byte {byte:#04x}"),
            "a declaration is a TOML text file (UTF-8); is this a binary file?",
        )])
    })
}

/// Read and parse one TOML file.
pub(crate) fn read_toml(path: &Path) -> Result<(Arc<SourceFile>, Table)> {
    let text = read_declaration(path)?;
    parse_file(path, text).map_err(Error::Spec)
}
