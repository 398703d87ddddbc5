//! `[suite]` + `[variants.NAME]`: a base pipeline and named overrides,
//! expanded into one validated pipeline per variant.
//!
//! A variant is a table keyed by stage name (`train.hard_negative_scaling =
//! false`), merged into the base's `[stages.*]`; the key `pipeline` overrides
//! `[pipeline]` keys (e.g. the seed). Override values keep their location in
//! the suite file, so errors point there.

use super::pipeline::{Pipeline, pipeline_from_table};
use super::value::{Entry, Table, Value};
use crate::diagnostic::{Diagnostic, Loc};
use crate::error::{Error, Result, closest};
use crate::kind::Registry;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct Suite {
    pub name: String,
    pub file: PathBuf,
    pub base: PathBuf,
    /// The stage whose results the suite compares (its figures plot it).
    pub compare: Option<String>,
    pub variants: Vec<Variant>,
}

#[derive(Debug, Clone)]
pub struct Variant {
    pub name: String,
    pub pipeline: Pipeline,
}

const SUITE_KEYS: &[&str] = &["name", "base", "compare", "description"];

pub fn load_suite(path: &Path, registry: &Registry) -> Result<Suite> {
    let (file, table) = super::read_toml(path)?;
    let whole = Loc { file, span: 0..0 };
    let mut errors = Vec::new();
    for (k, e) in table.by_position() {
        if !["suite", "variants"].contains(&k.as_str()) {
            let help = closest(k, ["suite", "variants"])
                .map_or("a suite file has [suite] and [variants.NAME] tables".into(), |c| {
                    format!("did you mean `{c}`?")
                });
            errors.push(Diagnostic::at_with_help(
                &e.key_loc,
                format!("unknown key `{k}` in a suite file"),
                help,
            ));
        }
    }
    let Header { name, base, compare } = read_header(&table, &whole, &mut errors);
    let variants_table = match table.get("variants").map(|e| &e.node.value) {
        Some(Value::Table(t)) if !t.entries.is_empty() => Some(t.clone()),
        _ => {
            errors.push(Diagnostic::new("the suite declares no variants", Some(&whole), Some("add at least one `[variants.NAME]` table (an empty one runs the base as it is)".into())));
            None
        }
    };
    if !errors.is_empty() {
        return Err(Error::Spec(errors));
    }
    let (base_rel, base_loc) = base.expect("checked");
    let name = name.expect("checked");
    let base_path = path.parent().unwrap_or(Path::new("")).join(&base_rel);
    // Only a pipeline file is read (and quoted in errors): not any file a typo names.
    if base_path.extension().is_none_or(|x| x != "toml") {
        return Err(Error::Spec(vec![Diagnostic::at_with_help(
            &base_loc,
            format!("`base` must name a pipeline's .toml file, not {base_rel:?}"),
            "`base` is relative to the suite file, e.g. \"../pipelines/quickstart.toml\"",
        )]));
    }
    let (base_file, base_table) = match super::read_toml(&base_path) {
        Ok(x) => x,
        Err(Error::Read { source, .. }) => {
            return Err(Error::Spec(vec![Diagnostic::at_with_help(
                &base_loc,
                format!("cannot read base pipeline {}: {source}", base_path.display()),
                "`base` is relative to the suite file",
            )]));
        }
        Err(e) => return Err(e),
    };
    let base_whole = Loc { file: base_file, span: 0..0 };
    let base_stages: Vec<String> = match base_table.get("stages").map(|e| &e.node.value) {
        Some(Value::Table(t)) => t.entries.keys().cloned().collect(),
        _ => Vec::new(),
    };

    let mut variants = Vec::new();
    for (vname, ventry) in variants_table.expect("checked").by_position() {
        if !super::valid_name(vname) {
            errors.push(Diagnostic::at(
                &ventry.key_loc,
                format!("variant name `{vname}` {}", super::NAME_RULE),
            ));
            continue;
        }
        let Value::Table(overrides) = &ventry.node.value else {
            errors.push(Diagnostic::at(
                &ventry.node.loc,
                format!("variant `{vname}` must be a table of overrides"),
            ));
            continue;
        };
        let Some(merged) = merged_variant(vname, overrides, &base_table, &base_stages, &mut errors)
        else {
            continue;
        };
        match pipeline_from_table(&merged, &base_whole, Some(format!("{name}/{vname}")), registry) {
            Ok(pipeline) => variants.push(Variant { name: vname.clone(), pipeline }),
            Err(mut d) => {
                for x in &mut d {
                    *x = Diagnostic::new(
                        format!("in variant `{vname}`: {}", x.message),
                        x.loc.as_ref(),
                        x.help.clone(),
                    );
                }
                errors.extend(d);
            }
        }
    }
    if let Some((c, loc)) = &compare {
        if let Some(v) = variants.first()
            && v.pipeline.stage(c).is_none()
        {
            errors.push(Diagnostic::at(
                loc,
                format!("`compare` names `{c}`, which is not a stage of the base pipeline"),
            ));
        }
    }
    if !errors.is_empty() {
        return Err(Error::Spec(errors));
    }
    Ok(Suite {
        name,
        file: path.to_path_buf(),
        base: base_path,
        compare: compare.map(|c| c.0),
        variants,
    })
}

