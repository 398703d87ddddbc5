//! What the page shows, as JSON: every stage's state in `don status`'s
//! words, its provenance and pictures, whether it has training rows (its
//! artifact's `steps.csv`, or, while stale, live rows in its scratch folder
//! and who computes it); for a suite, its comparison table; 16-bit PNGs made
//! visible; the true match of an explorer click from the described scenes' gt/.

use super::Viewer;
use crate::cache::{Cache, GROUND_TRUTH_DIR, Index, META_DIR};
use crate::engine::{Freshness, Graph, explain, freshness};
use crate::kind::{HEADLINE, KindDef, Output, REPORT, Registry};
use crate::spec::Declaration;
use serde_json::{Value, json};
use std::path::Path;

/// At most this many pictures are shown on a stage's page (every one is linked).
const SHOWN: usize = 80;

pub fn pipeline_json(v: &Viewer) -> crate::error::Result<Value> {
    let (pipelines, suite) = match crate::spec::load(&v.file, &v.registry)? {
        Declaration::Suite(s) => {
            (s.variants.iter().map(|variant| variant.pipeline.clone()).collect(), Some(s))
        }
        Declaration::Pipeline(p) => (vec![p], None),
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
                    let def = &node.def;
                    // The path of a declared output the artifact holds (the page fetches it), else null.
                    let holds = |output: Output| {
                        (def.writes(output) && dir.join(output.path()).is_file())
                            .then_some(output.path())
                    };
                    let (shown, sets) = pictures(&dir, def);
                    e["pictures"] = json!(shown);
                    e["frame_sets"] = json!(sets);
                    e["tables"] = json!(tables(&dir, def));
                    e["frame_ids"] = frame_ids(&v.registry, &v.cache, prov);
                    e["meshes"] =
                        json!(if def.writes(Output::Mesh) { meshes(&dir) } else { Vec::new() });
                    e["descriptors"] = json!(holds(Output::Descriptors));
                    e["headline"] = json!(std::fs::read_to_string(dir.join(HEADLINE)).ok());
                    e["steps"] = json!(holds(Output::Steps));
                    e["summary"] = json!(holds(Output::Summary));
                }
                Freshness::Stale(key) => {
                    e["status"] = json!("stale");
                    e["why"] = json!(explain(&graph, &fresh, node, pi, &s.name, index.as_ref()));
                    // Its key once its inputs are published: someone may be computing it, its rows coming in.
                    if !key.is_empty() {
                        e["key"] = json!(key);
                        e["computing"] = json!(
                            v.cache.computing(key).map(|h| format!("pid {} on {}", h.pid, h.host))
                        );
                        e["live"] = json!(
                            v.cache.scratch_path(key).join(crate::kind::LIVE_STEPS).is_file()
                        );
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
        let (table, error) = match crate::comparison::comparison(&suite, &v.registry, &v.cache, published).map(|c| c.table()) {
            Some(Ok(t)) => (serde_json::to_value(t).unwrap_or(Value::Null), Value::Null),
            Some(Err(e)) => (Value::Null, json!(format!("{e:#}"))),
            None => (Value::Null, Value::Null),
        };
        let variants: Vec<Value> = suite.variants.iter().map(|variant| json!({ "name": variant.name, "pipeline": variant.pipeline.name })).collect();
        json!({ "name": suite.name, "compare": suite.compare, "variants": variants, "table": table, "error": error })
    });
    Ok(json!({ "file": v.file.display().to_string(), "pipelines": pipelines, "suite": suite }))
}

/// The kind of a per-frame file: its name without digits (`000003_rgb.png`: `_rgb.png`, `trial_0004.png`: `trial_.png`).
fn frame_kind(name: &str) -> String {
    name.chars().filter(|c| !c.is_ascii_digit()).collect()
}

