//! Grasp trials without a model, for timing and the machinery alone, as the grasp stage runs
//! them: the descriptor images are the views' own RGB (so the "descriptor" method matches a
//! colour, a weak baseline), beside the oracle and random points.
//! `cargo run --release -p don-worker --example grasp_trials -- [--set PARAM=VALUE]…
//! [--reference R,G,B] [--sheets DIR]`: every param the grasp stage declares, at the stage's
//! default unless set (`--set object=shoe_0 --set keypoint=heel`, `--set second_look=none`,
//! `--set 'trial_objects=["shoe_0","shoe_1"]'`; `don stages grasp` lists them), checked as a
//! pipeline's are; the trial scenes and their setup are the stage's own
//! (`stages::grasp::run::{trial_specs, trial_setup}`).

#[path = "../../../src/stages/mod.rs"]
#[allow(dead_code)]
mod stages;

use clap::Parser;
use don::kind::{ParamFields, Params};
use don_eval::metrics::Descriptors;
use don_grasp::trials::run_trials;
use stages::grasp::GraspParams;
use stages::grasp::run::{trial_setup, trial_specs};

#[derive(Parser)]
#[command(
    about = "Grasp trials with the views' colour as descriptors, with the grasp stage's params"
)]
struct Args {
    /// A grasp param, PARAM=VALUE (the value as JSON; a bare word is a string); repeat as needed.
    #[arg(long = "set", value_name = "PARAM=VALUE")]
    set: Vec<String>,
    /// The colour the "descriptor" method matches (RGB, 0–1).
    #[arg(long, value_delimiter = ',', default_values_t = [0.5f32, 0.2, 0.1])]
    reference: Vec<f32>,
    /// The trial views' size (the stage takes the reference scene's).
    #[arg(long, default_value_t = 320)]
    width: u32,
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// The pipeline seed the trial scenes derive from, and the trials' own seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Scenes run at once (the stage runs as many as it holds threads).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Writes each trial's contact sheet here, headed by a blank tile.
    #[arg(long)]
    sheets: Option<std::path::PathBuf>,
}

/// The stage's params with `--set`'s, each checked against its declaration (type, range),
/// then the stage's own validation.
fn params(set: &[String]) -> anyhow::Result<GraspParams> {
    let mut table = serde_json::Map::new();
    for kv in set {
        let (k, v) =
            kv.split_once('=').ok_or_else(|| anyhow::anyhow!("--set {kv}: PARAM=VALUE"))?;
        let v = serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.into()));
        table.insert(k.to_string(), v);
    }
    let fields = GraspParams::fields();
    for (k, v) in &table {
        let f = fields.iter().find(|f| f.name == k.as_str()).ok_or_else(|| {
            let names: Vec<&str> = fields.iter().map(|f| f.name).collect();
            anyhow::anyhow!("no grasp param {k}; the params are: {}", names.join(", "))
        })?;
        (f.check)(v).map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
        if let Some((r, x)) = f.range.and_then(|r| Some((r, r.violation(v)?))) {
            anyhow::bail!("{k}: {x} is outside {r}");
        }
    }
    let p: GraspParams = serde_json::from_value(serde_json::Value::Object(table))?;
    p.validate().map_err(|e| anyhow::anyhow!("{}: {}", e.field.unwrap_or("grasp"), e.message))?;
    Ok(p)
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let p = params(&args.set)?;
    let n = p.trials;
    let specs = trial_specs(&p, args.width, args.height, args.seed);
    let sheets = args.sheets.map(|dir| {
        std::fs::create_dir_all(&dir).ok();
        let image = don_chart::RgbImage::filled(160, 120, [255; 3]);
        (dir, don_chart::Tile { caption: "no reference (colour matching)".into(), image })
    });
    let setup = trial_setup(&p, &args.reference, args.seed, sheets);
    let mut describe = |rgb: &[u8], w: u32, h: u32| {
        Ok(Descriptors::new(w, h, 3, rgb.iter().map(|&c| c as f32 / 255.0).collect()))
    };
    let t0 = std::time::Instant::now();
    let rows = run_trials(&specs, &setup, args.threads, &mut describe, &mut |d, t| {
        eprintln!("trial {d}/{t}: {:.1} s", t0.elapsed().as_secs_f64())
    })?;
    for r in &rows {
        println!(
            "{} {} reachable {} success {} found {} planned {} pinched {} opening {:.3} width {:.3} rise {:.3} held {} on_target {} error {:.3} contact {:.3} pads {:.3},{:.3} moved approach {:.3} close {:.3} lift {:.3} tilt {:.0} antipodal {:.2} views {} truth {:.3},{:.3},{:.3}",
            r.trial,
            r.method,
            r.reachable,
            r.success,
            r.match_found,
            r.planned,
            r.pinched,
            r.opening_m,
            r.closed_width_m,
            r.rise_m,
            r.held,
            r.on_target,
            r.error_m,
            r.contact_distance_m,
            r.pad_distance_m[0],
            r.pad_distance_m[1],
            r.approach_shift_m,
            r.close_shift_m,
            r.lift_slip_m,
            r.tilt_deg,
            r.antipodal,
            r.views,
            r.truth[0],
            r.truth[1],
            r.truth[2]
        );
    }
    println!("{}", serde_json::to_string_pretty(&don_grasp::trials::summarize_reach(&rows))?);
    println!("{:.2} s per trial (3 methods)", t0.elapsed().as_secs_f64() / n as f64);
    Ok(())
}
