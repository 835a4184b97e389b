//! The generator of the bundled humanoid, `assets/models/humanoid.glb`.
//!
//! Everything in the file comes from the tables and formulas here, deterministically: the
//! skeleton (names, bind pose, IK extras), one skinned mesh built from capsules with smooth
//! weights across every joint, one material with vertex colours, and two clips (`Idle`, `Wave`).
//! `cargo run --example generate_humanoid` writes the file; `tests/humanoid_asset.rs` regenerates it and
//! checks it is byte-identical to the committed one.
//!
//! Conventions: metres, Y up, the character faces +Z (glTF's front), so its left is +X.

#![allow(dead_code, reason = "shared by the generator example and the tests, each using a part")]

use bevy_jacobian_ik::prelude::{Bone, Dof};
use bevy_jacobian_ik::solver::{Joint, Skeleton};
use glam::{EulerRot, Mat4, Quat, Vec3};
use serde_json::{Value, json};

/// IK settings of a joint, as written into the node's `extras.ik` (degrees).
#[derive(Clone, Copy, Debug)]
pub struct IkSpec {
    /// Free Euler angles: a subset of `"xyz"`.
    pub dof: &'static str,
    /// Lower limits, degrees.
    pub min: [f32; 3],
    /// Upper limits, degrees.
    pub max: [f32; 3],
    /// Stiffness per angle.
    pub stiffness: [f32; 3],
}

impl IkSpec {
    /// The free angles as a [`Dof`] mask.
    pub fn dof_mask(&self) -> Dof {
        Dof::from_flags(self.dof.contains('x'), self.dof.contains('y'), self.dof.contains('z'))
    }

    /// The `Bone` these settings describe (limits in radians), as the glTF rig reads it.
    pub fn bone(&self) -> Bone {
        Bone::new(self.dof_mask())
            .with_limits(Vec3::from(self.min.map(f32::to_radians)), Vec3::from(self.max.map(f32::to_radians)))
            .with_stiffness(Vec3::from(self.stiffness))
    }
}

/// The skeleton as solver joints (in [`skeleton`] order, parents first), with the rig's DOF,
/// limits and stiffness: the bundled humanoid for the solver's tests and benchmarks.
pub fn solver_skeleton() -> Skeleton {
    let mut solver = Skeleton::new(glam::Affine3A::IDENTITY);
    for spec in skeleton() {
        let mut joint = Joint::fixed(spec.translation).with_rest(spec.rotation);
        if let Some(ik) = spec.ik {
            joint.dof = ik.dof_mask();
            joint.min = Vec3::from(ik.min.map(f32::to_radians));
            joint.max = Vec3::from(ik.max.map(f32::to_radians));
            joint.stiffness = Vec3::from(ik.stiffness);
        }
        solver.add(spec.parent, joint).expect("parents come first");
    }
    solver
}

/// One joint of the skeleton.
#[derive(Clone, Debug)]
pub struct JointSpec {
    /// Node name.
    pub name: &'static str,
    /// Index of the parent joint.
    pub parent: Option<usize>,
    /// Translation in the parent's frame.
    pub translation: Vec3,
    /// Bind-pose rotation in the parent's frame.
    pub rotation: Quat,
    /// IK settings (`None`: rigid).
    pub ik: Option<IkSpec>,
}

const fn ik(dof: &'static str, min: [f32; 3], max: [f32; 3], stiffness: [f32; 3]) -> Option<IkSpec> {
    Some(IkSpec { dof, min, max, stiffness })
}

/// Mirrors a left-side limit triple to the right side (x: X mirror plane keeps the X angle,
/// negates Y and Z rotations).
fn mirror(min: [f32; 3], max: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    ([min[0], -max[1], -max[2]], [max[0], -min[1], -min[2]])
}

