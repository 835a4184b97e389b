//! The repo's own small Acclaim skeleton and motion (`assets/mocap/`), written by code so that a
//! test can check the committed files are exactly what this produces.
//!
//! The skeleton follows the CMU layout and names (so the rig presets recognise the bones) with
//! 25 bones, a few non-zero `axis` frames, hinges with one-sided limits, a bone whose `dof` lists
//! its rotations out of order and one that has none. The motion is two seconds at 120 frames per
//! second: a standing sway with the right arm waving, every value within the file's limits.

#![allow(dead_code, reason = "each user needs a different part")]

use std::fmt::Write as _;

/// Metres per file unit under the CMU convention with `length 0.45`.
pub const METERS_PER_UNIT: f32 = 0.0254 / 0.45;

/// One bone of the sample skeleton.
pub struct SampleBone {
    /// Bone name.
    pub name: &'static str,
    /// Parent bone name (`root` for the root).
    pub parent: &'static str,
    /// Direction at rest, world axes (normalised when written).
    pub direction: [f32; 3],
    /// Metres.
    pub length: f32,
    /// `axis`, degrees, XYZ order.
    pub axis: [f32; 3],
    /// `(channel, min, max)` in degrees.
    pub dof: &'static [(&'static str, f32, f32)],
}

const fn b(
    name: &'static str,
    parent: &'static str,
    direction: [f32; 3],
    length: f32,
    axis: [f32; 3],
    dof: &'static [(&'static str, f32, f32)],
) -> SampleBone {
    SampleBone { name, parent, direction, length, axis, dof }
}

const BACK: &[(&str, f32, f32)] = &[("rx", -20.0, 45.0), ("ry", -30.0, 30.0), ("rz", -30.0, 30.0)];
const NECK: &[(&str, f32, f32)] = &[("rx", -40.0, 40.0), ("ry", -45.0, 45.0), ("rz", -30.0, 30.0)];