/// PNGs worth a look, relative to the artifact (gt/ and .don/ left out):
/// every one outside per-frame folders (those the kind's outputs declare,
/// [`Output::frame_folder`]), and of each per-frame folder the first of each
/// kind, RGB first (at most [`SHOWN`] in all); and every per-frame folder's
/// PNGs and those past the shown ones, so each is one link away. `grey16`
/// ones are served through `png8` (masks in colours).
fn pictures(dir: &Path, def: &KindDef) -> (Vec<Value>, Vec<Value>) {
    fn walk(
        dir: &Path,
        rel: &str,
        frame_folders: &[&str],
        out: &mut Vec<Value>,
        sets: &mut Vec<Value>,
        more: &mut Vec<String>,
    ) {
        let Ok(rd) = std::fs::read_dir(dir) else { return };
        let mut entries: Vec<_> = rd
            .filter_map(|e| e.ok())
            .map(|e| (e.file_name().to_string_lossy().into_owned(), e.path()))
            .collect();
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        let per_frame = frame_folders.iter().any(|f| rel == *f || rel.ends_with(&format!("/{f}")));
        if per_frame {
            let pngs: Vec<&(String, std::path::PathBuf)> =
                entries.iter().filter(|(n, p)| n.ends_with(".png") && p.is_file()).collect();
            let mut kinds: Vec<String> = pngs.iter().map(|(n, _)| frame_kind(n)).collect();
            kinds.sort_by_key(|k| (!k.contains("rgb"), k.clone()));
            kinds.dedup();
            for k in kinds {
                if let Some((n, p)) = pngs.iter().find(|(n, _)| frame_kind(n) == k).copied()
                    && out.len() < SHOWN
                {
                    out.push(json!({ "rel": format!("{rel}/{n}"), "grey16": is_grey16(p) }));
                }
            }
            if !pngs.is_empty() {
                sets.push(json!({ "dir": rel, "files": pngs.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>() }));
            }
        }
        for (name, path) in &entries {
            let r = if rel.is_empty() { name.clone() } else { format!("{rel}/{name}") };
            if path.is_dir() {
                if name != GROUND_TRUTH_DIR && name != META_DIR {
                    walk(path, &r, frame_folders, out, sets, more);
                }
            } else if !per_frame && name.ends_with(".png") {
                if out.len() < SHOWN {
                    out.push(json!({ "rel": r, "grey16": is_grey16(path) }));
                } else {
                    more.push(r);
                }
            }
        }
    }
    let frame_folders: Vec<&str> = def.outputs.iter().filter_map(|o| o.frame_folder()).collect();
    let (mut out, mut sets, mut more) = (Vec::new(), Vec::new(), Vec::new());
    walk(dir, "", &frame_folders, &mut out, &mut sets, &mut more);
    // Pictures past the shown ones: one more set, named by their paths from the artifact.
    if !more.is_empty() {
        sets.push(json!({ "dir": "", "files": more }));
    }
    (out, sets)
}

/// Tables at the artifact's top: CSV files, the kind's summary and the quality report.
fn tables(dir: &Path, def: &KindDef) -> Vec<String> {
    let Ok(rd) = std::fs::read_dir(dir) else { return Vec::new() };
    let summary = def.writes(Output::Summary).then_some(Output::Summary.path());
    let is_table = |n: &str| n.ends_with(".csv") || Some(n) == summary || n == REPORT;
    let mut out: Vec<String> = rd
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| is_table(n))
        .collect();
    out.sort();
    out
}

/// The logs' own frame ids of the scenes a stage read (`source_frames.json`
/// of an import among its inputs, or it itself): `{scene: [id of frame 0, …]}`.
fn frame_ids(registry: &Registry, cache: &Cache, prov: &crate::cache::Provenance) -> Value {
    let mut out = serde_json::Map::new();
    let scenes = std::iter::once((prov.kind.as_str(), &prov.key))
        .chain(prov.inputs.iter().map(|i| (i.kind.as_str(), &i.key)))
        .filter(|(kind, _)| writes_scenes(registry, kind));
    for (_, key) in scenes {
        let Ok(rd) = std::fs::read_dir(cache.artifact_path(key).join(Output::Scenes.path())) else {
            continue;
        };
        for e in rd.filter_map(|e| e.ok()) {
            let Ok(bytes) = std::fs::read(e.path().join(don_import::SOURCE_FRAMES)) else {
                continue;
            };
            let (Ok(v), Ok(scene)) = (
                serde_json::from_slice::<Value>(&bytes),
                e.file_name().to_string_lossy().parse::<u64>(),
            ) else {
                continue;
            };
            out.insert(scene.to_string(), v["ids"].clone());
        }
    }
    Value::Object(out)
}

/// Whether artifacts of `kind` hold scene folders (collect's, import's).
fn writes_scenes(registry: &Registry, kind: &str) -> bool {
    registry.get(kind).is_some_and(|d| d.writes(Output::Scenes))
}

/// The per-scene meshes (fuse's), relative to the artifact, the first 16.
fn meshes(dir: &Path) -> Vec<String> {
    let (scenes, mesh) = (Output::Scenes.path(), Output::Mesh.path());
    let Ok(rd) = std::fs::read_dir(dir.join(scenes)) else { return Vec::new() };
    let mut names: Vec<String> =
        rd.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
        .into_iter()
        .map(|n| format!("{scenes}/{n}/{mesh}"))
        .filter(|r| dir.join(r).is_file())
        .take(16)
        .collect()
}