/// The skeleton, parents before children.
#[must_use]
pub fn skeleton() -> Vec<JointSpec> {
    let mut joints: Vec<JointSpec> = Vec::new();
    let mut add = |name, parent: Option<usize>, t: Vec3, r: Quat, ik: Option<IkSpec>| {
        joints.push(JointSpec { name, parent, translation: t, rotation: r, ik });
        joints.len() - 1
    };
    let id = Quat::IDENTITY;
    let spine = |deg: f32| ik("xyz", [-deg, -deg, -deg * 0.7], [deg, deg, deg * 0.7], [4.0, 4.0, 4.0]);
    let hips = add("Hips", None, Vec3::new(0.0, 0.95, 0.0), id, None);
    let spine0 = add("Spine", Some(hips), Vec3::new(0.0, 0.10, 0.0), id, spine(15.0));
    let spine1 = add("Spine1", Some(spine0), Vec3::new(0.0, 0.12, 0.0), id, spine(12.0));
    let chest = add("Chest", Some(spine1), Vec3::new(0.0, 0.12, 0.0), id, spine(10.0));
    let neck = add(
        "Neck",
        Some(chest),
        Vec3::new(0.0, 0.17, 0.0),
        id,
        ik("xyz", [-30.0, -40.0, -25.0], [30.0, 40.0, 25.0], [2.0, 2.0, 2.0]),
    );
    add(
        "Head",
        Some(neck),
        Vec3::new(0.0, 0.09, 0.0),
        id,
        ik("xyz", [-40.0, -60.0, -30.0], [40.0, 60.0, 30.0], [1.5, 1.5, 1.5]),
    );

    for left in [true, false] {
        let s = if left { 1.0 } else { -1.0 };
        let side = |l: [f32; 3], h: [f32; 3]| if left { (l, h) } else { mirror(l, h) };
        let names = if left {
            [
                "LeftClavicle",
                "LeftUpperArm",
                "LeftForearm",
                "LeftHand",
                "LeftThumb1",
                "LeftThumb2",
                "LeftThumb3",
                "LeftIndex1",
                "LeftIndex2",
                "LeftIndex3",
            ]
        } else {
            [
                "RightClavicle",
                "RightUpperArm",
                "RightForearm",
                "RightHand",
                "RightThumb1",
                "RightThumb2",
                "RightThumb3",
                "RightIndex1",
                "RightIndex2",
                "RightIndex3",
            ]
        };
        let (lo, hi) = side([-1.0, -15.0, -10.0], [1.0, 15.0, 20.0]);
        let clavicle =
            add(names[0], Some(chest), Vec3::new(s * 0.03, 0.13, 0.0), id, ik("yz", lo, hi, [3.0, 3.0, 3.0]));
        // Arms hang 65° below horizontal in the bind pose (an A-pose).
        let (lo, hi) = side([-80.0, -120.0, -20.0], [80.0, 60.0, 150.0]);
        let upper = add(
            names[1],
            Some(clavicle),
            Vec3::new(s * 0.16, 0.0, 0.0),
            Quat::from_rotation_z(-s * 65f32.to_radians()),
            ik("xyz", lo, hi, [1.0, 1.0, 1.0]),
        );
        // Elbow: a hinge about the upper arm's local Y; flexion brings the hand forward.
        let (lo, hi) = side([0.0, -150.0, 0.0], [0.0, 0.0, 0.0]);
        let fore = add(names[2], Some(upper), Vec3::new(s * 0.28, 0.0, 0.0), id, ik("y", lo, hi, [1.0; 3]));
        let (lo, hi) = side([-70.0, -60.0, -30.0], [70.0, 60.0, 40.0]);
        let hand = add(names[3], Some(fore), Vec3::new(s * 0.25, 0.0, 0.0), id, ik("xyz", lo, hi, [1.0; 3]));
        let (lo, hi) = side([0.0, -40.0, -20.0], [0.0, 20.0, 30.0]);
        let t1 =
            add(names[4], Some(hand), Vec3::new(s * 0.025, -0.005, 0.03), id, ik("yz", lo, hi, [1.0; 3]));
        let (lo, hi) = side([0.0, -60.0, 0.0], [0.0, 0.0, 0.0]);
        let t2 = add(names[5], Some(t1), Vec3::new(s * 0.035, 0.0, 0.015), id, ik("y", lo, hi, [1.0; 3]));
        add(names[6], Some(t2), Vec3::new(s * 0.03, 0.0, 0.005), id, ik("y", lo, hi, [1.0; 3]));
        let (lo, hi) = side([0.0, 0.0, -90.0], [0.0, 0.0, 10.0]);
        let i1 = add(names[7], Some(hand), Vec3::new(s * 0.09, 0.0, 0.015), id, ik("z", lo, hi, [1.0; 3]));
        let (lo, hi) = side([0.0, 0.0, -100.0], [0.0, 0.0, 0.0]);
        let i2 = add(names[8], Some(i1), Vec3::new(s * 0.04, 0.0, 0.0), id, ik("z", lo, hi, [1.0; 3]));
        add(names[9], Some(i2), Vec3::new(s * 0.028, 0.0, 0.0), id, ik("z", lo, hi, [1.0; 3]));
    }

    for left in [true, false] {
        let s = if left { 1.0 } else { -1.0 };
        let side = |l: [f32; 3], h: [f32; 3]| if left { (l, h) } else { mirror(l, h) };
        let names = if left {
            ["LeftThigh", "LeftShin", "LeftFoot", "LeftToes"]
        } else {
            ["RightThigh", "RightShin", "RightFoot", "RightToes"]
        };
        // Hip: flexion is −x (the leg swings forward), abduction +z on the left.
        let (lo, hi) = side([-110.0, -40.0, -25.0], [30.0, 40.0, 60.0]);
        let thigh =
            add(names[0], Some(hips), Vec3::new(s * 0.10, -0.05, 0.0), id, ik("xyz", lo, hi, [1.0; 3]));
        // Knee: a hinge about X; flexion takes the foot backwards.
        let shin = add(
            names[1],
            Some(thigh),
            Vec3::new(0.0, -0.42, 0.0),
            id,
            ik("x", [0.0; 3], [150.0, 0.0, 0.0], [1.0; 3]),
        );
        let (lo, hi) = side([-45.0, -15.0, -20.0], [40.0, 15.0, 20.0]);
        let foot = add(names[2], Some(shin), Vec3::new(0.0, -0.40, 0.0), id, ik("xyz", lo, hi, [1.0; 3]));
        add(
            names[3],
            Some(foot),
            Vec3::new(0.0, -0.05, 0.13),
            id,
            ik("x", [-50.0, 0.0, 0.0], [30.0, 0.0, 0.0], [1.0; 3]),
        );
    }
    joints
}

