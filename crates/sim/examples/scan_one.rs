//! Scans one scene: `cargo run -p don-sim --example scan_one -- OUT_DIR obj1,obj2 [frames] [seed]`
fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let out = a.get(1).map(String::as_str).unwrap_or("/tmp/don-scene");
    let objs: Vec<don_vocab::Object> = match a.get(2) {
        Some(s) => s.split(',').map(str::parse).collect::<Result<_, _>>()?,
        None => vec![don_vocab::Object::Caterpillar],
    };
    let mut spec = don_sim::ScanSpec::new(&objs);
    spec.frames = a.get(3).and_then(|s| s.parse().ok()).unwrap_or(60);
    spec.seed = a.get(4).and_then(|s| s.parse().ok()).unwrap_or(0);
    let t = std::time::Instant::now();
    let s = don_sim::scan_scene(&spec, std::path::Path::new(out), &mut |_, _| {})?;
    println!("{:.2} s: {}", t.elapsed().as_secs_f64(), serde_json::to_string(&s)?);
    Ok(())
}
