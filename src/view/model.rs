//! What the page shows, as JSON: every stage's state in `don status`'s
//! words, its provenance and pictures, whether it has training rows (its
//! artifact's `steps.csv`, or, while stale, live rows in its scratch folder
//! and who computes it); for a suite, its comparison table; 16-bit PNGs made
//! visible; the true match of an explorer click from the described scenes' gt/.

use super::Viewer;
use crate::cache::{Cache, Index};
use crate::engine::{Freshness, Graph, explain, freshness};
use serde_json::{Value, json};
use std::path::Path;

/// Folders holding one file per frame: the page shows the first of each.
const PER_FRAME: [&str; 5] = ["images", "rendered_images", "image_masks", "descriptors", "matches"];

pub fn pipeline_json(v: &Viewer) -> crate::error::Result<Value> {
    let suite = if crate::cli::is_suite(&crate::spec::read_declaration(&v.file)?) { Some(crate::spec::load_suite(&v.file, &v.registry)?) } else { None };
    let pipelines = match &suite {
        Some(s) => s.variants.iter().map(|variant| variant.pipeline.clone()).collect(),
        None => vec![crate::spec::load_pipeline(&v.file, &v.registry)?],
    };
    let graph = Graph::build(pipelines, &v.registry);
    let fresh = freshness(&graph, &v.cache);
    let index = Index::open(&v.cache).ok();
    let mut pipelines = Vec::new();
    for (pi, p) in graph.pipelines.iter().enumerate() {
        let mut stages = Vec::new();
        for s in &p.stages {
            let id = graph.by_stage[&(pi, s.name.clone())];
            let node = &graph.nodes[id];
            let mut e = json!({ "name": s.name, "kind": s.kind, "inputs": s.inputs, "params": node.params, "shared_by": node.uses.len() });
            match &fresh[id] {
                Freshness::Fresh(prov) => {
                    let dir = v.cache.artifact_path(&prov.key);
                    e["status"] = json!("fresh");
                    e["provenance"] = serde_json::to_value(prov).unwrap_or(Value::Null);
                    e["pictures"] = json!(pictures(&dir));
                    e["meshes"] = json!(meshes(&dir));
                    e["descriptors"] = json!(dir.join("descriptors/index.json").is_file());
                    e["headline"] = json!(std::fs::read_to_string(dir.join("headline.txt")).ok());
                    e["steps"] = json!(dir.join("steps.csv").is_file());
                }
                Freshness::Stale(key) => {
                    e["status"] = json!("stale");
                    e["why"] = json!(explain(&graph, &fresh, node, pi, &s.name, index.as_ref()));
                    // Its key once its inputs are published: someone may be computing it, its rows coming in.
                    if !key.is_empty() {
                        e["key"] = json!(key);
                        e["computing"] = json!(v.cache.computing(key).map(|h| format!("pid {} on {}", h.pid, h.host)));
                        e["live"] = json!(v.cache.scratch_path(key).join(crate::kind::LIVE_STEPS).is_file());
                    }
                }
            }
            stages.push(e);
        }
        pipelines.push(json!({ "name": p.name, "stages": stages }));
    }
    let suite = suite.map(|suite| {
        let published = |pi: usize, stage: &str| match &fresh[graph.by_stage[&(pi, stage.to_string())]] {
            Freshness::Fresh(p) => Some(p.clone()),
            Freshness::Stale(_) => None,
        };
        // The table `don suite` writes, from the same artifacts, by the same code.
        let (table, error) = match crate::cli::suite::comparison(&suite, &v.cache, published).map(|c| c.table()) {
            Some(Ok(t)) => (serde_json::to_value(t).unwrap_or(Value::Null), Value::Null),
            Some(Err(e)) => (Value::Null, json!(format!("{e:#}"))),
            None => (Value::Null, Value::Null),
        };
        let variants: Vec<Value> = suite.variants.iter().map(|variant| json!({ "name": variant.name, "pipeline": variant.pipeline.name })).collect();
        json!({ "name": suite.name, "compare": suite.compare, "variants": variants, "table": table, "error": error })
    });
    Ok(json!({ "file": v.file.display().to_string(), "pipelines": pipelines, "suite": suite }))
}

