//! `don stages [KIND]`: every kind with its inputs and params, from the
//! same definitions the parser validates against.

use super::App;
use crate::error::{Error, Result, closest};

pub fn stages(app: &App, only: Option<&str>) -> Result<()> {
    if let Some(k) = only
        && app.registry.get(k).is_none()
    {
        let help = closest(k, app.registry.names()).map_or_else(
            || format!("the kinds are: {}", app.registry.names().collect::<Vec<_>>().join(", ")),
            |c| format!("did you mean `{c}`?"),
        );
        return Err(Error::usage_with_help(format!("unknown stage kind `{k}`"), help));
    }
    let mut first = true;
    for def in app.registry.iter().filter(|d| only.is_none_or(|k| k == d.name)) {
        if !first {
            println!();
        }
        first = false;
        println!(
            "{} (v{}){}",
            def.name,
            def.version,
            if def.reads_ground_truth { "  [reads ground truth]" } else { "" }
        );
        println!("    {}", def.doc);
        if !def.inputs.is_empty() {
            println!("  inputs:");
            for s in def.inputs {
                let n = match (s.required, s.many) {
                    (true, false) => "one",
                    (true, true) => "one or more",
                    (false, false) => "optional",
                    (false, true) => "any number",
                };
                println!(
                    "    {:<22} {n}: {}",
                    if s.takes_any_kind() { "any kind" } else { s.kind },
                    s.doc
                );
            }
        }
        let fields = (def.params)();
        if !fields.is_empty() {
            println!("  params:");
            for f in fields {
                let range = f.range.map_or(String::new(), |r| format!(", within {r}"));
                println!("    {:<22} {}{range} = {}", f.name, f.ty, f.default);
                if !f.doc.is_empty() {
                    println!("    {:<22} {}", "", f.doc);
                }
            }
        }
    }
    Ok(())
}