/// The bones, parents first.
pub fn bones() -> Vec<SampleBone> {
    vec![
        b("lhipjoint", "root", [0.6, -0.7, 0.3], 0.11, [0.0, 0.0, 0.0], &[]),
        b(
            "lfemur",
            "lhipjoint",
            [0.342, -0.940, 0.0],
            0.40,
            [0.0, 0.0, 20.0],
            &[("rx", -160.0, 20.0), ("ry", -70.0, 70.0), ("rz", -60.0, 70.0)],
        ),
        b("ltibia", "lfemur", [0.342, -0.940, 0.0], 0.40, [0.0, 0.0, 20.0], &[("rx", -10.0, 170.0)]),
        b(
            "lfoot",
            "ltibia",
            [0.0, -0.1, 1.0],
            0.10,
            [-90.0, 0.0, 20.0],
            &[("rx", -45.0, 90.0), ("rz", -70.0, 20.0)],
        ),
        b("rhipjoint", "root", [-0.6, -0.7, 0.3], 0.11, [0.0, 0.0, 0.0], &[]),
        b(
            "rfemur",
            "rhipjoint",
            [-0.342, -0.940, 0.0],
            0.40,
            [0.0, 0.0, -20.0],
            &[("rx", -160.0, 20.0), ("ry", -70.0, 70.0), ("rz", -70.0, 60.0)],
        ),
        b("rtibia", "rfemur", [-0.342, -0.940, 0.0], 0.40, [0.0, 0.0, -20.0], &[("rx", -10.0, 170.0)]),
        b(
            "rfoot",
            "rtibia",
            [0.0, -0.1, 1.0],
            0.10,
            [-90.0, 0.0, -20.0],
            &[("rx", -45.0, 90.0), ("rz", -20.0, 70.0)],
        ),
        b("lowerback", "root", [0.0, 1.0, 0.0], 0.11, [0.0, 0.0, 0.0], BACK),
        b("upperback", "lowerback", [0.0, 1.0, -0.02], 0.11, [0.0, 0.0, 0.0], BACK),
        b("thorax", "upperback", [0.0, 1.0, -0.02], 0.11, [0.0, 0.0, 0.0], BACK),
        b("lowerneck", "thorax", [0.0, 0.99, 0.14], 0.09, [0.0, 0.0, 0.0], NECK),
        b("upperneck", "lowerneck", [0.0, 1.0, -0.05], 0.09, [0.0, 0.0, 0.0], NECK),
        b("head", "upperneck", [0.0, 1.0, 0.0], 0.10, [0.0, 0.0, 0.0], NECK),
        b(
            "lclavicle",
            "thorax",
            [0.93, 0.37, 0.0],
            0.17,
            [0.0, 0.0, -20.0],
            &[("ry", -20.0, 10.0), ("rz", -20.0, 0.0)],
        ),
        b(
            "lhumerus",
            "lclavicle",
            [1.0, 0.0, 0.0],
            0.29,
            [180.0, -30.0, -90.0],
            &[("rx", -60.0, 90.0), ("ry", -90.0, 90.0), ("rz", -90.0, 90.0)],
        ),
        b("lradius", "lhumerus", [1.0, 0.0, 0.0], 0.24, [180.0, -30.0, -90.0], &[("rx", -10.0, 170.0)]),
        b("lwrist", "lradius", [1.0, 0.0, 0.0], 0.07, [0.0, 90.0, 90.0], &[("ry", -180.0, 0.0)]),
        b(
            "lhand",
            "lwrist",
            [1.0, 0.0, 0.0],
            0.08,
            [0.0, 90.0, 90.0],
            &[("rz", -45.0, 45.0), ("rx", -90.0, 90.0)],
        ),
        b(
            "rclavicle",
            "thorax",
            [-0.93, 0.37, 0.0],
            0.17,
            [0.0, 0.0, 20.0],
            &[("ry", -10.0, 20.0), ("rz", 0.0, 20.0)],
        ),
        b(
            "rhumerus",
            "rclavicle",
            [-1.0, 0.0, 0.0],
            0.29,
            [180.0, 30.0, 90.0],
            &[("rx", -90.0, 60.0), ("ry", -90.0, 90.0), ("rz", -90.0, 90.0)],
        ),
        b("rradius", "rhumerus", [-1.0, 0.0, 0.0], 0.24, [180.0, 30.0, 90.0], &[("rx", -10.0, 170.0)]),
        b("rwrist", "rradius", [-1.0, 0.0, 0.0], 0.07, [0.0, -90.0, -90.0], &[("ry", -180.0, 0.0)]),
        b(
            "rhand",
            "rwrist",
            [-1.0, 0.0, 0.0],
            0.08,
            [0.0, -90.0, -90.0],
            &[("rx", -90.0, 90.0), ("rz", -45.0, 45.0)],
        ),
        b(
            "rthumb",
            "rwrist",
            [-0.7, 0.0, 0.7],
            0.05,
            [-90.0, -45.0, 0.0],
            &[("rx", -45.0, 45.0), ("rz", -45.0, 45.0)],
        ),
    ]
}

/// Formats a number the way the CMU files do: plain decimals, no trailing noise.
fn num(v: f32) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".to_owned() } else { s.to_owned() }
}