/// World bind-pose matrices of the joints.
#[must_use]
pub fn bind_pose(joints: &[JointSpec]) -> Vec<Mat4> {
    let mut world: Vec<Mat4> = Vec::with_capacity(joints.len());
    for j in joints {
        let local = Mat4::from_rotation_translation(j.rotation, j.translation);
        world.push(j.parent.map_or(local, |p| world[p] * local));
    }
    world
}

/// Index of the joint named `name`.
#[must_use]
pub fn index(joints: &[JointSpec], name: &str) -> usize {
    joints.iter().position(|j| j.name == name).unwrap_or_else(|| panic!("no joint {name}"))
}

/// Triangle mesh with up to four joint influences per vertex.
#[derive(Clone, Debug, Default)]
pub struct MeshData {
    /// Bind-pose positions.
    pub positions: Vec<Vec3>,
    /// Bind-pose unit normals.
    pub normals: Vec<Vec3>,
    /// Linear RGBA colours.
    pub colors: Vec<[f32; 4]>,
    /// Joint indices (into [`skeleton`]).
    pub joints: Vec<[u16; 4]>,
    /// Weights, summing to 1.
    pub weights: Vec<[f32; 4]>,
    /// Triangles, counter-clockwise seen from outside.
    pub indices: Vec<u16>,
}

const SKIN: [f32; 4] = [0.80, 0.55, 0.42, 1.0];
const SHIRT: [f32; 4] = [0.10, 0.30, 0.65, 1.0];
const TROUSERS: [f32; 4] = [0.18, 0.18, 0.22, 1.0];
const SHOES: [f32; 4] = [0.35, 0.18, 0.08, 1.0];