/// PNGs worth a look, relative to the artifact: every one outside per-frame
/// folders and gt/, and the first of each per-frame folder; `grey16` ones
/// are served through `png8`.
fn pictures(dir: &Path) -> Vec<Value> {
    fn walk(dir: &Path, rel: &str, out: &mut Vec<Value>) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        let mut entries: Vec<_> = rd.filter_map(|e| e.ok()).collect();
        entries.sort_by_key(|e| e.file_name());
        let per_frame = PER_FRAME.iter().any(|f| rel.ends_with(f));
        let mut took_one = false;
        for e in entries {
            let name = e.file_name().to_string_lossy().into_owned();
            let r = if rel.is_empty() { name.clone() } else { format!("{rel}/{name}") };
            let path = e.path();
            if path.is_dir() {
                if name != "gt" && name != ".don" && out.len() < 60 {
                    walk(&path, &r, out);
                }
            } else if name.ends_with(".png") && !(per_frame && took_one) {
                took_one = true;
                out.push(json!({ "rel": r, "grey16": is_grey16(&path) }));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, "", &mut out);
    out
}

/// `mesh.ply` files (fuse's, one per scene), relative to the artifact, the first 16.
fn meshes(dir: &Path) -> Vec<String> {
    let mut out: Vec<String> = ["mesh.ply".to_string()].into_iter().filter(|r| dir.join(r).is_file()).collect();
    if let Ok(rd) = std::fs::read_dir(dir.join("scenes")) {
        let mut names: Vec<String> = rd.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        out.extend(names.into_iter().map(|n| format!("scenes/{n}/mesh.ply")).filter(|r| dir.join(r).is_file()).take(16));
    }
    out
}

fn is_grey16(p: &Path) -> bool {
    let Ok(f) = std::fs::File::open(p) else { return false };
    png::Decoder::new(std::io::BufReader::new(f)).read_info().is_ok_and(|r| r.info().color_type == png::ColorType::Grayscale && r.info().bit_depth == png::BitDepth::Sixteen)
}

/// An 8-bit grey PNG of a 16-bit one, stretched over its non-zero range.
pub fn visible_png(path: &Path) -> anyhow::Result<Vec<u8>> {
    let img = don_geometry::image::read_png_u16(path)?;
    let (lo, hi) = img.data.iter().filter(|&&v| v > 0).fold((u16::MAX, 0u16), |(l, h), &v| (l.min(v), h.max(v)));
    let span = (hi.saturating_sub(lo)).max(1) as f32;
    let grey: Vec<u8> = img.data.iter().map(|&v| if v == 0 { 0 } else { (40.0 + 215.0 * (v - lo) as f32 / span) as u8 }).collect();
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&grey)?;
    }
    Ok(out)
}

/// Where pixel (x, y) of described frame `a` truly is in described frame `b`
/// (`don_dataset::truth::exact_match`, evaluate's 3 mm), from the gt/ of the
/// collect artifact the describe stage read; none without gt/ (imported scenes).
pub fn true_match(cache: &Cache, key: &str, a: usize, b: usize, x: u32, y: u32) -> Option<Value> {
    let dir = cache.artifact_path(key);
    super::artifact_file(cache, key, "descriptors/index.json")?;
    let index: Value = serde_json::from_slice(&std::fs::read(dir.join("descriptors/index.json")).ok()?).ok()?;
    let prov: crate::cache::Provenance = serde_json::from_slice(&std::fs::read(dir.join(".don/provenance.json")).ok()?).ok()?;
    let scenes = cache.artifact_path(&prov.inputs.iter().find(|i| i.kind == "collect")?.key);
    let frame = |i: usize| -> Option<(u64, usize)> {
        let f = index["frames"].get(i)?;
        Some((f["scene"].as_u64()?, f["frame"].as_u64()? as usize))
    };
    let ((sa, fa), (sb, fb)) = (frame(a)?, frame(b)?);
    let open = |s: u64| -> Option<don_dataset::truth::SceneTruth> {
        let root = scenes.join(don_dataset::scene::names::scene_dir(s));
        let scene = don_dataset::scene::Scene::open(&root).ok()?;
        don_dataset::truth::SceneTruth::open(&root.join("gt"), scene.camera).ok()
    };
    let (ta, tb) = (open(sa)?, open(sb)?);
    if x >= ta.camera.width || y >= ta.camera.height {
        return None;
    }
    let m = don_dataset::truth::exact_match(&ta, &ta.frame(fa).ok()?, y * ta.camera.width + x, &tb, &tb.frame(fb).ok()?, 0.003);
    Some(match m {
        Some(p) => json!({ "x": p % tb.camera.width, "y": p / tb.camera.width }),
        None => json!({ "x": null, "y": null, "why": "not visible in that frame" }),
    })
}
