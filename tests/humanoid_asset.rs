//! The bundled humanoid is exactly what its generator writes, and its skin holds up when the
//! elbows and knees bend.

#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;
#[path = "../examples/support/repo_dir.rs"]
mod repo_dir;

use glam::{Mat4, Vec3};
use humanoid_glb::{JointSpec, bind_pose, index, mesh, posed, skeleton};

#[test]
fn committed_file_is_what_the_generator_writes() {
    let path = repo_dir::repo_dir().join("assets/models/humanoid.glb");
    let committed = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let generated = humanoid_glb::glb();
    assert!(
        committed == generated,
        "assets/models/humanoid.glb differs from the generator ({} vs {} bytes): run `cargo run --example generate_humanoid`",
        committed.len(),
        generated.len()
    );
    // Twice in one process: no hidden state.
    assert!(generated == humanoid_glb::glb(), "the generator is deterministic");
}

#[test]
fn skeleton_has_the_humanoid_parts() {
    let joints = skeleton();
    for name in [
        "Hips",
        "Spine",
        "Spine1",
        "Chest",
        "Neck",
        "Head",
        "LeftClavicle",
        "LeftUpperArm",
        "LeftForearm",
        "LeftHand",
        "LeftThumb1",
        "LeftThumb3",
        "LeftIndex1",
        "LeftIndex3",
        "RightClavicle",
        "RightHand",
        "LeftThigh",
        "LeftShin",
        "LeftFoot",
        "LeftToes",
        "RightThigh",
        "RightShin",
        "RightFoot",
        "RightToes",
    ] {
        assert!(joints.iter().any(|j| j.name == name), "the humanoid has a joint {name}");
    }
    let clips = humanoid_glb::clips();
    assert!(clips.len() >= 2, "an idle and a wave clip");
    // Every key of every clip is within the joint's limits.
    for clip in &clips {
        for (name, keys) in &clip.tracks {
            let spec = joints[index(&joints, name)].ik.expect("animated joints have IK limits");
            for k in keys {
                for axis in 0..3 {
                    assert!(
                        k[axis] >= spec.min[axis] - 1e-3 && k[axis] <= spec.max[axis] + 1e-3,
                        "{} {name}: key {k:?} outside [{:?}, {:?}]",
                        clip.name,
                        spec.min,
                        spec.max
                    );
                }
            }
        }
    }
}

/// Linear blend skinning of the bind-pose mesh for a pose given as Euler degrees per joint.
fn skinned(joints: &[JointSpec], pose: &[(&str, [f32; 3])]) -> (Vec<Mat4>, Vec<Vec3>) {
    let bind = bind_pose(joints);
    let mut local: Vec<Mat4> =
        joints.iter().map(|j| Mat4::from_rotation_translation(j.rotation, j.translation)).collect();
    for (name, degrees) in pose {
        let i = index(joints, name);
        local[i] = Mat4::from_rotation_translation(posed(&joints[i], *degrees), joints[i].translation);
    }
    let mut world: Vec<Mat4> = Vec::with_capacity(joints.len());
    for (i, j) in joints.iter().enumerate() {
        world.push(j.parent.map_or(local[i], |p| world[p] * local[i]));
    }
    let skin: Vec<Mat4> = world.iter().zip(&bind).map(|(w, b)| *w * b.inverse()).collect();
    let m = mesh(joints);
    let positions = m
        .positions
        .iter()
        .zip(m.joints.iter().zip(&m.weights))
        .map(|(p, (ji, w))| (0..4).map(|k| skin[ji[k] as usize].transform_point3(*p) * w[k]).sum())
        .collect();
    (world, positions)
}

/// Smallest distance from the joint's pivot, after bending it by 90°, over the vertices of the
/// two segments that meet there and were at least a radius away in the bind pose, relative to
/// that radius.
fn thickness_at(joint: &str, pose: &[(&str, [f32; 3])], radius: f32) -> f32 {
    let joints = skeleton();
    let i = index(&joints, joint);
    let parent = joints[i].parent.expect("a bending joint has a parent");
    let bind = bind_pose(&joints);
    let pivot_bind = bind[i].w_axis.truncate();
    let m = mesh(&joints);
    let (world, posed_positions) = skinned(&joints, pose);
    let pivot = world[i].w_axis.truncate();
    let mut min = f32::MAX;
    let mut checked = 0;
    for (k, p) in m.positions.iter().enumerate() {
        let owner = m.joints[k][0] as usize;
        let d = p.distance(pivot_bind);
        if (owner == i || owner == parent) && d >= radius * 0.95 && d <= radius * 2.0 {
            min = min.min(posed_positions[k].distance(pivot) / radius);
            checked += 1;
        }
    }
    // The ring of skin about the joint: enough vertices that the minimum means something.
    assert!(checked >= 20, "only {checked} vertices about {joint} were checked");
    min
}

#[test]
fn skin_keeps_its_volume_at_elbows_and_knees_bent_90_degrees() {
    let elbow = thickness_at("LeftForearm", &[("LeftForearm", [0.0, -90.0, 0.0])], 0.042);
    let knee = thickness_at("RightShin", &[("RightShin", [90.0, 0.0, 0.0])], 0.053);
    println!("thinnest skin at 90°: elbow {elbow:.2}, knee {knee:.2} of the joint radius");
    assert!(elbow >= 0.6, "elbow collapses to {elbow:.2} of its radius");
    assert!(knee >= 0.6, "knee collapses to {knee:.2} of its radius");
}