/// One capsule of the body: from the origin of `bone` to `end` (world, bind pose).
struct Segment {
    bone: usize,
    /// Joint blended in around the start (its rotation sits at the start point).
    start_blend: Option<usize>,
    /// Joint blended in around the end.
    end_blend: Option<usize>,
    start: Vec3,
    end: Vec3,
    r0: f32,
    r1: f32,
    color: [f32; 4],
}

/// `1` well before the joint plane, `0.5` on it, `0` well past it.
fn falloff(distance_past_joint: f32, width: f32) -> f32 {
    let t = ((distance_past_joint + width) / (2.0 * width)).clamp(0.0, 1.0);
    1.0 - t * t * (3.0 - 2.0 * t)
}

fn capsule(mesh: &mut MeshData, seg: &Segment) {
    const AROUND: usize = 14;
    const CAP: usize = 4;
    const BODY: usize = 6;
    let axis = seg.end - seg.start;
    let len = axis.length();
    let u = axis / len;
    let v = u.any_orthonormal_vector();
    let w = u.cross(v);
    // Rings: (distance along the axis from start, radius, axial part of the normal).
    let mut rings: Vec<(f32, f32, f32)> = Vec::new();
    for k in 0..=CAP {
        let phi = -core::f32::consts::FRAC_PI_2 * (1.0 - k as f32 / CAP as f32);
        rings.push((seg.r0 * phi.sin(), seg.r0 * phi.cos(), phi.sin()));
    }
    for k in 1..BODY {
        let t = k as f32 / BODY as f32;
        rings.push((len * t, seg.r0 + (seg.r1 - seg.r0) * t, 0.0));
    }
    for k in 0..=CAP {
        let phi = core::f32::consts::FRAC_PI_2 * k as f32 / CAP as f32;
        rings.push((len + seg.r1 * phi.sin(), seg.r1 * phi.cos(), phi.sin()));
    }
    let width_start = (seg.r0 * 0.9).min(0.45 * len);
    let width_end = (seg.r1 * 0.9).min(0.45 * len);
    let base = mesh.positions.len();
    for &(along, radius, axial) in &rings {
        let w_start = seg.start_blend.map_or(0.0, |_| falloff(along, width_start));
        let w_end = seg.end_blend.map_or(0.0, |_| falloff(len - along, width_end));
        let own = 1.0 - w_start - w_end;
        let mut influences =
            [(seg.bone, own), (seg.start_blend.unwrap_or(0), w_start), (seg.end_blend.unwrap_or(0), w_end)];
        influences.sort_by(|a, b| b.1.total_cmp(&a.1));
        // A joint with zero weight is written as 0 (the glTF validator asks for it).
        let id = |k: usize| if influences[k].1 > 0.0 { influences[k].0 as u16 } else { 0 };
        let joints = [id(0), id(1), id(2), 0];
        let weights = [influences[0].1, influences[1].1, influences[2].1, 0.0];
        let radial = (1.0 - axial * axial).max(0.0).sqrt();
        for a in 0..AROUND {
            let angle = core::f32::consts::TAU * a as f32 / AROUND as f32;
            let dir = v * angle.cos() + w * angle.sin();
            mesh.positions.push(seg.start + u * along + dir * radius);
            mesh.normals.push((u * axial + dir * radial).normalize());
            mesh.colors.push(seg.color);
            mesh.joints.push(joints);
            mesh.weights.push(weights);
        }
    }
    for r in 0..rings.len() - 1 {
        for a in 0..AROUND {
            let b = (a + 1) % AROUND;
            let i0 = (base + r * AROUND + a) as u16;
            let i1 = (base + r * AROUND + b) as u16;
            let i2 = (base + (r + 1) * AROUND + a) as u16;
            let i3 = (base + (r + 1) * AROUND + b) as u16;
            mesh.indices.extend_from_slice(&[i0, i1, i3, i0, i3, i2]);
        }
    }
}