fn is_grey16(p: &Path) -> bool {
    let Ok(f) = std::fs::File::open(p) else { return false };
    png::Decoder::new(std::io::BufReader::new(f)).read_info().is_ok_and(|r| {
        r.info().color_type == png::ColorType::Grayscale
            && r.info().bit_depth == png::BitDepth::Sixteen
    })
}

/// Object ids of masks: bright, apart from each other and from black (0, background).
const MASK_COLOURS: [[u8; 3]; 8] = [
    [255, 221, 0],
    [0, 200, 255],
    [255, 64, 160],
    [64, 255, 96],
    [255, 128, 0],
    [160, 96, 255],
    [255, 255, 255],
    [0, 255, 200],
];

/// An 8-bit PNG of a 16-bit one: a mask (`*_mask.png`) with each object id
/// in its own colour on black; anything else grey, stretched over its
/// non-zero range (0, "nothing", black).
pub fn visible_png(path: &Path) -> anyhow::Result<Vec<u8>> {
    let img = don_geometry::image::read_png_u16(path)?;
    let mask = path
        .file_name()
        .is_some_and(|n| n.to_string_lossy().ends_with(don_dataset::scene::names::MASK_SUFFIX));
    let (color, bytes): (png::ColorType, Vec<u8>) = if mask {
        (
            png::ColorType::Rgb,
            img.data
                .iter()
                .flat_map(|&v| {
                    if v == 0 {
                        [0, 0, 0]
                    } else {
                        MASK_COLOURS[(v as usize - 1) % MASK_COLOURS.len()]
                    }
                })
                .collect(),
        )
    } else {
        let (lo, hi) = img
            .data
            .iter()
            .filter(|&&v| v > 0)
            .fold((u16::MAX, 0u16), |(l, h), &v| (l.min(v), h.max(v)));
        let span = (hi.saturating_sub(lo)).max(1) as f32;
        (
            png::ColorType::Grayscale,
            img.data
                .iter()
                .map(|&v| if v == 0 { 0 } else { (40.0 + 215.0 * (v - lo) as f32 / span) as u8 })
                .collect(),
        )
    };
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, img.width, img.height);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(&bytes)?;
    }
    Ok(out)
}

/// Where pixel (x, y) of described frame `a` truly is in described frame `b`
/// (`don_dataset::truth::exact_match`, evaluate's 3 mm), from the gt/ of the
/// collect artifact the describe stage read; none without gt/ (imported scenes).
pub fn true_match(
    registry: &Registry,
    cache: &Cache,
    key: &str,
    a: usize,
    b: usize,
    x: u32,
    y: u32,
) -> Option<Value> {
    let index_file = super::artifact_file(cache, key, Output::Descriptors.path())?;
    let index: Value = serde_json::from_slice(&std::fs::read(index_file).ok()?).ok()?;
    let prov = cache.read_provenance(key).ok()?;
    let scenes =
        cache.artifact_path(&prov.inputs.iter().find(|i| writes_scenes(registry, &i.kind))?.key);
    let frame = |i: usize| -> Option<(u64, usize)> {
        let f = index["frames"].get(i)?;
        Some((f["scene"].as_u64()?, f["frame"].as_u64()? as usize))
    };
    let ((sa, fa), (sb, fb)) = (frame(a)?, frame(b)?);
    let open = |s: u64| -> Option<don_dataset::truth::SceneTruth> {
        let root = scenes.join(don_dataset::scene::names::scene_dir(s));
        let scene = don_dataset::scene::Scene::open(&root).ok()?;
        don_dataset::truth::SceneTruth::open(&root.join(GROUND_TRUTH_DIR), scene.camera).ok()
    };
    let (ta, tb) = (open(sa)?, open(sb)?);
    if x >= ta.camera.width || y >= ta.camera.height {
        return None;
    }
    let m = don_dataset::truth::exact_match(
        &ta,
        &ta.frame(fa).ok()?,
        y * ta.camera.width + x,
        &tb,
        &tb.frame(fb).ok()?,
        0.003,
    );
    Some(match m {
        Some(p) => json!({ "x": p % tb.camera.width, "y": p / tb.camera.width }),
        None => json!({ "x": null, "y": null, "why": "not visible in that frame" }),
    })
}
