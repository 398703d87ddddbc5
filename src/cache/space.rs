//! A full disk, in words: which device, how much is free, and how much the
//! work needed, instead of a bare "No space left on device" (or a worker's
//! exit status with an empty log).

use std::path::{Path, PathBuf};

const MB: u64 = 1_000_000;

/// How [`no_space_message`] begins.
pub const NO_SPACE: &str = "no space left on ";

/// Whether `e` says the filesystem (or the user's quota) is full.
pub fn is_no_space(e: &std::io::Error) -> bool {
    matches!(e.raw_os_error(), Some(libc::ENOSPC) | Some(libc::EDQUOT))
        || e.kind() == std::io::ErrorKind::StorageFull
}

/// Whether a worker's message (its last lines of output) reports a full disk.
pub fn mentions_no_space(text: &str) -> bool {
    text.contains("No space left on device")
        || text.contains(&format!("(os error {})", libc::ENOSPC))
}

/// Bytes an unprivileged process may still write on the filesystem holding `path`.
pub fn free_bytes(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(existing_ancestor(path).as_os_str().as_bytes()).ok()?;
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `st` a writable statvfs.
    (unsafe { libc::statvfs(c.as_ptr(), &mut st) } == 0)
        .then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// The device holding `path` as `mount` names it, with its mount point
/// ("/dev/sda1 at /work"); the path alone if unknown.
pub fn device_of(path: &Path) -> String {
    let path =
        std::fs::canonicalize(existing_ancestor(path)).unwrap_or_else(|_| path.to_path_buf());
    let Ok(info) = std::fs::read_to_string("/proc/self/mountinfo") else {
        return path.display().to_string();
    };
    // Fields: id parent major:minor root MOUNT_POINT options… - fstype SOURCE superoptions
    let best = info
        .lines()
        .filter_map(|line| {
            let (left, right) = line.split_once(" - ")?;
            let mount = PathBuf::from(unescape(left.split(' ').nth(4)?));
            let source = unescape(right.split(' ').nth(1)?);
            path.starts_with(&mount).then_some((mount, source))
        })
        .max_by_key(|(mount, _)| mount.as_os_str().len());
    match best {
        Some((mount, source)) => format!("{source} at {}", mount.display()),
        None => path.display().to_string(),
    }
}

/// "no space left on DEVICE (N MB free, needed more than M MB)". `written`
/// is what the failed work had written when the disk filled, when known.
pub fn no_space_message(path: &Path, written: Option<u64>) -> String {
    let free =
        free_bytes(path).map_or("free space unknown".into(), |b| format!("{} free", megabytes(b)));
    let needed = written.map_or(String::new(), |b| {
        format!(", needed more than the {} it had written", megabytes(b))
    });
    format!(
        "{NO_SPACE}{} ({free}{needed}); free some space (`don gc` removes unreferenced artifacts) and run again: finished stages are kept",
        device_of(path)
    )
}

/// "0.7 MB", "56 MB": one decimal below 10 MB.
fn megabytes(bytes: u64) -> String {
    let mb = bytes as f64 / MB as f64;
    if mb < 10.0 { format!("{mb:.1} MB") } else { format!("{mb:.0} MB") }
}

/// Total size of the files under `dir` (what a failed build had written).
pub fn size_of_tree(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    entries
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => size_of_tree(&e.path()),
            Ok(_) => e.metadata().map_or(0, |m| m.len()),
            Err(_) => 0,
        })
        .sum()
}

fn existing_ancestor(path: &Path) -> &Path {
    path.ancestors().find(|p| p.exists()).unwrap_or(Path::new("/"))
}

/// mountinfo escapes space, tab, newline and backslash as \ooo.
fn unescape(field: &str) -> String {
    let mut out = String::new();
    let mut rest = field;
    while let Some(i) = rest.find('\\') {
        out.push_str(&rest[..i]);
        match u8::from_str_radix(rest.get(i + 1..i + 4).unwrap_or(""), 8) {
            Ok(b) => {
                out.push(b as char);
                rest = &rest[i + 4..];
            }
            Err(_) => {
                out.push('\\');
                rest = &rest[i + 1..];
            }
        }
    }
    out.push_str(rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_error_is_recognised_and_named() {
        let full = std::io::Error::from_raw_os_error(libc::ENOSPC);
        assert!(is_no_space(&full));
        assert!(!is_no_space(&std::io::Error::from_raw_os_error(libc::EACCES)));
        // What a worker prints for it (anyhow's chain ends with the io::Error).
        assert!(mentions_no_space(&format!("Error: writing out.txt: {full}")));
        assert!(!mentions_no_space("Error: brick outside grid"));
        let msg = no_space_message(Path::new("/proc/self/does-not-exist"), Some(120 * MB + 1));
        // /proc is its own mount: the ancestor that exists is /proc/self.
        assert!(msg.starts_with("no space left on proc at /proc ("), "{msg}");
        assert!(msg.contains("0.0 MB free, needed more than the 120 MB it had written)"), "{msg}");
        assert_eq!(
            (megabytes(730_000), megabytes(56_400_000_000)),
            ("0.7 MB".to_string(), "56400 MB".to_string())
        );
    }

    #[test]
    fn mount_points_with_spaces_are_unescaped() {
        assert_eq!(unescape(r"/mnt/my\040disk"), "/mnt/my disk");
        assert_eq!(unescape(r"back\134slash"), r"back\slash");
        assert_eq!(unescape(r"tab\011x"), "tab\tx");
    }

    #[test]
    fn the_size_of_a_tree_counts_every_file() {
        let d = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(d.path().join("a/b")).unwrap();
        std::fs::write(d.path().join("a/b/x"), vec![0u8; 1000]).unwrap();
        std::fs::write(d.path().join("y"), vec![0u8; 234]).unwrap();
        assert_eq!(size_of_tree(d.path()), 1234);
    }
}
