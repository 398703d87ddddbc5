//! `[pipeline]` + `[stages.NAME]` → a validated [`Pipeline`].

use super::value::{Entry, Table, Value};
use super::{NAME_RULE, valid_name};
use crate::diagnostic::{Diagnostic, Loc};
use crate::error::{Error, Result, closest};
use crate::kind::{InputSlot, KindDef, Registry, derive_seed};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A pipeline ready to plan: stages in dependency order, params canonical.
#[derive(Debug, Clone)]
pub struct Pipeline {
    pub name: String,
    pub seed: u64,
    /// The file it was declared in (a suite's variants name their suite file).
    pub file: PathBuf,
    /// In dependency order: every stage comes after its inputs.
    pub stages: Vec<StageDecl>,
}

#[derive(Debug, Clone)]
pub struct StageDecl {
    pub name: String,
    pub kind: &'static str,
    /// Names of the input stages, as declared.
    pub inputs: Vec<String>,
    /// Every param of the kind, defaults filled in, keys sorted.
    pub params: serde_json::Value,
    /// Derived from the pipeline seed and the stage name; enters the key.
    pub seed: u64,
    pub loc: Loc,
}

impl Pipeline {
    pub fn stage(&self, name: &str) -> Option<&StageDecl> {
        self.stages.iter().find(|s| s.name == name)
    }
    /// The named stage, or a usage error that lists the stages.
    pub fn require_stage(&self, name: &str) -> Result<&StageDecl> {
        self.stage(name).ok_or_else(|| {
            let names: Vec<&str> = self.stages.iter().map(|s| s.name.as_str()).collect();
            let help = match closest(name, names.iter().copied()) {
                Some(c) => format!("did you mean `{c}`?"),
                None => format!("the stages are: {}", names.join(", ")),
            };
            Error::usage_with_help(format!("pipeline `{}` has no stage `{name}`", self.name), help)
        })
    }
}

const TOP_KEYS: &[&str] = &["pipeline", "stages"];
const PIPELINE_KEYS: &[&str] = &["name", "seed", "description"];
const STAGE_KEYS: &[&str] = &["kind", "inputs"];

pub fn load_pipeline(path: &Path, registry: &Registry) -> Result<Pipeline> {
    let (file, table) = super::read_toml(path)?;
    let whole = Loc { file, span: 0..0 };
    pipeline_from_table(&table, &whole, None, registry).map_err(Error::Spec)
}

fn unknown_key(entry: &Entry, key: &str, what: &str, known: &[&str]) -> Diagnostic {
    let help = match closest(key, known.iter().copied()) {
        Some(c) => format!("did you mean `{c}`?"),
        None => format!("{what} takes: {}", known.join(", ")),
    };
    Diagnostic::at_with_help(&entry.key_loc, format!("unknown key `{key}` in {what}"), help)
}

fn expect_table<'a>(
    entry: &'a Entry,
    what: &str,
    errors: &mut Vec<Diagnostic>,
) -> Option<&'a Table> {
    match &entry.node.value {
        Value::Table(t) => Some(t),
        other => {
            errors.push(Diagnostic::at(
                &entry.node.loc,
                format!("{what} must be a table, found {}", other.type_name()),
            ));
            None
        }
    }
}

