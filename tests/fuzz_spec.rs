//! The spec parser and validator never panic, whatever the bytes: real
//! declarations mutated (bytes flipped, spans cut or doubled, TOML fragments
//! and awkward values spliced in) and arbitrary bytes. A bounded number of
//! cases runs with the tests; `DON_FUZZ_CASES=1000000 cargo test -p don
//! --test fuzz_spec -- --nocapture` runs more by hand. Cases are seeded, so
//! a failure names the case that reproduces it (`DON_FUZZ_SEED`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};

const FRAGMENTS: &[&str] = &[
    "[",
    "]",
    "[[",
    "]]",
    "=",
    "\"",
    "'",
    "'''",
    "\"\"\"",
    "{",
    "}",
    ",",
    ".",
    "\n",
    "#",
    "\\",
    "\\u00e9",
    "\u{0}",
    "\u{feff}",
    "[stages.x]\nkind = \"collect\"\n",
    "[stages.y]\nkind = \"train\"\ninputs = [\"x\"]\n",
    "inputs = [\"x\", \"x\"]",
    "[suite]\nname = \"s\"\nbase = \"p.toml\"\n",
    "[variants.v]\n",
    "x.kind = \"fuse\"",
    "pipeline.seed = -1",
    "nan",
    "inf",
    "-inf",
    "-0",
    "1e400",
    "0x7fffffffffffffff",
    "18446744073709551616",
    "-9223372036854775809",
    "1e-400",
    "1979-05-27T07:32:00Z",
    "true",
    "[1, \"a\"]",
    "{ a = 1 }",
    "[[stages.z]]",
    "kind = 3",
    "seed = 1.5",
    "name = \"..\"",
    "mixture = { single_object_within_scene = -1 }",
    "objects = []",
    "depth_range_m = [2, 1]",
    "scene_objects = [[]]",
];

fn seeds() -> Vec<String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    for dir in ["pipelines", "experiments"] {
        let mut files: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        files.sort();
        out.extend(files.iter().map(|f| std::fs::read_to_string(f).unwrap()));
    }
    assert!(out.len() >= 5, "the shipped declarations are the corpus");
    out
}

fn mutate(seed: &str, rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut b = seed.as_bytes().to_vec();
    for _ in 0..rng.random_range(1..=6) {
        let at = rng.random_range(0..=b.len());
        match rng.random_range(0..6) {
            0 if !b.is_empty() => {
                let i = rng.random_range(0..b.len());
                b[i] = rng.random();
            }
            1 => {
                let end = (at + rng.random_range(0..40)).min(b.len());
                b.drain(at..end);
            }
            2 => {
                let end = (at + rng.random_range(0..80)).min(b.len());
                let copy = b[at..end].to_vec();
                b.splice(at..at, copy);
            }
            3 => b.truncate(at),
            _ => {
                let f = FRAGMENTS[rng.random_range(0..FRAGMENTS.len())];
                b.splice(at..at, f.bytes());
            }
        }
    }
    b
}

/// Everything `don` does with a declaration before running it (a pipeline
/// from memory; a suite from a file, as it reads its base beside it).
fn load(dir: &Path, bytes: &[u8], registry: &don::kind::Registry) {
    let file = dir.join("case.toml");
    let Ok(text) = std::str::from_utf8(bytes) else {
        std::fs::write(&file, bytes).unwrap();
        let _ = don::spec::load_pipeline(&file, registry);
        return;
    };
    if don::spec::is_suite(text) {
        std::fs::write(&file, bytes).unwrap();
        let _ = don::spec::load_suite(&file, registry);
    } else if let Ok((source, table)) = don::spec::parse_file(&file, text.to_string()) {
        let whole = don::spec::Loc { file: source, span: 0..0 };
        let _ = don::spec::pipeline_from_table(&table, &whole, None, registry);
    }
}

#[test]
fn the_parser_never_panics() {
    let cases: u64 =
        std::env::var("DON_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(2000);
    let first: u64 = std::env::var("DON_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let registry = don::stages::registry();
    let corpus = seeds();
    let dir = tempfile::tempdir().unwrap();
    // A base for mutated suites to find.
    std::fs::write(dir.path().join("p.toml"), &corpus[0]).unwrap();
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let t0 = std::time::Instant::now();
    for case in first..first + cases {
        let mut rng = ChaCha8Rng::seed_from_u64(case);
        let bytes = if rng.random_bool(0.1) {
            (0..rng.random_range(0..300)).map(|_| rng.random()).collect()
        } else {
            mutate(&corpus[rng.random_range(0..corpus.len())], &mut rng)
        };
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            load(dir.path(), &bytes, &registry)
        }))
        .is_err()
        {
            std::panic::set_hook(hook);
            load(dir.path(), &bytes, &registry); // again, with its message
            panic!(
                "case {case} panicked (DON_FUZZ_SEED={case} DON_FUZZ_CASES=1): {:?}",
                String::from_utf8_lossy(&bytes)
            );
        }
    }
    std::panic::set_hook(hook);
    eprintln!("{cases} cases from seed {first}, no panic, {:.1} s", t0.elapsed().as_secs_f64());
}
