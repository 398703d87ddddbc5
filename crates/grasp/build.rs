// Links don-sim (MuJoCo): rpath to libmujoco on this package's binaries (../rpath.rs).
include!("../rpath.rs");

fn main() {
    rpath_mujoco();
}