/// Validate a parsed (possibly merged) pipeline table. `name_override` names
/// suite variants. `whole` locates the file for errors without a better place.
pub fn pipeline_from_table(
    table: &Table,
    whole: &Loc,
    name_override: Option<String>,
    registry: &Registry,
) -> Result<Pipeline, Vec<Diagnostic>> {
    let mut errors = Vec::new();
    for (k, e) in table.by_position() {
        if !TOP_KEYS.contains(&k.as_str()) {
            errors.push(unknown_key(e, k, "a pipeline file", TOP_KEYS));
        }
    }

    // [pipeline]
    let mut name = None;
    let mut seed = 0u64;
    match table.get("pipeline") {
        None => errors.push(Diagnostic::new(
            "missing [pipeline] table",
            Some(whole),
            Some(
                "start the file with\n    [pipeline]\n    name = \"my-pipeline\"\n    seed = 7"
                    .into(),
            ),
        )),
        Some(e) => {
            if let Some(t) = expect_table(e, "[pipeline]", &mut errors) {
                for (k, e) in t.by_position() {
                    match (k.as_str(), &e.node.value) {
                        ("name", Value::Str(s)) if valid_name(s) => name = Some(s.clone()),
                        ("name", Value::Str(_)) => errors.push(Diagnostic::at(
                            &e.node.loc,
                            format!("pipeline name {NAME_RULE}"),
                        )),
                        ("seed", Value::Int(i)) if *i >= 0 => seed = *i as u64,
                        ("seed", _) => errors
                            .push(Diagnostic::at(&e.node.loc, "`seed` must be an integer ≥ 0")),
                        ("description", Value::Str(_)) => {}
                        ("name" | "description", v) => errors.push(Diagnostic::at(
                            &e.node.loc,
                            format!("`{k}` must be a string, found {}", v.type_name()),
                        )),
                        _ => errors.push(unknown_key(e, k, "[pipeline]", PIPELINE_KEYS)),
                    }
                }
                if name.is_none() && t.get("name").is_none() {
                    errors.push(Diagnostic::at_with_help(
                        &e.key_loc,
                        "[pipeline] has no `name`",
                        "add `name = \"...\"`",
                    ));
                }
            }
        }
    }
    let name = name_override.or(name).unwrap_or_default();

    // [stages.*]
    let mut decls: BTreeMap<String, (StageDecl, Vec<(String, Loc)>)> = BTreeMap::new();
    let stages_table = table.get("stages").and_then(|e| expect_table(e, "`stages`", &mut errors));
    match stages_table {
        None if table.get("stages").is_none() => errors.push(Diagnostic::new(
            "the pipeline declares no stages",
            Some(whole),
            Some("add a stage: [stages.scans] with kind = \"collect\"".into()),
        )),
        None => {}
        Some(stages) => {
            let stage_names: Vec<&str> = stages.entries.keys().map(String::as_str).collect();
            for (sname, e) in stages.by_position() {
                if !valid_name(sname) {
                    errors.push(Diagnostic::at(
                        &e.key_loc,
                        format!("stage name `{sname}` {NAME_RULE}"),
                    ));
                    continue;
                }
                let Some(t) = expect_table(e, &format!("stage `{sname}`"), &mut errors) else {
                    continue;
                };
                if let Some(d) = stage_from_table(
                    sname,
                    t,
                    &e.key_loc,
                    seed,
                    &stage_names,
                    registry,
                    &mut errors,
                ) {
                    decls.insert(sname.clone(), d);
                }
            }
        }
    }

    // Input kinds must fill the kind's slots. An input that is itself
    // invalid has said so; what it would fill is unknown, so the slots it
    // might fill are not reported missing (one bad param, one error).
    for (decl, input_locs) in decls.values() {
        let def = registry.get(decl.kind).expect("kind checked");
        let unknown_input = input_locs.iter().any(|(n, _)| !decls.contains_key(n));
        check_slots(decl, input_locs, def, &decls, registry, unknown_input, &mut errors);
    }

    let ordered = match topological(&decls) {
        Ok(o) => o,
        Err(d) => {
            errors.push(d);
            Vec::new()
        }
    };
    if !errors.is_empty() {
        return Err(errors);
    }
    let stages = ordered.into_iter().map(|n| decls.remove(&n).expect("in decls").0).collect();
    Ok(Pipeline { name, seed, file: whole.path().to_path_buf(), stages })
}

#[allow(clippy::too_many_arguments)]
fn stage_from_table(
    sname: &str,
    t: &Table,
    header: &Loc,
    pipeline_seed: u64,
    stage_names: &[&str],
    registry: &Registry,
    errors: &mut Vec<Diagnostic>,
) -> Option<(StageDecl, Vec<(String, Loc)>)> {
    let before = errors.len();
    let def = stage_kind(sname, t, header, registry, errors);
    let inputs = stage_inputs(sname, t, stage_names, errors);
    let def = def?;
    let (given, value_locs) = stage_params(def, t, errors);
    if errors.len() > before {
        return None;
    }
    let params = def.canonical_params(&given);
    if let Err(pe) = (def.validate)(&params) {
        let loc = pe.field.and_then(|f| value_locs.get(f)).unwrap_or(header);
        let what = pe.field.map_or(String::new(), |f| format!("param `{f}`: "));
        errors.push(Diagnostic::at(
            loc,
            format!("stage `{sname}` ({}): {what}{}", def.name, pe.message),
        ));
        return None;
    }
    let decl = StageDecl {
        name: sname.to_string(),
        kind: def.name,
        inputs: inputs.iter().map(|(n, _)| n.clone()).collect(),
        params,
        seed: derive_seed(pipeline_seed, sname),
        loc: header.clone(),
    };
    Some((decl, inputs))
}

