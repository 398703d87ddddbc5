//! A temporary project folder with its own cache, and `don-testkit` run in
//! it as a real process; shared by the CLI-level test files.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Four `test.write` stages: a → b → c, and d alone.
pub const CHAIN: &str = r#"
[pipeline]
name = "chain"
seed = 3

[stages.a]
kind = "test.write"
text = "A"

[stages.b]
kind = "test.write"
inputs = ["a"]
text = "B"

[stages.c]
kind = "test.write"
inputs = ["b"]
text = "C"

[stages.d]
kind = "test.write"
text = "D"
"#;

pub struct Project {
    pub dir: tempfile::TempDir,
}

impl Project {
    pub fn new() -> Project {
        let p = Project { dir: tempfile::tempdir().expect("tempdir") };
        std::fs::create_dir_all(p.path().join("pipelines")).unwrap();
        std::fs::create_dir_all(p.path().join("pids")).unwrap();
        p
    }
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
    pub fn write(&self, rel: &str, text: &str) -> PathBuf {
        let p = self.path().join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }
    pub fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_don-testkit"));
        c.args(args)
            .current_dir(self.path())
            .env("DON_CACHE", self.path().join("cache"))
            .env("DON_TESTKIT_RUNS", self.path().join("runs.txt"))
            .env("DON_TESTKIT_PIDS", self.path().join("pids"))
            .stdin(Stdio::null());
        c
    }
    pub fn don(&self, args: &[&str]) -> Output {
        self.command(args).output().expect("run don-testkit")
    }
    pub fn ok(&self, args: &[&str]) -> String {
        let out = self.don(args);
        assert!(
            out.status.success(),
            "don {args:?} failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
    /// Computations so far, as "stage text" lines.
    pub fn runs(&self) -> Vec<String> {
        std::fs::read_to_string(self.path().join("runs.txt"))
            .unwrap_or_default()
            .lines()
            .map(String::from)
            .collect()
    }
    pub fn artifacts(&self) -> Vec<String> {
        let dir = self.path().join("cache/artifacts");
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .map(|d| {
                d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .filter(|n| !n.starts_with('.'))
                    .collect()
            })
            .unwrap_or_default();
        v.sort();
        v
    }
}

/// Overwrites a (read-only) file of a published artifact, as damage would.
pub fn tamper(file: &Path) {
    let mut perm = std::fs::metadata(file).unwrap().permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perm.set_readonly(false);
    std::fs::set_permissions(file, perm).unwrap();
    std::fs::write(file, "tampered").unwrap();
}

/// Flips one bit of a (read-only) file of a published artifact in place: same
/// size, same inode; with `keep_mtime` its modification time is put back, as
/// the disk's own bit rot would leave it.
pub fn flip_bit(file: &Path, offset: u64, keep_mtime: bool) {
    use std::io::{Read, Seek, SeekFrom, Write};
    let meta = std::fs::metadata(file).unwrap();
    let mut perm = meta.permissions();
    #[allow(clippy::permissions_set_readonly_false)]
    perm.set_readonly(false);
    std::fs::set_permissions(file, perm).unwrap();
    let mut f = std::fs::OpenOptions::new().read(true).write(true).open(file).unwrap();
    let mut b = [0u8];
    f.seek(SeekFrom::Start(offset)).unwrap();
    f.read_exact(&mut b).unwrap();
    b[0] ^= 1;
    f.seek(SeekFrom::Start(offset)).unwrap();
    f.write_all(&b).unwrap();
    if keep_mtime {
        f.set_modified(meta.modified().unwrap()).unwrap();
    }
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

impl Project {
    /// The published artifact of `stage`, from `don show`.
    pub fn artifact_dir(&self, pipeline: &str, stage: &str) -> PathBuf {
        PathBuf::from(self.ok(&["show", pipeline, stage]).lines().next().unwrap())
    }
    /// Runs `pipeline`, then gives `stage`'s artifact.
    pub fn artifact_dir_after_run(&self, pipeline: &str, stage: &str) -> PathBuf {
        self.don(&["run", pipeline]);
        self.artifact_dir(pipeline, stage)
    }
    /// Waits (at most 20 s) until `rel` exists in the project.
    pub fn wait_for(&self, rel: &str) {
        let t0 = Instant::now();
        while !self.path().join(rel).exists() {
            assert!(t0.elapsed() < Duration::from_secs(20), "{rel} never appeared");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
