//! YAML read into a tree that keeps each node's line, so a bad value is
//! named by file and line (yaml-rust2's `Yaml` drops positions; its event
//! parser keeps them).

use crate::error::{ImportError, Result};
use std::path::Path;
use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::Marker;

#[derive(Debug, Clone)]
pub enum Node {
    Scalar(String),
    Seq(Vec<Marked>),
    Map(Vec<(Marked, Marked)>),
}

#[derive(Debug, Clone)]
pub struct Marked {
    pub node: Node,
    pub line: usize,
}

/// The first document of `text`.
pub fn parse(text: &str, file: &Path) -> Result<Marked> {
    struct Builder {
        stack: Vec<(Marked, Option<Marked>)>,
        done: Option<Marked>,
        alias_line: Option<usize>,
    }
    impl Builder {
        fn push_value(&mut self, m: Marked) {
            match self.stack.last_mut() {
                None => {
                    if self.done.is_none() {
                        self.done = Some(m);
                    }
                }
                Some((parent, pending_key)) => match &mut parent.node {
                    Node::Seq(items) => items.push(m),
                    Node::Map(entries) => match pending_key.take() {
                        None => *pending_key = Some(m),
                        Some(k) => entries.push((k, m)),
                    },
                    Node::Scalar(_) => unreachable!("scalars hold no children"),
                },
            }
        }
    }
    impl MarkedEventReceiver for Builder {
        fn on_event(&mut self, ev: Event, mark: Marker) {
            let line = mark.line();
            match ev {
                Event::Scalar(s, ..) => self.push_value(Marked { node: Node::Scalar(s), line }),
                Event::SequenceStart(..) => {
                    self.stack.push((Marked { node: Node::Seq(Vec::new()), line }, None))
                }
                Event::MappingStart(..) => {
                    self.stack.push((Marked { node: Node::Map(Vec::new()), line }, None))
                }
                Event::SequenceEnd | Event::MappingEnd => {
                    let (m, _) = self.stack.pop().expect("balanced events");
                    self.push_value(m);
                }
                Event::Alias(_) => {
                    self.alias_line.get_or_insert(line);
                    self.push_value(Marked { node: Node::Scalar(String::new()), line });
                }
                _ => {}
            }
        }
    }
    let mut b = Builder { stack: Vec::new(), done: None, alias_line: None };
    Parser::new_from_str(text)
        .load(&mut b, false)
        .map_err(|e| ImportError::at(file, e.marker().line(), format!("not YAML: {}", e.info())))?;
    if let Some(l) = b.alias_line {
        return Err(ImportError::at(file, l, "YAML aliases are not read here")
            .fix("write the values out in full"));
    }
    b.done.ok_or_else(|| ImportError::file(file, "empty YAML file"))
}

impl Marked {
    /// The value under `key` of a mapping.
    pub fn get(&self, key: &str) -> Option<&Marked> {
        match &self.node {
            Node::Map(entries) => entries
                .iter()
                .find(|(k, _)| matches!(&k.node, Node::Scalar(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    /// The value under `key`, or an error naming the line of this mapping.
    pub fn need(&self, key: &str, file: &Path) -> Result<&Marked> {
        self.get(key).ok_or_else(|| ImportError::at(file, self.line, format!("no `{key}` here")))
    }

    pub fn str(&self, file: &Path) -> Result<&str> {
        match &self.node {
            Node::Scalar(s) => Ok(s),
            _ => Err(ImportError::at(
                file,
                self.line,
                "expected a single value, found a list or mapping",
            )),
        }
    }

    pub fn f64(&self, file: &Path) -> Result<f64> {
        let s = self.str(file)?;
        s.trim().parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
            ImportError::at(file, self.line, format!("`{s}` is not a finite number"))
        })
    }

    pub fn u32(&self, file: &Path) -> Result<u32> {
        let s = self.str(file)?;
        s.trim().parse::<u32>().map_err(|_| {
            ImportError::at(file, self.line, format!("`{s}` is not a whole number ≥ 0"))
        })
    }

    pub fn seq(&self, file: &Path) -> Result<&[Marked]> {
        match &self.node {
            Node::Seq(items) => Ok(items),
            _ => Err(ImportError::at(file, self.line, "expected a list")),
        }
    }

    pub fn entries(&self, file: &Path) -> Result<&[(Marked, Marked)]> {
        match &self.node {
            Node::Map(entries) => Ok(entries),
            _ => Err(ImportError::at(file, self.line, "expected a mapping")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_are_kept() {
        let f = Path::new("x.yaml");
        let t = parse("a: 1\nb:\n  c: [1, 2]\n  d: hello\n", f).unwrap();
        assert_eq!(t.need("a", f).unwrap().line, 1);
        let b = t.need("b", f).unwrap();
        assert_eq!(b.need("d", f).unwrap().line, 4);
        assert_eq!(b.need("c", f).unwrap().seq(f).unwrap()[1].f64(f).unwrap(), 2.0);
        assert_eq!(b.need("d", f).unwrap().f64(f).unwrap_err().line, Some(4));
        assert_eq!(parse("a: [1, 2\nb: 3\n", f).unwrap_err().line, Some(2));
    }
}