/// The skinned body in the bind pose.
#[must_use]
pub fn mesh(joints: &[JointSpec]) -> MeshData {
    let world = bind_pose(joints);
    let at = |name: &str| world[index(joints, name)].w_axis.truncate();
    let j = |name: &str| index(joints, name);
    let mut segs = vec![
        Segment {
            bone: j("Hips"),
            start_blend: None,
            end_blend: None,
            start: at("Hips") + Vec3::new(-0.10, -0.04, 0.0),
            end: at("Hips") + Vec3::new(0.10, -0.04, 0.0),
            r0: 0.11,
            r1: 0.11,
            color: TROUSERS,
        },
        Segment {
            bone: j("Hips"),
            start_blend: None,
            end_blend: Some(j("Spine")),
            start: at("Hips"),
            end: at("Spine"),
            r0: 0.12,
            r1: 0.12,
            color: TROUSERS,
        },
        Segment {
            bone: j("Spine"),
            start_blend: Some(j("Hips")),
            end_blend: Some(j("Spine1")),
            start: at("Spine"),
            end: at("Spine1"),
            r0: 0.12,
            r1: 0.125,
            color: SHIRT,
        },
        Segment {
            bone: j("Spine1"),
            start_blend: Some(j("Spine")),
            end_blend: Some(j("Chest")),
            start: at("Spine1"),
            end: at("Chest"),
            r0: 0.125,
            r1: 0.13,
            color: SHIRT,
        },
        Segment {
            bone: j("Chest"),
            start_blend: Some(j("Spine1")),
            end_blend: None,
            start: at("Chest"),
            end: at("Chest") + Vec3::new(0.0, 0.10, 0.0),
            r0: 0.13,
            r1: 0.12,
            color: SHIRT,
        },
        Segment {
            bone: j("Chest"),
            start_blend: None,
            end_blend: None,
            start: at("Chest") + Vec3::new(-0.11, 0.09, 0.0),
            end: at("Chest") + Vec3::new(0.11, 0.09, 0.0),
            r0: 0.085,
            r1: 0.085,
            color: SHIRT,
        },
        Segment {
            bone: j("Neck"),
            start_blend: Some(j("Chest")),
            end_blend: Some(j("Head")),
            start: at("Neck"),
            end: at("Head"),
            r0: 0.045,
            r1: 0.045,
            color: SKIN,
        },
        Segment {
            bone: j("Head"),
            start_blend: None,
            end_blend: None,
            start: at("Head") + Vec3::new(0.0, 0.07, 0.01),
            end: at("Head") + Vec3::new(0.0, 0.12, 0.01),
            r0: 0.10,
            r1: 0.095,
            color: SKIN,
        },
    ];
    for side in ["Left", "Right"] {
        let n = |part: &str| format!("{side}{part}");
        let arm = |part: &str, next: &str, r0, r1, color, start_blend: Option<&str>, end_blend| Segment {
            bone: j(&n(part)),
            start_blend: start_blend.map(|s| j(&n(s))),
            end_blend,
            start: at(&n(part)),
            end: at(&n(next)),
            r0,
            r1,
            color,
        };
        segs.push(Segment {
            start_blend: Some(j("Chest")),
            ..arm("Clavicle", "UpperArm", 0.05, 0.05, SHIRT, None, Some(j(&n("UpperArm"))))
        });
        segs.push(arm("UpperArm", "Forearm", 0.05, 0.043, SHIRT, Some("Clavicle"), Some(j(&n("Forearm")))));
        segs.push(arm("Forearm", "Hand", 0.042, 0.033, SKIN, Some("UpperArm"), Some(j(&n("Hand")))));
        segs.push(arm("Hand", "Index1", 0.028, 0.026, SKIN, Some("Forearm"), None));
        segs.push(arm("Index1", "Index2", 0.011, 0.010, SKIN, Some("Hand"), Some(j(&n("Index2")))));
        segs.push(arm("Index2", "Index3", 0.010, 0.009, SKIN, Some("Index1"), Some(j(&n("Index3")))));
        let tip = world[j(&n("Index3"))].transform_point3(Vec3::new(
            if side == "Left" { 0.022 } else { -0.022 },
            0.0,
            0.0,
        ));
        segs.push(Segment { end: tip, ..arm("Index3", "Index3", 0.009, 0.008, SKIN, Some("Index2"), None) });
        segs.push(arm("Thumb1", "Thumb2", 0.013, 0.012, SKIN, Some("Hand"), Some(j(&n("Thumb2")))));
        segs.push(arm("Thumb2", "Thumb3", 0.012, 0.011, SKIN, Some("Thumb1"), Some(j(&n("Thumb3")))));
        let tip = world[j(&n("Thumb3"))].transform_point3(Vec3::new(
            if side == "Left" { 0.022 } else { -0.022 },
            0.0,
            0.0,
        ));
        segs.push(Segment { end: tip, ..arm("Thumb3", "Thumb3", 0.011, 0.010, SKIN, Some("Thumb2"), None) });
        segs.push(Segment {
            start_blend: Some(j("Hips")),
            ..arm("Thigh", "Shin", 0.075, 0.055, TROUSERS, None, Some(j(&n("Shin"))))
        });
        segs.push(arm("Shin", "Foot", 0.053, 0.042, TROUSERS, Some("Thigh"), Some(j(&n("Foot")))));
        segs.push(arm("Foot", "Toes", 0.042, 0.038, SHOES, Some("Shin"), Some(j(&n("Toes")))));
        let tip = world[j(&n("Toes"))].transform_point3(Vec3::new(0.0, 0.0, 0.06));
        segs.push(Segment { end: tip, ..arm("Toes", "Toes", 0.036, 0.032, SHOES, Some("Foot"), None) });
    }
    let mut mesh = MeshData::default();
    for seg in &segs {
        capsule(&mut mesh, seg);
    }
    mesh
}

