//! The words a pipeline declares, as types: comparison types, objects and
//! their classes, backbones, devices, evaluation modes and training presets.
//!
//! `don` validates declarations and may not link libtorch or MuJoCo, while
//! the libraries that act on these words do; this crate is the one place
//! both read them from, so no list of names is spelled twice.
//!
//! Every word type is a [`Word`]: a fieldless enum whose serialised form is
//! its snake_case (or declared) name, whose parse error names the word, the
//! closest name ("did you mean") and all names, and whose order is the order
//! of its names, so a `BTreeMap` keyed by a word serialises exactly as one
//! keyed by the name strings. Matches over a word are exhaustive (no `_`),
//! so a new variant is one line here and the compiler names every place
//! that must say what it means.

mod words;

pub use words::{
    Backbone, Comparison, Device, EvalMode, GraspMethod, Keypoint, LogLayout, MatchFusion,
    NonMatchCombine, NonMatchRegion, Object, ObjectClass, PoseFormat, Precision, Preset,
    PresetSettings, SecondLook, Variation, VariationSplit,
};

use std::fmt;

/// A closed set of declared names (implemented by `words!`).
pub trait Word: Copy + Eq + 'static {
    /// What one of these is called in messages ("comparison type").
    const WHAT: &'static str;
    /// And several ("comparison types").
    const PLURAL: &'static str;
    /// Every value, in the order the docs list them.
    const ALL: &'static [Self];
    /// The declared name.
    fn name(self) -> &'static str;
    /// The value named `name`; the error says what the names are.
    fn parse(name: &str) -> Result<Self, UnknownWord> {
        Self::ALL.iter().copied().find(|w| w.name() == name).ok_or_else(|| {
            UnknownWord::new(Self::WHAT, Self::PLURAL, name, Self::ALL.iter().map(|w| w.name()))
        })
    }
    /// All names, comma-separated (for docs and messages).
    fn names() -> String {
        Self::ALL.iter().map(|w| w.name()).collect::<Vec<_>>().join(", ")
    }
}

/// A name that is none of a word type's names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownWord {
    pub what: &'static str,
    pub plural: &'static str,
    pub given: String,
    pub closest: Option<&'static str>,
    pub names: Vec<&'static str>,
}

impl UnknownWord {
    fn new(
        what: &'static str,
        plural: &'static str,
        given: &str,
        names: impl Iterator<Item = &'static str> + Clone,
    ) -> Self {
        UnknownWord {
            what,
            plural,
            given: given.to_string(),
            closest: closest(given, names.clone()),
            names: names.collect(),
        }
    }
}

impl fmt::Display for UnknownWord {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown {} `{}`", self.what, self.given)?;
        if let Some(c) = self.closest {
            write!(f, " (did you mean `{c}`?)")?;
        }
        write!(f, "; the {} are: {}", self.plural, self.names.join(", "))
    }
}

impl std::error::Error for UnknownWord {}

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