/// What `[suite]` says; absent parts are in `errors`.
struct Header {
    name: Option<String>,
    /// The base pipeline's path as written, and where.
    base: Option<(String, Loc)>,
    /// The compared stage, and where it is named.
    compare: Option<(String, Loc)>,
}

fn read_header(table: &Table, whole: &Loc, errors: &mut Vec<Diagnostic>) -> Header {
    let (mut name, mut base, mut compare) = (None, None, None);
    match table.get("suite").map(|e| (e, &e.node.value)) {
        Some((e, Value::Table(t))) => {
            for (k, e) in t.by_position() {
                match (k.as_str(), &e.node.value) {
                    ("name", Value::Str(s)) => {
                        if !super::valid_name(s) {
                            errors.push(Diagnostic::at_with_help(&e.node.loc, format!("suite name {}", super::NAME_RULE), "the suite writes results/NAME/, so the name cannot be a path"));
                        }
                        name = Some(s.clone());
                    }
                    ("base", Value::Str(s)) => base = Some((s.clone(), e.node.loc.clone())),
                    ("compare", Value::Str(s)) => compare = Some((s.clone(), e.node.loc.clone())),
                    ("description", Value::Str(_)) => {}
                    ("name" | "base" | "compare" | "description", v) => errors.push(Diagnostic::at(&e.node.loc, format!("`{k}` must be a string, found {}", v.type_name()))),
                    _ => {
                        let help = closest(k, SUITE_KEYS.iter().copied()).map_or(format!("[suite] takes: {}", SUITE_KEYS.join(", ")), |c| format!("did you mean `{c}`?"));
                        errors.push(Diagnostic::at_with_help(&e.key_loc, format!("unknown key `{k}` in [suite]"), help));
                    }
                }
            }
            if name.is_none() {
                errors.push(Diagnostic::at_with_help(&e.key_loc, "[suite] has no `name`", "add `name = \"...\"`"));
            }
            if base.is_none() {
                errors.push(Diagnostic::at_with_help(&e.key_loc, "[suite] has no `base`", "add `base = \"../pipelines/some-pipeline.toml\"` (relative to this file)"));
            }
        }
        Some((e, v)) => errors.push(Diagnostic::at(&e.node.loc, format!("[suite] must be a table, found {}", v.type_name()))),
        None => errors.push(Diagnostic::new("missing [suite] table", Some(whole), Some("start the file with\n    [suite]\n    name = \"...\"\n    base = \"../pipelines/....toml\"".into()))),
    }
    Header { name, base, compare }
}

/// Variant `vname`'s overrides merged into the base's table; none when one
/// of them names no stage of the base (said in `errors`).
fn merged_variant(
    vname: &str,
    overrides: &Table,
    base_table: &Table,
    base_stages: &[String],
    errors: &mut Vec<Diagnostic>,
) -> Option<Table> {
    let mut merged = base_table.clone();
    let mut ok = true;
    for (target, oe) in overrides.by_position() {
        let Value::Table(_) = &oe.node.value else {
            errors.push(Diagnostic::at_with_help(
                &oe.key_loc,
                format!("override `{target}` in variant `{vname}` must name a stage and a param"),
                format!("write `{target}.PARAM = VALUE`"),
            ));
            ok = false;
            continue;
        };
        if target == "pipeline" {
            merge_into(&mut merged, "pipeline", oe);
        } else if base_stages.iter().any(|s| s == target) {
            let stages = match merged.entries.get_mut("stages").map(|e| &mut e.node.value) {
                Some(Value::Table(t)) => t,
                _ => unreachable!("base has stages"),
            };
            merge_into(stages, target, oe);
        } else {
            let help = closest(target, base_stages.iter().map(String::as_str))
                .map_or(format!("the base's stages are: {}", base_stages.join(", ")), |c| {
                    format!("did you mean `{c}`?")
                });
            errors.push(Diagnostic::at_with_help(&oe.key_loc, format!("variant `{vname}` overrides `{target}`, which is not a stage of the base pipeline"), help));
            ok = false;
        }
    }
    ok.then_some(merged)
}

fn merge_into(table: &mut Table, key: &str, overrides: &Entry) {
    match table.entries.get_mut(key) {
        Some(existing) => {
            if let (Value::Table(t), Value::Table(o)) =
                (&mut existing.node.value, &overrides.node.value)
            {
                t.merge(o);
            }
        }
        None => {
            table.entries.insert(key.to_string(), overrides.clone());
        }
    }
}