/// The kind a stage's `kind` names; none (said in `errors`) when it names none.
fn stage_kind<'r>(
    sname: &str,
    t: &Table,
    header: &Loc,
    registry: &'r Registry,
    errors: &mut Vec<Diagnostic>,
) -> Option<&'r KindDef> {
    match t.get("kind") {
        None => {
            let kinds: Vec<&str> = registry.names().collect();
            errors.push(Diagnostic::at_with_help(
                header,
                format!("stage `{sname}` has no `kind`"),
                format!("add `kind = \"...\"`; the kinds are: {}", kinds.join(", ")),
            ));
            None
        }
        Some(e) => match &e.node.value {
            Value::Str(k) => match registry.get(k) {
                Some(def) => Some(def),
                None => {
                    let help = match closest(k, registry.names()) {
                        Some(c) => format!("did you mean `{c}`?"),
                        None => format!(
                            "the kinds are: {} (`don stages` describes them)",
                            registry.names().collect::<Vec<_>>().join(", ")
                        ),
                    };
                    errors.push(Diagnostic::at_with_help(
                        &e.node.loc,
                        format!("unknown stage kind `{k}`"),
                        help,
                    ));
                    None
                }
            },
            v => {
                errors.push(Diagnostic::at(
                    &e.node.loc,
                    format!("`kind` must be a string, found {}", v.type_name()),
                ));
                None
            }
        },
    }
}

/// The stages a stage's `inputs` name, with where; a name that is no other stage is in `errors`.
fn stage_inputs(
    sname: &str,
    t: &Table,
    stage_names: &[&str],
    errors: &mut Vec<Diagnostic>,
) -> Vec<(String, Loc)> {
    let mut inputs = Vec::new();
    if let Some(e) = t.get("inputs") {
        match &e.node.value {
            Value::Array(items) => {
                for item in items {
                    match &item.value {
                        Value::Str(s) if s == sname => errors.push(Diagnostic::at(
                            &item.loc,
                            format!("stage `{sname}` names itself as an input"),
                        )),
                        Value::Str(s) if stage_names.contains(&s.as_str()) => {
                            if inputs.iter().any(|(x, _): &(String, Loc)| x == s) {
                                errors.push(Diagnostic::at(
                                    &item.loc,
                                    format!("input `{s}` is named twice"),
                                ));
                            } else {
                                inputs.push((s.clone(), item.loc.clone()));
                            }
                        }
                        Value::Str(s) => {
                            let help = match closest(s, stage_names.iter().copied()) {
                                Some(c) => format!("did you mean `{c}`?"),
                                None => format!("the stages are: {}", stage_names.join(", ")),
                            };
                            errors.push(Diagnostic::at_with_help(
                                &item.loc,
                                format!(
                                    "input `{s}` of stage `{sname}` is not a stage of this pipeline"
                                ),
                                help,
                            ));
                        }
                        v => errors.push(Diagnostic::at(
                            &item.loc,
                            format!("inputs are stage names (strings), found {}", v.type_name()),
                        )),
                    }
                }
            }
            v => errors.push(Diagnostic::at(
                &e.node.loc,
                format!("`inputs` must be an array of stage names, found {}", v.type_name()),
            )),
        }
    }
    inputs
}

/// A stage's params as given, each checked against its field's type and
/// range (a problem is in `errors`), and where each value stands.
fn stage_params<'d>(
    def: &'d KindDef,
    t: &Table,
    errors: &mut Vec<Diagnostic>,
) -> (serde_json::Map<String, serde_json::Value>, BTreeMap<&'d str, Loc>) {
    let fields = (def.params)();
    let field_names: Vec<&str> = fields.iter().map(|f| f.name).collect();
    let mut given = serde_json::Map::new();
    let mut value_locs: BTreeMap<&str, Loc> = BTreeMap::new();
    for (k, e) in t.by_position() {
        if STAGE_KEYS.contains(&k.as_str()) {
            continue;
        }
        let Some(field) = fields.iter().find(|f| f.name == k) else {
            let mut known = field_names.clone();
            known.extend(STAGE_KEYS);
            let help = match closest(k, known.iter().copied()) {
                Some(c) => format!("did you mean `{c}`?"),
                None if field_names.is_empty() => format!("kind `{}` takes no params", def.name),
                None => format!(
                    "kind `{}` takes: {} (`don stages {}` describes them)",
                    def.name,
                    field_names.join(", "),
                    def.name
                ),
            };
            errors.push(Diagnostic::at_with_help(
                &e.key_loc,
                format!("unknown param `{k}` for stage kind `{}`", def.name),
                help,
            ));
            continue;
        };
        let json = e.node.value.to_json();
        let checked = (field.check)(&json)
            .map(|()| field.range.and_then(|r| r.violation(&json).map(|bad| (r, bad))));
        match checked {
            Ok(Some((range, bad))) => errors.push(Diagnostic::at_with_help(
                &e.node.loc,
                format!("param `{k}` of kind `{}` must be within {range} (got {bad})", def.name),
                format!("the default is {}", field.default),
            )),
            Ok(None) => {
                given.insert(k.clone(), json);
                value_locs.insert(field.name, e.node.loc.clone());
            }
            Err(why) => errors.push(Diagnostic::at_with_help(
                &e.node.loc,
                format!("param `{k}` of kind `{}` must be {}: {why}", def.name, field.ty),
                format!("the default is {}", field.default),
            )),
        }
    }
    (given, value_locs)
}