/// The skeleton, `assets/mocap/sample.asf`.
#[must_use]
pub fn asf() -> String {
    let mut out = String::new();
    out.push_str(
        "# Sample Acclaim skeleton written by bevy_jacobian_ik (examples/support/mocap_sample.rs).\n",
    );
    out.push_str("# CMU layout and names, lengths in inches x 0.45, angles in degrees.\n");
    out.push_str(
        ":version 1.10\n:name bevy_jacobian_ik_sample\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n",
    );
    out.push_str(":documentation\n   A small humanoid for tests and the `asf` example.\n   Free to use (MIT OR Apache-2.0).\n");
    out.push_str(":root\n   order TX TY TZ RX RY RZ\n   axis XYZ\n   position 0 0 0\n   orientation 0 0 0\n");
    out.push_str(":bonedata\n");
    for (i, bone) in bones().iter().enumerate() {
        let d = glam::Vec3::from(bone.direction).normalize();
        let _ = writeln!(out, "  begin\n     id {}\n     name {}", i + 1, bone.name);
        let _ = writeln!(out, "     direction {} {} {}", num(d.x), num(d.y), num(d.z));
        let _ = writeln!(out, "     length {}", num(bone.length / METERS_PER_UNIT));
        let _ =
            writeln!(out, "     axis {} {} {}  XYZ", num(bone.axis[0]), num(bone.axis[1]), num(bone.axis[2]));
        if !bone.dof.is_empty() {
            let names: Vec<&str> = bone.dof.iter().map(|d| d.0).collect();
            let _ = writeln!(out, "    dof {}", names.join(" "));
            for (k, (_, lo, hi)) in bone.dof.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "    {}({} {})",
                    if k == 0 { "limits " } else { "       " },
                    num(*lo),
                    num(*hi)
                );
            }
        }
        out.push_str("  end\n");
    }
    out.push_str(":hierarchy\n  begin\n");
    let all = bones();
    let mut parents: Vec<&str> = vec!["root"];
    parents.extend(all.iter().map(|b| b.name));
    for parent in parents {
        let children: Vec<&str> = all.iter().filter(|b| b.parent == parent).map(|b| b.name).collect();
        if !children.is_empty() {
            let _ = writeln!(out, "    {parent} {}", children.join(" "));
        }
    }
    out.push_str("  end\n");
    out
}

/// The value of channel `channel` of bone `bone` at time `t` seconds, degrees (root translation
/// in file units), kept strictly inside the bone's limits.
pub fn value(bone: &SampleBone, channel: usize, t: f32) -> f32 {
    let (name, lo, hi) = bone.dof[channel];
    let w = core::f32::consts::TAU * t / 2.0; // one cycle per two seconds
    let raw = match (bone.name, name) {
        // Upper arm out to the side, twisted so that the elbow's hinge points forwards and the
        // forearm stands up; the forearm waves from side to side.
        ("rhumerus", "rx") => 5.0 * w.sin(),
        ("rhumerus", "ry") => -60.0,
        ("rhumerus", "rz") => -10.0,
        ("rradius", "rx") => 85.0 + 25.0 * (2.0 * w).sin(),
        ("rwrist", "ry") => -90.0,
        // The left arm hangs, slightly bent.
        ("lhumerus", "rx") => -30.0,
        ("lhumerus", "rz") => 80.0 + 3.0 * w.sin(),
        ("lradius", "rx") => 20.0,
        ("lwrist", "ry") => -90.0,
        ("lfemur" | "rfemur", "rx") => -5.0 + 2.0 * w.cos(),
        ("ltibia" | "rtibia", "rx") => 8.0 - 3.0 * w.cos(),
        ("lowerback" | "upperback", "rz") => 2.0 * w.sin(),
        ("thorax", "ry") => 5.0 * w.sin(),
        ("head", "ry") => 10.0 * (0.5 * w).sin(),
        _ => 0.0,
    };
    raw.clamp(lo + 0.5, hi - 0.5)
}

/// The motion, `assets/mocap/wave.amc`: 240 frames.
#[must_use]
pub fn amc() -> String {
    let all = bones();
    let mut out = String::new();
    out.push_str(
        "# Sample motion written by bevy_jacobian_ik (examples/support/mocap_sample.rs): standing, waving.\n",
    );
    out.push_str(":FULLY-SPECIFIED\n:DEGREES\n");
    for frame in 1..=240u32 {
        let t = (frame - 1) as f32 / 120.0;
        let w = core::f32::consts::TAU * t / 2.0;
        let _ = writeln!(out, "{frame}");
        // Hips 0.93 m up, swaying 1 cm sideways.
        let _ = writeln!(
            out,
            "root {} {} {} {} {} {}",
            num(0.01 * w.sin() / METERS_PER_UNIT),
            num(0.93 / METERS_PER_UNIT),
            num(0.0),
            num(0.0),
            num(3.0 * w.sin()),
            num(0.0)
        );
        for bone in all.iter().filter(|b| !b.dof.is_empty()) {
            let values: Vec<String> = (0..bone.dof.len()).map(|c| num(value(bone, c, t))).collect();
            let _ = writeln!(out, "{} {}", bone.name, values.join(" "));
        }
    }
    out
}
