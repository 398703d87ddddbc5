//! TOML read into a tree that remembers where every key and value was
//! written, so that validation (which happens after suites have merged
//! overrides from other files) can still point at the right file:line:col.

use crate::diagnostic::{Diagnostic, Loc, SourceFile};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use toml::de::{DeTable, DeValue};

#[derive(Debug, Clone)]
pub enum Value {
    Str(String),
    Int(i64),
    Float(f64),
    Bool(bool),
    Array(Vec<Node>),
    Table(Table),
}

/// A value and where it was written.
#[derive(Debug, Clone)]
pub struct Node {
    pub value: Value,
    pub loc: Loc,
}

/// A table entry: the key's location and the value.
#[derive(Debug, Clone)]
pub struct Entry {
    pub key_loc: Loc,
    pub node: Node,
}

/// Keys in sorted order; `by_position` gives them as written.
#[derive(Debug, Clone, Default)]
pub struct Table {
    pub entries: BTreeMap<String, Entry>,
}

impl Table {
    pub fn get(&self, key: &str) -> Option<&Entry> {
        self.entries.get(key)
    }
    /// Entries in the order they appear in their files.
    pub fn by_position(&self) -> Vec<(&String, &Entry)> {
        let mut v: Vec<_> = self.entries.iter().collect();
        v.sort_by_key(|(_, e)| (e.key_loc.file.path.clone(), e.key_loc.span.start));
        v
    }
    /// Merge `other` into self: tables merge recursively, anything else replaces.
    pub fn merge(&mut self, other: &Table) {
        for (k, e) in &other.entries {
            match (self.entries.get_mut(k), &e.node.value) {
                (Some(mine), Value::Table(theirs))
                    if matches!(mine.node.value, Value::Table(_)) =>
                {
                    if let Value::Table(t) = &mut mine.node.value {
                        t.merge(theirs);
                    }
                }
                _ => {
                    self.entries.insert(k.clone(), e.clone());
                }
            }
        }
    }
}

impl Value {
    pub fn type_name(&self) -> &'static str {
        match self {
            Value::Str(_) => "string",
            Value::Int(_) => "integer",
            Value::Float(_) => "float",
            Value::Bool(_) => "boolean",
            Value::Array(_) => "array",
            Value::Table(_) => "table",
        }
    }
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::Value as J;
        match self {
            Value::Str(s) => J::String(s.clone()),
            Value::Int(i) => J::from(*i),
            Value::Float(f) => serde_json::Number::from_f64(*f).map_or(J::Null, J::Number),
            Value::Bool(b) => J::Bool(*b),
            Value::Array(a) => J::Array(a.iter().map(|n| n.value.to_json()).collect()),
            Value::Table(t) => J::Object(
                t.entries.iter().map(|(k, e)| (k.clone(), e.node.value.to_json())).collect(),
            ),
        }
    }
}

/// Parse a TOML file into a located table. Syntax errors come back as diagnostics.
pub fn parse_file(path: &Path, text: String) -> Result<(Arc<SourceFile>, Table), Vec<Diagnostic>> {
    let file = Arc::new(SourceFile { path: path.to_path_buf(), text });
    let parsed = DeTable::parse(&file.text);
    match parsed {
        Ok(root) => {
            let mut errors = Vec::new();
            let table = convert_table(&file, root.get_ref(), &mut errors);
            if errors.is_empty() { Ok((file, table)) } else { Err(errors) }
        }
        Err(e) => {
            let span = e.span().unwrap_or(0..0);
            let loc = Loc { file: file.clone(), span };
            let message = e.message().trim().to_string();
            let help = message.contains("duplicate").then(|| {
                "each stage, table and key may be declared once; rename or merge the second"
                    .to_string()
            });
            Err(vec![Diagnostic::new(format!("invalid TOML: {message}"), Some(&loc), help)])
        }
    }
}

fn convert_table(file: &Arc<SourceFile>, t: &DeTable<'_>, errors: &mut Vec<Diagnostic>) -> Table {
    let mut out = Table::default();
    for (k, v) in t.iter() {
        let key_loc = Loc { file: file.clone(), span: k.span() };
        if let Some(node) = convert(file, v.get_ref(), v.span(), errors) {
            out.entries.insert(k.get_ref().to_string(), Entry { key_loc, node });
        }
    }
    out
}

fn convert(
    file: &Arc<SourceFile>,
    v: &DeValue<'_>,
    span: std::ops::Range<usize>,
    errors: &mut Vec<Diagnostic>,
) -> Option<Node> {
    let loc = Loc { file: file.clone(), span };
    let value = match v {
        DeValue::String(s) => Value::Str(s.to_string()),
        DeValue::Integer(i) => match i64::from_str_radix(i.as_str(), i.radix()) {
            Ok(n) => Value::Int(n),
            Err(_) => {
                errors.push(Diagnostic::at(&loc, "integer does not fit in 64 bits"));
                return None;
            }
        },
        DeValue::Float(f) => match f.as_str().parse::<f64>() {
            Ok(x) if !x.is_finite() => {
                errors.push(Diagnostic::at_with_help(&loc, format!("`{}` is not a finite number", f.as_str()), "no param takes nan or an infinity (or a number beyond ±1.8e308); write a finite number"));
                return None;
            }
            Ok(x) => Value::Float(x),
            Err(_) => {
                errors.push(Diagnostic::at(
                    &loc,
                    format!("cannot read `{}` as a number", f.as_str()),
                ));
                return None;
            }
        },
        DeValue::Boolean(b) => Value::Bool(*b),
        DeValue::Datetime(_) => {
            errors.push(Diagnostic::at(
                &loc,
                "dates and times are not used by any declaration; write a string or a number",
            ));
            return None;
        }
        DeValue::Array(a) => Value::Array(
            a.iter().filter_map(|x| convert(file, x.get_ref(), x.span(), errors)).collect(),
        ),
        DeValue::Table(t) => Value::Table(convert_table(file, t, errors)),
    };
    Some(Node { value, loc })
}
