//! `don.toml`: how this checkout runs stages, apart from what they compute
//! (nothing here enters a key). Looked up as `--config FILE` (or
//! `DON_CONFIG`), else `don.toml` in the folder `don` runs in; a missing
//! default file means the defaults.
//!
//! ```toml
//! [executor]              # for `--executor slurm`
//! partition = "gpu"
//! account = "lab"
//! time = "2:00:00"        # every job's limit unless its kind says otherwise
//! cpus = 4                # also the stage's thread budget
//! memory = "16G"
//! max_jobs = 32           # jobs in flight (the -j default under Slurm)
//! sbatch_args = ["--qos=normal"]
//!
//! [executor.train]        # per stage kind: time, cpus, memory, gpus
//! cpus = 8
//! memory = "32G"
//! gpus = 1
//! time = "12:00:00"
//! ```

use crate::diagnostic::{Diagnostic, Loc};
use crate::engine::{Resources, SlurmConfig};
use crate::error::{Error, Result, closest};
use crate::kind::Registry;
use crate::spec::{Entry, Table, Value};
use std::path::{Path, PathBuf};

pub const DEFAULT_FILE: &str = "don.toml";

const EXECUTOR_KEYS: &[&str] =
    &["partition", "account", "time", "cpus", "memory", "gpus", "max_jobs", "sbatch_args"];
const KIND_KEYS: &[&str] = &["time", "cpus", "memory", "gpus"];

/// The executor settings of `explicit` (which must exist) or of `./don.toml` (which may not).
pub fn load(explicit: Option<&Path>, registry: &Registry) -> Result<SlurmConfig> {
    let path: PathBuf = match explicit {
        Some(p) if !p.exists() => {
            return Err(Error::usage_with_help(
                format!("the config file {} does not exist", p.display()),
                "write one (README: \"On a cluster\"), or drop --config / DON_CONFIG to use ./don.toml",
            ));
        }
        Some(p) => p.to_path_buf(),
        None if Path::new(DEFAULT_FILE).exists() => PathBuf::from(DEFAULT_FILE),
        None => return Ok(SlurmConfig::default()),
    };
    let (_, table) = crate::spec::read_toml(&path)?;
    parse(&table, registry).map_err(Error::Spec)
}

fn unknown(entry: &Entry, key: &str, what: &str, known: &[&str]) -> Diagnostic {
    let help = match closest(key, known.iter().copied()) {
        Some(c) => format!("did you mean `{c}`?"),
        None => format!("{what} takes: {}", known.join(", ")),
    };
    Diagnostic::at_with_help(&entry.key_loc, format!("unknown key `{key}` in {what}"), help)
}

pub fn parse(table: &Table, registry: &Registry) -> Result<SlurmConfig, Vec<Diagnostic>> {
    let mut errors = Vec::new();
    let mut config = SlurmConfig::default();
    for (k, e) in table.by_position() {
        match (k.as_str(), &e.node.value) {
            ("executor", Value::Table(t)) => executor(t, registry, &mut config, &mut errors),
            ("executor", v) => errors.push(Diagnostic::at(
                &e.node.loc,
                format!("`executor` must be a table, found {}", v.type_name()),
            )),
            _ => errors.push(unknown(e, k, "don.toml", &["executor"])),
        }
    }
    if errors.is_empty() { Ok(config) } else { Err(errors) }
}

fn executor(
    t: &Table,
    registry: &Registry,
    config: &mut SlurmConfig,
    errors: &mut Vec<Diagnostic>,
) {
    for (k, e) in t.by_position() {
        let loc = &e.node.loc;
        match (k.as_str(), &e.node.value) {
            ("partition", Value::Str(s)) => config.partition = Some(word(s, loc, k, errors)),
            ("account", Value::Str(s)) => config.account = Some(word(s, loc, k, errors)),
            ("max_jobs", v) => config.max_jobs = int(v, loc, k, 1, 100_000, errors) as usize,
            ("sbatch_args", Value::Array(items)) => {
                for n in items {
                    match &n.value {
                        Value::Str(s) if s.starts_with("--") => config.sbatch_args.push(s.clone()),
                        Value::Str(_) => errors.push(Diagnostic::at_with_help(
                            &n.loc,
                            "each of `sbatch_args` is one sbatch option",
                            "write options as `--name=value`, e.g. \"--qos=normal\"",
                        )),
                        v => errors.push(Diagnostic::at(
                            &n.loc,
                            format!("`sbatch_args` holds strings, found {}", v.type_name()),
                        )),
                    }
                }
            }
            ("sbatch_args", v) => errors.push(Diagnostic::at(
                loc,
                format!("`sbatch_args` must be an array of strings, found {}", v.type_name()),
            )),
            (key, Value::Table(kt))
                if !KIND_KEYS.contains(&key) && !EXECUTOR_KEYS.contains(&key) =>
            {
                if registry.get(key).is_none() {
                    let help = match closest(key, registry.names()) {
                        Some(c) => format!("did you mean `{c}`?"),
                        None => format!(
                            "a table in [executor] names a stage kind: {}",
                            registry.names().collect::<Vec<_>>().join(", ")
                        ),
                    };
                    errors.push(Diagnostic::at_with_help(
                        &e.key_loc,
                        format!("[executor.{key}]: no stage kind `{key}`"),
                        help,
                    ));
                    continue;
                }
                let mut r = Resources::default();
                for (rk, re) in kt.by_position() {
                    if !resource(rk, re, &mut r, errors) {
                        errors.push(unknown(re, rk, &format!("[executor.{key}]"), KIND_KEYS));
                    }
                }
                config.kinds.insert(key.to_string(), r);
            }
            _ => {
                if !resource(k, e, &mut config.resources, errors) {
                    errors.push(unknown(e, k, "[executor]", EXECUTOR_KEYS));
                }
            }
        }
    }
}

