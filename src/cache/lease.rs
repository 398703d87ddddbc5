//! Per-key locks that hold across machines sharing one cache folder (NFS,
//! Lustre, …), where flock may be missing or silently local.
//!
//! A lock is a *lease*: `locks/KEY.lock`, created with O_EXCL (which network
//! file systems do honour), holding who took it (host, the machine's boot id
//! and pid namespace, pid, the pid's start time, a random nonce). Its holder
//! touches the file's mtime every [`HEARTBEAT`]. Another process judges it
//! - when the holder is on its own machine (same host, boot and pid
//!   namespace, so the pid means the same process): stale exactly when that
//!   process is gone or the pid now names a process started at another
//!   time; a live local holder is waited for however long it takes, as
//!   flock would;
//! - otherwise: stale once it has watched the mtime stay the same for the
//!   stale period (`DON_LEASE_STALE_S`, default 60 s). Only *changes* of the
//!   mtime are compared, by the watcher's own clock, so clocks of different
//!   machines never need to agree.
//!
//! A stale lease is stolen under a second O_EXCL file, `locks/KEY.steal`, so
//! that two processes finding the same stale lease cannot both delete it and
//! one of them delete the other's new lease. A steal file left by a stealer
//! that died is itself judged by the same rules. ARCHITECTURE.md
//! ("Shared cache") lists the failure cases.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

/// How often a holder refreshes its lease.
pub const HEARTBEAT: Duration = Duration::from_secs(5);
/// How often a waiter looks again (and at its cancel flag).
const POLL: Duration = Duration::from_millis(25);
const DEFAULT_STALE: Duration = Duration::from_secs(60);

/// What a lease file says about its holder.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Holder {
    pub host: String,
    /// Boot id and pid namespace: two containers may share a host name.
    #[serde(default)]
    pub machine: String,
    pub pid: u32,
    /// The process's start time in clock ticks since boot (`/proc/PID/stat`), against pid reuse.
    pub started: u64,
    pub nonce: u64,
}

impl Holder {
    fn me() -> Holder {
        let pid = std::process::id();
        Holder {
            host: hostname(),
            machine: machine(),
            pid,
            started: process_start(pid).unwrap_or(0),
            nonce: rand::random(),
        }
    }

    /// On this machine, where its pid can be asked about.
    fn here(&self) -> bool {
        self.host == hostname() && self.machine == machine()
    }

    /// Known dead: on this machine, and its process is gone or is another one.
    fn dead_here(&self) -> bool {
        self.here() && process_start(self.pid) != Some(self.started)
    }
}

/// A held lease; released on drop. Its heartbeat thread keeps it fresh.
pub struct Lease {
    path: PathBuf,
    holder: Holder,
    stop: Option<mpsc::Sender<()>>,
    beat: Option<std::thread::JoinHandle<()>>,
}

impl Lease {
    /// Whether the lease file is still this holder's (it may have been
    /// stolen if this process stalled past the stale period).
    pub fn still_held(&self) -> bool {
        read_holder(&self.path).is_some_and(|h| h == self.holder)
    }

