// The worker links libtorch and libmujoco (rpaths: ../rpath.rs), and is the
// crate that compiles the stage kinds' run code (cfg don_worker).
include!("../rpath.rs");

fn main() {
    println!("cargo:rustc-cfg=don_worker");
    rpath_torch();
    rpath_mujoco();
}
