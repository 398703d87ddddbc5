//! Merkle digest of an artifact directory.
//!
//! file  = BLAKE3("file\0" ‖ len as u64 LE ‖ BLAKE3(content))
//! dir   = BLAKE3("dir\0" ‖ for each entry sorted by name: name len as u64 LE ‖ name ‖ child digest)
//! The top-level `.don/` folder (provenance, log, job) is left out: it records
//! how and when the artifact was made, not what it is, so the same inputs
//! and params give the same digest on any machine at any time.

use std::io;
use std::path::Path;

pub const META_DIR: &str = ".don";

pub fn digest_dir(dir: &Path) -> io::Result<String> {
    Ok(hash_dir(dir, true)?.to_hex().to_string())
}

fn hash_dir(dir: &Path, top: bool) -> io::Result<blake3::Hash> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<io::Result<_>>()?;
    entries.sort_by_key(|e| e.file_name());
    let mut h = blake3::Hasher::new();
    h.update(b"dir\0");
    for e in entries {
        let name = e.file_name();
        if top && name == META_DIR {
            continue;
        }
        let ft = e.file_type()?;
        let child = if ft.is_dir() {
            hash_dir(&e.path(), false)?
        } else if ft.is_file() {
            hash_file(&e.path())?
        } else {
            return Err(io::Error::other(format!(
                "{} is neither a file nor a folder (links are not allowed in artifacts)",
                e.path().display()
            )));
        };
        let name = name.as_encoded_bytes();
        h.update(&(name.len() as u64).to_le_bytes());
        h.update(name);
        h.update(child.as_bytes());
    }
    Ok(h.finalize())
}

fn hash_file(path: &Path) -> io::Result<blake3::Hash> {
    let mut content = blake3::Hasher::new();
    let f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    content.update_reader(f)?;
    let mut h = blake3::Hasher::new();
    h.update(b"file\0");
    h.update(&len.to_le_bytes());
    h.update(content.finalize().as_bytes());
    Ok(h.finalize())
}