fn check_slots(
    decl: &StageDecl,
    input_locs: &[(String, Loc)],
    def: &KindDef,
    decls: &BTreeMap<String, (StageDecl, Vec<(String, Loc)>)>,
    registry: &Registry,
    unknown_input: bool,
    errors: &mut Vec<Diagnostic>,
) {
    let mut filled: BTreeMap<usize, usize> = BTreeMap::new();
    for (iname, loc) in input_locs {
        let Some((idecl, _)) = decls.get(iname) else { continue };
        // A kind standing for another (import for collect) fills that one's slots.
        let stands_for = registry.get(idecl.kind).and_then(|d| d.stands_for);
        let fills = stands_for.unwrap_or(idecl.kind);
        if let Some(other) = stands_for
            && def.reads_ground_truth
        {
            errors.push(Diagnostic::at_with_help(
                loc,
                format!("stage `{}` ({}) reads ground truth from its `{other}` input, and `{iname}` ({}) has none: recorded logs have no gt/", decl.name, def.name, idecl.kind),
                format!("give it a `{other}` stage (simulated scenes with gt/)"),
            ));
            continue;
        }
        let slot = def
            .inputs
            .iter()
            .position(|s| s.kind == fills || s.kind == idecl.kind)
            .or_else(|| def.inputs.iter().position(InputSlot::takes_any_kind));
        match slot {
            Some(i) => *filled.entry(i).or_default() += 1,
            None => {
                let wants: Vec<&str> = def.inputs.iter().map(|s| s.kind).collect();
                errors.push(Diagnostic::at_with_help(
                    loc,
                    format!(
                        "stage `{}` ({}) does not take an input of kind `{}` (`{iname}`)",
                        decl.name, def.name, idecl.kind
                    ),
                    if wants.is_empty() {
                        format!("kind `{}` takes no inputs", def.name)
                    } else {
                        format!("kind `{}` takes inputs of kinds: {}", def.name, wants.join(", "))
                    },
                ));
            }
        }
    }
    for (i, slot) in def.inputs.iter().enumerate() {
        let n = filled.get(&i).copied().unwrap_or(0);
        if slot.required && n == 0 && !unknown_input {
            errors.push(Diagnostic::at_with_help(
                &decl.loc,
                format!(
                    "stage `{}` ({}) needs an input of kind `{}` ({})",
                    decl.name, def.name, slot.kind, slot.doc
                ),
                format!("add the name of a `{}` stage to its `inputs`", slot.kind),
            ));
        }
        if !slot.many && n > 1 {
            errors.push(Diagnostic::at(
                &decl.loc,
                format!(
                    "stage `{}` ({}) takes one input of kind `{}`, found {n}",
                    decl.name, def.name, slot.kind
                ),
            ));
        }
    }
}

/// Stages in dependency order (Kahn, ties by name for determinism), or the cycle.
fn topological(
    decls: &BTreeMap<String, (StageDecl, Vec<(String, Loc)>)>,
) -> Result<Vec<String>, Diagnostic> {
    let mut done: BTreeSet<&str> = BTreeSet::new();
    let mut order = Vec::new();
    while order.len() < decls.len() {
        let ready: Vec<&str> = decls
            .iter()
            .filter(|(n, _)| !done.contains(n.as_str()))
            .filter(|(_, (d, _))| {
                d.inputs.iter().all(|i| done.contains(i.as_str()) || !decls.contains_key(i))
            })
            .map(|(n, _)| n.as_str())
            .collect();
        if ready.is_empty() {
            // Walk inputs from a remaining stage until a name repeats.
            let start = decls.keys().find(|n| !done.contains(n.as_str())).expect("remaining");
            let mut path = vec![start.as_str()];
            loop {
                let cur = *path.last().expect("non-empty");
                let (d, locs) = &decls[cur];
                let next = d
                    .inputs
                    .iter()
                    .find(|i| !done.contains(i.as_str()) && decls.contains_key(*i))
                    .expect("blocked stage has a pending input");
                if let Some(pos) = path.iter().position(|p| p == next) {
                    let mut cycle: Vec<&str> = path[pos..].to_vec();
                    cycle.push(next);
                    let loc = &locs.iter().find(|(n, _)| n == next).expect("input loc").1;
                    return Err(Diagnostic::at_with_help(
                        loc,
                        format!("the stages form a cycle: {}", cycle.join(" → ")),
                        "a stage can only read stages that do not read it back; remove one of these inputs",
                    ));
                }
                path.push(next);
            }
        }
        for r in ready {
            done.insert(r);
            order.push(r.to_string());
        }
    }
    Ok(order)
}
