// Shared by the build scripts of crates that link libtorch or libmujoco
// (`include!`d): an rpath to each library on every binary of the crate
// (tests and benches included), so nothing needs LD_LIBRARY_PATH. The
// directories come from .cargo/config.toml (see scripts/setup).

/// rpath to libtorch, and keep libtorch_cuda linked when present (rustc's
/// --as-needed would drop it, losing CUDA). Needs a direct torch-sys dependency.
#[allow(dead_code)]
fn rpath_torch() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        let lib = std::fs::canonicalize(&lib).unwrap_or_else(|_| lib.into());
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
        if lib.join("libtorch_cuda.so").exists() {
            println!("cargo:rustc-link-arg=-Wl,--no-as-needed,-ltorch_cuda,--as-needed");
        }
    }
}

/// rpath to libmujoco.
#[allow(dead_code)]
fn rpath_mujoco() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        let dir = std::fs::canonicalize(&dir).unwrap_or_else(|_| dir.into());
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
    }
}