/// A clip: key times and, per animated joint, an Euler triple (degrees, XYZ, on top of the bind
/// rotation) per key.
pub struct Clip {
    /// Clip name.
    pub name: &'static str,
    /// Key times, seconds.
    pub times: Vec<f32>,
    /// `(joint name, angles per key)`.
    pub tracks: Vec<(&'static str, Vec<[f32; 3]>)>,
}

/// The two clips: a breathing idle and a right-hand wave, both 2 s loops.
#[must_use]
pub fn clips() -> Vec<Clip> {
    let keys = 17;
    let times: Vec<f32> = (0..keys).map(|k| 2.0 * k as f32 / (keys - 1) as f32).collect();
    let wave = |f: &dyn Fn(f32) -> [f32; 3]| -> Vec<[f32; 3]> {
        times.iter().map(|&t| f((t * core::f32::consts::PI).sin())).collect()
    };
    let idle = Clip {
        name: "Idle",
        times: times.clone(),
        tracks: vec![
            ("Spine", wave(&|s| [1.5 * s, 0.0, 0.0])),
            ("Chest", wave(&|s| [-2.0 * s, 0.0, 0.0])),
            ("Head", wave(&|s| [1.5 * s, 3.0 * s, 0.0])),
            ("LeftUpperArm", wave(&|s| [0.0, 4.0 * s, 2.0 * s])),
            ("RightUpperArm", wave(&|s| [0.0, 4.0 * s, -2.0 * s])),
            ("LeftForearm", wave(&|s| [0.0, -10.0 - 4.0 * s, 0.0])),
            ("RightForearm", wave(&|s| [0.0, 10.0 + 4.0 * s, 0.0])),
        ],
    };
    let wave_clip = Clip {
        name: "Wave",
        times: times.clone(),
        tracks: vec![
            // The right arm raised forwards and up, the forearm waving about the elbow.
            ("RightUpperArm", wave(&|_| [0.0, 110.0, 0.0])),
            ("RightForearm", wave(&|s| [0.0, 55.0 + 25.0 * s, 0.0])),
            ("RightHand", wave(&|s| [0.0, 0.0, 15.0 * s])),
            ("Head", wave(&|s| [0.0, -15.0 + 3.0 * s, 0.0])),
            ("Spine", wave(&|s| [0.0, 0.0, 2.0 * s])),
            ("LeftForearm", wave(&|_| [0.0, -10.0, 0.0])),
        ],
    };
    vec![idle, wave_clip]
}

/// Local rotation of joint `j` for Euler angles in degrees on top of its bind rotation.
#[must_use]
pub fn posed(j: &JointSpec, degrees: [f32; 3]) -> Quat {
    let [x, y, z] = degrees.map(f32::to_radians);
    j.rotation * Quat::from_euler(EulerRot::XYZ, x, y, z)
}

/// Appends bytes to the binary chunk and returns a buffer view over them (4-byte aligned).
fn push_view(bin: &mut Vec<u8>, views: &mut Vec<Value>, data: &[u8], target: Option<u32>) -> usize {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let mut view = json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": data.len() });
    if let Some(target) = target {
        view["target"] = json!(target);
    }
    bin.extend_from_slice(data);
    views.push(view);
    views.len() - 1
}

fn f32_bytes(values: impl IntoIterator<Item = f32>) -> Vec<u8> {
    values.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn min_max(points: &[Vec3]) -> (Vec3, Vec3) {
    points.iter().fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), p| (lo.min(*p), hi.max(*p)))
}

