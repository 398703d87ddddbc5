fn main() {
    let t = tch::Tensor::from_slice(&[1.0f32, 2.0]);
    println!("{:?}", t.sum(tch::Kind::Float));
    let m = don_sim::mujoco_rs::wrappers::MjModel::from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>").unwrap();
    println!("{}", m.ffi().ngeom);
}