/// One of `time`, `cpus`, `memory`, `gpus` into `r`; false when `key` is none of them.
fn resource(key: &str, e: &Entry, r: &mut Resources, errors: &mut Vec<Diagnostic>) -> bool {
    let loc = &e.node.loc;
    match (key, &e.node.value) {
        ("cpus", v) => r.cpus = Some(int(v, loc, key, 1, 4096, errors) as u32),
        ("gpus", v) => r.gpus = Some(int(v, loc, key, 0, 64, errors) as u32),
        ("time", Value::Str(s)) if valid_time(s) => r.time = Some(s.clone()),
        ("time", _) => errors.push(Diagnostic::at_with_help(
            loc,
            "`time` is not a Slurm time limit",
            "write it as Slurm does: \"30\" (minutes), \"2:00:00\", \"1-12:00:00\"",
        )),
        ("memory", Value::Str(s)) if valid_memory(s) => r.memory = Some(s.clone()),
        ("memory", _) => errors.push(Diagnostic::at_with_help(
            loc,
            "`memory` is not a Slurm memory size",
            "write a whole number with a unit: \"500M\", \"16G\", \"1T\"",
        )),
        _ => return false,
    }
    true
}

fn int(v: &Value, loc: &Loc, key: &str, min: i64, max: i64, errors: &mut Vec<Diagnostic>) -> i64 {
    match v {
        Value::Int(i) if (min..=max).contains(i) => *i,
        Value::Int(i) => {
            errors.push(Diagnostic::at_with_help(
                loc,
                format!("`{key}` = {i} is out of range"),
                format!("`{key}` takes {min} to {max}"),
            ));
            min
        }
        other => {
            errors.push(Diagnostic::at(
                loc,
                format!("`{key}` must be an integer, found {}", other.type_name()),
            ));
            min
        }
    }
}

/// A partition or account name: passed to sbatch as one argument.
fn word(s: &str, loc: &Loc, key: &str, errors: &mut Vec<Diagnostic>) -> String {
    if s.is_empty()
        || !s.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | ','))
    {
        errors.push(Diagnostic::at_with_help(
            loc,
            format!("`{key}` is not a Slurm name"),
            "letters, digits, `-`, `_`, `.` (`,` between several partitions)",
        ));
    }
    s.to_string()
}

/// Slurm's time formats: M, M:S, H:M:S, D-H, D-H:M, D-H:M:S ("0": no limit).
fn valid_time(s: &str) -> bool {
    let num = |p: &str| !p.is_empty() && p.len() <= 5 && p.bytes().all(|b| b.is_ascii_digit());
    let (days, rest) = match s.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, s),
    };
    let parts: Vec<&str> = rest.split(':').collect();
    days.is_none_or(num) && (1..=3).contains(&parts.len()) && parts.iter().all(|p| num(p))
}

fn valid_memory(s: &str) -> bool {
    let digits = s.trim_end_matches(['K', 'M', 'G', 'T']);
    !digits.is_empty()
        && s.len() - digits.len() <= 1
        && digits.bytes().all(|b| b.is_ascii_digit())
        && digits.parse::<u64>().is_ok_and(|n| n > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// README's "On a cluster" example, read with the real stage kinds.
    #[test]
    fn the_readme_example_is_a_valid_config() {
        let readme = include_str!("../../README.md");
        let block = readme
            .split("```toml\n# don.toml\n")
            .nth(1)
            .and_then(|r| r.split("```").next())
            .expect("README has a don.toml block");
        let (_, table) =
            crate::spec::parse_file(Path::new("README.md"), block.to_string()).expect("TOML");
        let c = parse(&table, &crate::stages::registry()).unwrap_or_else(|d| {
            panic!("{}", d.iter().map(|d| d.rendered.clone()).collect::<Vec<_>>().join("\n"))
        });
        assert_eq!(
            (c.partition.as_deref(), c.account.as_deref(), c.max_jobs),
            (Some("gpu"), Some("lab"), 32)
        );
        let train = c.resources_for("train");
        assert_eq!(
            train,
            Resources {
                time: Some("12:00:00".into()),
                cpus: Some(8),
                memory: Some("32G".into()),
                gpus: Some(1)
            }
        );
        assert_eq!(
            c.resources_for("fuse"),
            Resources {
                time: Some("2:00:00".into()),
                cpus: Some(4),
                memory: Some("16G".into()),
                gpus: None
            }
        );
        assert_eq!(c.resources_for("collect").cpus, Some(2));
    }

    #[test]
    fn slurm_time_and_memory_forms() {
        for t in ["30", "30:00", "2:00:00", "1-12", "1-12:30", "1-12:30:00"] {
            assert!(valid_time(t), "{t}");
        }
        for t in ["", "1h", "1:2:3:4", "-5", "1-", "x-1"] {
            assert!(!valid_time(t), "{t}");
        }
        for m in ["500M", "16G", "1T", "4096"] {
            assert!(valid_memory(m), "{m}");
        }
        for m in ["", "G", "16GB", "1.5G", "0", "-1G"] {
            assert!(!valid_memory(m), "{m}");
        }
    }
}