fn ik_extras(spec: &IkSpec) -> Value {
    let mut ik = json!({ "dof": spec.dof, "min": spec.min, "max": spec.max });
    if spec.stiffness != [1.0; 3] {
        ik["stiffness"] = json!(spec.stiffness);
    }
    json!({ "ik": ik })
}

/// The whole `.glb` file.
#[must_use]
pub fn glb() -> Vec<u8> {
    const ARRAY_BUFFER: u32 = 34962;
    const ELEMENT_ARRAY_BUFFER: u32 = 34963;
    const FLOAT: u32 = 5126;
    const UNSIGNED_SHORT: u32 = 5123;

    let joints = skeleton();
    let world = bind_pose(&joints);
    let mesh = mesh(&joints);
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors: Vec<Value> = Vec::new();
    let mut accessor = |bin: &mut Vec<u8>, views: &mut Vec<Value>, data: Vec<u8>, target, extra: Value| {
        let view = push_view(bin, views, &data, target);
        let mut a = extra;
        a["bufferView"] = json!(view);
        accessors.push(a);
        accessors.len() - 1
    };

    let n = mesh.positions.len();
    let (lo, hi) = min_max(&mesh.positions);
    let position = accessor(
        &mut bin,
        &mut views,
        f32_bytes(mesh.positions.iter().flat_map(|p| p.to_array())),
        Some(ARRAY_BUFFER),
        json!({ "componentType": FLOAT, "count": n, "type": "VEC3", "min": lo.to_array(), "max": hi.to_array() }),
    );
    let normal = accessor(
        &mut bin,
        &mut views,
        f32_bytes(mesh.normals.iter().flat_map(|p| p.to_array())),
        Some(ARRAY_BUFFER),
        json!({ "componentType": FLOAT, "count": n, "type": "VEC3" }),
    );
    let color = accessor(
        &mut bin,
        &mut views,
        f32_bytes(mesh.colors.iter().flatten().copied()),
        Some(ARRAY_BUFFER),
        json!({ "componentType": FLOAT, "count": n, "type": "VEC4" }),
    );
    let joint_ids = accessor(
        &mut bin,
        &mut views,
        mesh.joints.iter().flatten().flat_map(|j| j.to_le_bytes()).collect(),
        Some(ARRAY_BUFFER),
        json!({ "componentType": UNSIGNED_SHORT, "count": n, "type": "VEC4" }),
    );
    let weights = accessor(
        &mut bin,
        &mut views,
        f32_bytes(mesh.weights.iter().flatten().copied()),
        Some(ARRAY_BUFFER),
        json!({ "componentType": FLOAT, "count": n, "type": "VEC4" }),
    );
    let indices = accessor(
        &mut bin,
        &mut views,
        mesh.indices.iter().flat_map(|i| i.to_le_bytes()).collect(),
        Some(ELEMENT_ARRAY_BUFFER),
        json!({ "componentType": UNSIGNED_SHORT, "count": mesh.indices.len(), "type": "SCALAR" }),
    );
    let inverse_bind = accessor(
        &mut bin,
        &mut views,
        f32_bytes(world.iter().flat_map(|m| m.inverse().to_cols_array())),
        None,
        json!({ "componentType": FLOAT, "count": joints.len(), "type": "MAT4" }),
    );

    // Nodes: 0 the armature, 1 the skinned mesh (a scene root, as glTF asks), then the joints.
    const FIRST_JOINT: usize = 2;
    let mut nodes = vec![
        json!({ "name": "Armature", "children": [FIRST_JOINT] }),
        json!({ "name": "Body", "mesh": 0, "skin": 0 }),
    ];
    for (i, j) in joints.iter().enumerate() {
        let mut node = json!({ "name": j.name, "translation": j.translation.to_array() });
        if j.rotation != Quat::IDENTITY {
            node["rotation"] = json!(j.rotation.to_array());
        }
        let children: Vec<usize> = joints
            .iter()
            .enumerate()
            .filter(|(_, c)| c.parent == Some(i))
            .map(|(c, _)| c + FIRST_JOINT)
            .collect();
        if !children.is_empty() {
            node["children"] = json!(children);
        }
        if let Some(spec) = &j.ik {
            node["extras"] = ik_extras(spec);
        }
        nodes.push(node);
    }

    let mut animations = Vec::new();
    for clip in clips() {
        let t_min = clip.times[0];
        let t_max = clip.times[clip.times.len() - 1];
        let input = accessor(
            &mut bin,
            &mut views,
            f32_bytes(clip.times.iter().copied()),
            None,
            json!({ "componentType": FLOAT, "count": clip.times.len(), "type": "SCALAR", "min": [t_min], "max": [t_max] }),
        );
        let mut samplers = Vec::new();
        let mut channels = Vec::new();
        for (name, keys) in &clip.tracks {
            let ji = index(&joints, name);
            let rotations = keys.iter().flat_map(|a| posed(&joints[ji], *a).to_array());
            let output = accessor(
                &mut bin,
                &mut views,
                f32_bytes(rotations),
                None,
                json!({ "componentType": FLOAT, "count": keys.len(), "type": "VEC4" }),
            );
            channels.push(json!({ "sampler": samplers.len(), "target": { "node": ji + FIRST_JOINT, "path": "rotation" } }));
            samplers.push(json!({ "input": input, "output": output, "interpolation": "LINEAR" }));
        }
        animations.push(json!({ "name": clip.name, "channels": channels, "samplers": samplers }));
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }

    let root = json!({
        "asset": { "version": "2.0", "generator": "bevy_jacobian_ik examples/support/humanoid_glb.rs" },
        "scene": 0,
        "scenes": [{ "name": "Humanoid", "nodes": [0, 1] }],
        "nodes": nodes,
        "meshes": [{ "name": "Body", "primitives": [{
            "attributes": { "POSITION": position, "NORMAL": normal, "COLOR_0": color, "JOINTS_0": joint_ids, "WEIGHTS_0": weights },
            "indices": indices,
            "material": 0
        }] }],
        "materials": [{ "name": "Body", "pbrMetallicRoughness": { "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7 } }],
        "skins": [{ "name": "Humanoid", "inverseBindMatrices": inverse_bind, "skeleton": FIRST_JOINT,
                    "joints": (0..joints.len()).map(|i| i + FIRST_JOINT).collect::<Vec<_>>() }],
        "animations": animations,
        "buffers": [{ "byteLength": bin.len() }],
        "bufferViews": views,
        "accessors": accessors,
    });
    let mut text = serde_json::to_vec(&root).expect("JSON of plain values");
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