    pub fn holder(&self) -> &Holder {
        &self.holder
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(t) = self.beat.take() {
            let _ = t.join();
        }
        if self.still_held() {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// The stale period: `DON_LEASE_STALE_S` seconds (fractions allowed), default 60.
pub fn stale_after() -> Duration {
    std::env::var("DON_LEASE_STALE_S")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .map_or(DEFAULT_STALE, Duration::from_secs_f64)
}

/// Take the lease at `path`, calling `waiting` once if someone else holds it.
/// Polls, so `cancel` ends the wait at once with [`Error::Interrupted`].
/// How long a lease file without a holder in it is waited for (see [`Watch::is_stale`]).
const HOLDERLESS_STALE: Duration = Duration::from_secs(3);

pub fn acquire(path: &Path, waiting: impl FnOnce(), cancel: &AtomicBool) -> Result<Lease> {
    let me = Holder::me();
    let steal = path.with_extension("steal");
    let mut waiting = Some(waiting);
    let mut watch = Watch::default();
    let mut steal_watch = Watch::default();
    loop {
        match create_exclusive(path, &me) {
            Ok(true) => return Ok(start_heartbeat(path, me)),
            Ok(false) => {}
            Err(e) => return Err(Error::cache(path, format!("cannot create the lock: {e}"))),
        }
        if watch.is_stale(path) {
            // Only one process steals a given stale lease.
            match create_exclusive(&steal, &me) {
                Ok(true) => {
                    // Still the lease judged stale (not a new holder's)?
                    if read_holder(path).as_ref() == watch.holder.as_ref() {
                        let _ = std::fs::remove_file(path);
                    }
                    let _ = std::fs::remove_file(&steal);
                    watch = Watch::default();
                    continue;
                }
                Ok(false) => {
                    if steal_watch.is_stale(&steal) {
                        let _ = std::fs::remove_file(&steal);
                        steal_watch = Watch::default();
                    }
                }
                Err(e) => return Err(Error::cache(&steal, format!("cannot create: {e}"))),
            }
        }
        if let Some(w) = waiting.take() {
            w();
        }
        if cancel.load(Ordering::SeqCst) {
            return Err(Error::Interrupted);
        }
        std::thread::sleep(POLL);
    }
}

/// The holder of the lease at `path`, if one is there and not stale by
/// what can be told at once (a dead process on this host). For gc, which
/// must not delete a live holder's build.
pub fn live_holder(path: &Path) -> Option<Holder> {
    read_holder(path).filter(|h| !h.dead_here())
}

/// What a waiter has seen of one lease file.
#[derive(Default)]
struct Watch {
    holder: Option<Holder>,
    mtime: Option<SystemTime>,
    since: Option<Instant>,
}

impl Watch {
    fn is_stale(&mut self, path: &Path) -> bool {
        let holder = read_holder(path);
        let mtime = std::fs::metadata(path).and_then(|m| m.modified()).ok();
        if holder.is_none() && mtime.is_none() {
            // Gone: the next exclusive create will tell.
            *self = Watch::default();
            return false;
        }
        if holder.is_some() && holder != self.holder || mtime != self.mtime {
            *self = Watch { holder: holder.clone(), mtime, since: Some(Instant::now()) };
        }
        match &holder {
            Some(h) if h.here() => h.dead_here(),
            // Another machine's: by its heartbeat.
            Some(_) => self.since.is_some_and(|t| t.elapsed() >= stale_after()),
            // No holder in it: one being written (create and write take milliseconds), or one
            // that never will be (a creator that died at once, or an empty lock file of the
            // flock-based caches before leases), stale once it stays so for a few seconds.
            None => self.since.is_some_and(|t| t.elapsed() >= stale_after().min(HOLDERLESS_STALE)),
        }
    }
}

/// Create `path` only if it does not exist, with `holder` in it.
fn create_exclusive(path: &Path, holder: &Holder) -> std::io::Result<bool> {
    use std::io::Write;
    match std::fs::OpenOptions::new().write(true).create_new(true).open(path) {
        Ok(mut f) => {
            f.write_all(&serde_json::to_vec(holder).expect("json"))?;
            f.sync_all()?;
            Ok(true)
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
        Err(e) => Err(e),
    }
}

fn read_holder(path: &Path) -> Option<Holder> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

fn start_heartbeat(path: &Path, holder: Holder) -> Lease {
    let (tx, rx) = mpsc::channel::<()>();
    let p = path.to_path_buf();
    let beat = std::thread::spawn(move || {
        while let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(HEARTBEAT) {
            if let Ok(f) = std::fs::File::options().write(true).open(&p) {
                let _ = f.set_modified(SystemTime::now());
            }
        }
    });
    Lease { path: path.to_path_buf(), holder, stop: Some(tx), beat: Some(beat) }
}

/// This machine's name, as leases and build folders record it.
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates within it.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|b| *b == 0).unwrap_or(buf.len());
    if ok && end > 0 {
        String::from_utf8_lossy(&buf[..end]).into_owned()
    } else {
        "unknown-host".into()
    }
}

/// This kernel's boot and this process's pid namespace: what makes a pid
/// mean one process.
fn machine() -> String {
    let boot = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").unwrap_or_default();
    let ns = std::fs::read_link("/proc/self/ns/pid")
        .map(|l| l.to_string_lossy().into_owned())
        .unwrap_or_default();
    format!("{} {ns}", boot.trim())
}

/// Start time of process `pid` (clock ticks since boot), if it exists.
fn process_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Field 22; the command name (field 2) may hold spaces, so count after its ')'.
    stat.rsplit_once(')')?.1.split_whitespace().nth(19)?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_taker_waits_and_a_dead_local_holder_is_stolen_at_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.lock");
        let cancel = AtomicBool::new(false);
        let lease = acquire(&path, || {}, &cancel).unwrap();
        assert!(lease.still_held());
        // While held, a second taker waits (it is cancelled here to end the test).
        let waited = std::sync::atomic::AtomicBool::new(false);
        let c2 = AtomicBool::new(true);
        assert!(matches!(
            acquire(&path, || waited.store(true, Ordering::SeqCst), &c2),
            Err(Error::Interrupted)
        ));
        assert!(waited.load(Ordering::SeqCst));
        drop(lease);
        assert!(!path.exists(), "released on drop");
        // A lease of a process of this host that no longer exists.
        let dead = Holder {
            host: hostname(),
            machine: machine(),
            pid: std::process::id(),
            started: 1,
            nonce: 5,
        };
        std::fs::write(&path, serde_json::to_vec(&dead).unwrap()).unwrap();
        let t0 = Instant::now();
        let lease = acquire(&path, || {}, &cancel).unwrap();
        assert!(t0.elapsed() < Duration::from_secs(1) && lease.still_held());
    }

    #[test]
    fn an_empty_lock_file_is_taken_after_a_few_seconds_not_a_heartbeat_timeout() {
        // What the flock-based caches left behind, or a creator that died before writing.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.lock");
        std::fs::write(&path, b"").unwrap();
        let t0 = Instant::now();
        let lease = acquire(&path, || {}, &AtomicBool::new(false)).unwrap();
        let waited = t0.elapsed();
        assert!(
            waited >= HOLDERLESS_STALE && waited < HOLDERLESS_STALE + Duration::from_secs(2),
            "waited {waited:?}"
        );
        assert!(lease.still_held());
    }
}
