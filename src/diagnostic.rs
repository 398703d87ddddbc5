//! Source files and locations, and diagnostics rendered with file:line:col
//! and the offending line, in the manner of rustc. Below both `spec` (which
//! makes diagnostics) and `error` (which carries them), so neither needs the other's
//! internals.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A declaration file's text, kept so errors can quote it.
#[derive(Debug)]
pub struct SourceFile {
    /// The path as the user named it (or as derived from a suite's `base`).
    pub path: PathBuf,
    pub text: String,
}

/// Where something was written: a byte range in one file.
#[derive(Debug, Clone)]
pub struct Loc {
    pub file: Arc<SourceFile>,
    pub span: Range<usize>,
}

impl Loc {
    /// 1-based line and column of the start.
    pub fn line_col(&self) -> (usize, usize) {
        let text = &self.file.text;
        let start = self.span.start.min(text.len());
        let before = &text[..start];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let col = text[line_start..start].chars().count() + 1;
        (line, col)
    }

    pub fn path(&self) -> &Path {
        &self.file.path
    }

    /// `file:line:col`.
    pub fn short(&self) -> String {
        let (l, c) = self.line_col();
        format!("{}:{l}:{c}", self.file.path.display())
    }
}

/// One problem in a declaration, with where it is and what would fix it.
#[derive(Debug, Clone)]
pub struct Diagnostic {
    pub message: String,
    pub loc: Option<Loc>,
    pub help: Option<String>,
    /// The message as shown to people (location, quoted line, help).
    pub rendered: String,
}

impl Diagnostic {
    pub fn new(message: impl Into<String>, loc: Option<&Loc>, help: Option<String>) -> Self {
        let message = message.into();
        let rendered = render(&message, loc, help.as_deref());
        Diagnostic { message, loc: loc.cloned(), help, rendered }
    }
    pub fn at(loc: &Loc, message: impl Into<String>) -> Self {
        Self::new(message, Some(loc), None)
    }
    pub fn at_with_help(loc: &Loc, message: impl Into<String>, help: impl Into<String>) -> Self {
        Self::new(message, Some(loc), Some(help.into()))
    }
}

/// Quoted source and messages are cut to about this many characters: a
/// value of megabytes must not be printed (three times) to say it is wrong.
const QUOTE_CHARS: usize = 120;

/// `text` cut to `max` characters, saying how long it was.
fn clip(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((i, _)) => format!("{}… ({} characters)", &text[..i], text.chars().count()),
        None => text.to_string(),
    }
}

fn render(message: &str, loc: Option<&Loc>, help: Option<&str>) -> String {
    let mut s = format!("error: {}", clip(message, 8 * QUOTE_CHARS));
    if let Some(loc) = loc {
        let (line, col) = loc.line_col();
        let text = &loc.file.text;
        let line_text = text.lines().nth(line - 1).unwrap_or("");
        let width = line.to_string().len();
        let span_len = text
            .get(loc.span.start.min(text.len())..loc.span.end.min(text.len()))
            .and_then(|t| t.lines().next())
            .map_or(1, |l| l.chars().count().max(1));
        let pad = " ".repeat(width);
        // A long line is shown from a little before the caret.
        let skip = col.saturating_sub(QUOTE_CHARS / 3 + 1);
        let shown: String = line_text.chars().skip(skip).take(QUOTE_CHARS).collect();
        let (lead, tail) = (
            if skip > 0 { "…" } else { "" },
            if line_text.chars().count() > skip + QUOTE_CHARS { "…" } else { "" },
        );
        let caret_len = span_len.min(QUOTE_CHARS - (col - 1 - skip)).max(1);
        s.push_str(&format!("\n{pad}--> {}:{line}:{col}", loc.file.path.display()));
        s.push_str(&format!(
            "\n{pad} |\n{line} | {lead}{shown}{tail}\n{pad} | {}{}",
            " ".repeat(col - 1 - skip + lead.chars().count()),
            "^".repeat(caret_len)
        ));
    }
    if let Some(help) = help {
        s.push_str(&format!("\n  = help: {help}"));
    }
    s
}
