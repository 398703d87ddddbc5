//! One error for every malformed input: the file, the line when there is
//! one, what is wrong and what would fix it.

use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
pub struct ImportError {
    pub file: PathBuf,
    /// 1-based; none for a whole-file problem (a missing file, an image's size).
    pub line: Option<usize>,
    pub what: String,
    pub fix: Option<String>,
}

impl ImportError {
    pub fn file(file: &Path, what: impl Into<String>) -> Self {
        ImportError { file: file.to_path_buf(), line: None, what: what.into(), fix: None }
    }
    pub fn at(file: &Path, line: usize, what: impl Into<String>) -> Self {
        ImportError { file: file.to_path_buf(), line: Some(line), what: what.into(), fix: None }
    }
    pub fn fix(mut self, fix: impl Into<String>) -> Self {
        self.fix = Some(fix.into());
        self
    }
}

impl std::fmt::Display for ImportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{l}: {}", self.file.display(), self.what)?,
            None => write!(f, "{}: {}", self.file.display(), self.what)?,
        }
        match &self.fix {
            Some(h) => write!(f, "\n  = help: {h}"),
            None => Ok(()),
        }
    }
}

impl std::error::Error for ImportError {}

pub type Result<T> = std::result::Result<T, ImportError>;
