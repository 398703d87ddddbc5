// rpath to libmujoco on every binary of this package (../rpath.rs).
include!("../rpath.rs");

fn main() {
    rpath_mujoco();
}
