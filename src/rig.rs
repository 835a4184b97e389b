//! Rig presets: degrees of freedom, limits and stiffness by body part, for skeletons that carry
//! no IK data of their own.
//!
//! [`classify`] reads a bone name in any of the common humanoid conventions and says which body
//! part and side it is:
//!
//! | convention | examples |
//! |---|---|
//! | Mixamo | `mixamorig:LeftArm`, `mixamorig:LeftForeArm`, `mixamorig:RightUpLeg`, `mixamorig:Spine1` |
//! | VRM humanoid | `leftUpperArm`, `leftLowerArm`, `rightUpperLeg`, `upperChest`, `leftThumbProximal` |
//! | Blender (`.L`/`.R`) | `upper_arm.L`, `forearm.R`, `thigh.L`, `shin.R`, `spine.001`, `toe.L`; Rigify's `spine.003` (chest) to `spine.006` (head) |
//! | CMU mocap (ASF) | `lhumerus`, `rradius`, `lwrist`, `rfemur`, `ltibia`, `lowerback`, `thorax` |
//! | 3ds Max Biped | `Bip01 L UpperArm`, `Bip01 R Forearm`, `Bip01 L Calf`, `Bip001 R Hand`, `Bip01 L Finger0` (thumb), `Bip01_L_Forearm` |
//! | Unreal mannequin | `upperarm_l`, `lowerarm_r`, `thigh_l`, `calf_r`, `ball_r` (toes), `neck_01` |
//! | Mixamo without the colon, Autodesk's Human IK | `mixamorigLeftForeArm`, `Character1_LeftForeArm` |
//! | the bundled humanoid | `LeftUpperArm`, `LeftForearm`, `RightThigh`, `RightShin`, `Chest` |
//!
//! [`preset_bone`] turns a classified bone into a [`Bone`]. Local bone axes differ between
//! exporters, so the limits are not written against the bone's own X, Y and Z: the bone's axis
//! [`frame`](Bone::frame) is derived from the rest pose instead. With `d` the bone's direction
//! (towards its children) and `f` the character's forward (both in the bone's frame):
//! - angle `x` turns about `e₁ = normalize(f × d)`: flexion and extension (forward and back);
//! - angle `y` turns about `e₂ = d`: twist;
//! - angle `z` turns about `e₃ = e₁ × d`: abduction and adduction (sideways).
//!
//! Hinges (elbow, knee, fingers, toes) have only `x`, about the limb's bend axis: the normal of
//! the plane of the bone and its parent when the rest pose is bent, and otherwise the axis that
//! takes an elbow's hand forwards, a knee's foot backwards or a finger towards the palm (about
//! the knuckle line, along the character's forward), oriented so that positive `x` is flexion. Right-side limits are the left ones mirrored (`y` and `z` negated).

use bevy::math::{EulerRot, Mat3, Quat, Vec3};

use crate::components::Bone;
use crate::solver::Dof;

/// Which side of the body a bone is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// The character's left (+X for a glTF character facing +Z).
    Left,
    /// The character's right.
    Right,
    /// On the midline (spine, neck, head).
    Center,
}

/// A body part, as far as IK limits go.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum BodyPart {
    /// The root of the legs and spine (no preset angles: it moves the whole body).
    Hips,
    /// A lower or middle spine joint.
    Spine,
    /// The top of the spine.
    Chest,
    /// The neck.
    Neck,
    /// The head.
    Head,
    /// Clavicle (Mixamo and VRM call it the shoulder).
    Clavicle,
    /// Upper arm (the shoulder joint).
    UpperArm,
    /// Forearm (the elbow hinge).
    Forearm,
    /// Hand (the wrist).
    Hand,
    /// A thumb joint.
    Thumb,
    /// A joint of another finger.
    Finger,
    /// Thigh (the hip joint).
    Thigh,
    /// Shin (the knee hinge).
    Shin,
    /// Foot (the ankle).
    Foot,
    /// Toes.
    Toes,
}

/// A body part and side read off a bone name by [`classify`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BoneClass {
    /// The body part.
    pub part: BodyPart,
    /// Its side.
    pub side: Side,
}

/// CMU ASF limb names, which carry their side as a leading `l` or `r`.
const CMU_LIMBS: [(&str, BodyPart); 11] = [
    ("clavicle", BodyPart::Clavicle),
    ("humerus", BodyPart::UpperArm),
    ("radius", BodyPart::Forearm),
    ("wrist", BodyPart::Hand),
    ("hand", BodyPart::Hand),
    ("fingers", BodyPart::Finger),
    ("thumb", BodyPart::Thumb),
    ("femur", BodyPart::Thigh),
    ("tibia", BodyPart::Shin),
    ("foot", BodyPart::Foot),
    ("toes", BodyPart::Toes),
];

/// Reads a bone's body part and side from its name (see the module docs for the conventions).
/// `None` for names that are not a humanoid joint (roots, end sites, twist helpers, tails).
#[must_use]
pub fn classify(name: &str) -> Option<BoneClass> {
    // Namespaces (`mixamorig:`, `Armature|`), then exporter prefixes and numeric suffixes.
    let name = name.rsplit([':', '|']).next().unwrap_or(name);
    let mut lower = name.to_ascii_lowercase();
    // Mixamo's namespace without its colon (`mixamorigLeftArm`, as three.js-style exports write
    // it) and Autodesk's Human IK character prefix (`Character1_LeftForeArm`).
    if let Some(rest) = lower.strip_prefix("mixamorig") {
        lower = rest.trim_start_matches(['_', '.']).to_owned();
    } else if let Some(rest) = lower.strip_prefix("character")
        && let Some(rest) = rest.trim_start_matches(|c: char| c.is_ascii_digit()).strip_prefix('_')
    {
        lower = rest.to_owned();
    }
    // Blender's Rigify metarig numbers its whole trunk `spine`: `.003` is the chest, `.004` and
    // `.005` the neck, `.006` the head (plain `spine`, its hips, stays a spine bone: most
    // conventions use that name for the lower back).
    if let Some(number) = lower.trim_start_matches("def-").strip_prefix("spine.")
        && let Ok(number) = number.parse::<u32>()
    {
        let part = match number {
            0..=2 => BodyPart::Spine,
            3 => BodyPart::Chest,
            4 | 5 => BodyPart::Neck,
            _ => BodyPart::Head,
        };
        return Some(BoneClass { part, side: Side::Center });
    }
    let mut biped = false;
    for prefix in ["b_", "def-", "def_", "bip01_", "bip01 ", "bip001_", "bip001 ", "j_bip_"] {
        if let Some(rest) = lower.strip_prefix(prefix) {
            biped |= prefix.starts_with("bip0");
            lower = rest.to_owned();
        }
    }
    if ["twist", "end", "tail", "ik", "nub"].iter().any(|w| lower.contains(w)) {
        return None;
    }
    // 3ds Max Biped: `Bip01 L UpperArm`, and its first finger (`Finger0`, `Finger01`, …) is
    // the thumb.
    if biped {
        for (prefix, side) in [("l ", "left"), ("r ", "right"), ("l_", "left"), ("r_", "right")] {
            if let Some(rest) = lower.strip_prefix(prefix) {
                let class = classify(&format!("{side}{rest}"))?;
                let thumb = rest.starts_with("finger0");
                return Some(if thumb { BoneClass { part: BodyPart::Thumb, ..class } } else { class });
            }
        }
    }
    // Blender's `.L` / `_R` suffixes and `L_` prefixes.
    let mut side = Side::Center;
    for (suffix, s) in [(".l", Side::Left), ("_l", Side::Left), (".r", Side::Right), ("_r", Side::Right)] {
        if let Some(rest) = lower.strip_suffix(suffix) {
            lower = rest.to_owned();
            side = s;
        } else if let Some(pos) = lower.find(&format!("{suffix}.")) {
            // `upper_arm.L.001`
            lower.replace_range(pos..pos + 2, "");
            side = s;
        }
    }
    if side == Side::Center {
        for (prefix, s) in
            [("left", Side::Left), ("right", Side::Right), ("l_", Side::Left), ("r_", Side::Right)]
        {
            if let Some(rest) = lower.strip_prefix(prefix) {
                lower = rest.to_owned();
                side = s;
                break;
            }
        }
    }
    if side == Side::Center {
        for (limb, part) in CMU_LIMBS {
            for (prefix, s) in [('l', Side::Left), ('r', Side::Right)] {
                if lower.strip_prefix(prefix) == Some(limb) {
                    return Some(BoneClass { part, side: s });
                }
            }
        }
    }
    let core: String = lower.chars().filter(|c| c.is_ascii_alphabetic()).collect();
    let has = |words: &[&str]| words.iter().any(|w| core.contains(w));
    let part = if has(&["thumb"]) {
        BodyPart::Thumb
    } else if has(&["index", "middle", "ring", "little", "pinky", "finger"]) {
        BodyPart::Finger
    } else if has(&["forearm", "lowerarm", "radius", "elbow"]) {
        BodyPart::Forearm
    } else if has(&["upperarm", "humerus"]) || core == "arm" {
        BodyPart::UpperArm
    } else if has(&["clavicle", "collar", "shoulder"]) {
        BodyPart::Clavicle
    } else if has(&["hand", "wrist"]) {
        BodyPart::Hand
    } else if has(&["upleg", "upperleg", "thigh", "femur"]) || core == "hip" {
        // (`LeftHip` in BVH and Kinect skeletons is the thigh's joint.)
        BodyPart::Thigh
    } else if has(&["lowerleg", "shin", "calf", "tibia", "knee"]) || core == "leg" {
        BodyPart::Shin
    } else if has(&["toe"]) || core == "ball" {
        // (`ball_l`: the Unreal mannequin's toes.)
        BodyPart::Toes
    } else if has(&["foot", "ankle"]) {
        BodyPart::Foot
    } else if side != Side::Center {
        return None;
    } else if has(&["head"]) {
        BodyPart::Head
    } else if has(&["neck"]) {
        BodyPart::Neck
    } else if has(&["chest", "thorax", "upperback"]) {
        BodyPart::Chest
    } else if has(&["spine", "lowerback", "back", "torso", "abdomen"]) {
        BodyPart::Spine
    } else if has(&["hips", "pelvis"]) {
        BodyPart::Hips
    } else {
        return None;
    };
    let side = match part {
        BodyPart::Hips | BodyPart::Spine | BodyPart::Chest | BodyPart::Neck | BodyPart::Head => Side::Center,
        _ if side == Side::Center => return None,
        _ => side,
    };
    Some(BoneClass { part, side })
}

/// Rest-pose geometry of one bone, every vector in the bone's own frame (after its rest
/// rotation), so the preset does not depend on the exporter's axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoneGeometry {
    /// Direction from the bone's origin towards its children (unit).
    pub direction: Vec3,
    /// The parent bone's direction (unit), if there is a parent bone.
    pub parent_direction: Option<Vec3>,
    /// The character's forward (unit).
    pub forward: Vec3,
}

/// Limits of a part, left side, degrees: `(dof, min, max, stiffness)`.
fn table(part: BodyPart) -> Option<(Dof, [f32; 3], [f32; 3], f32)> {
    use BodyPart as P;
    Some(match part {
        P::Hips => return None,
        P::Spine => (Dof::XYZ, [-15.0, -15.0, -10.0], [15.0, 15.0, 10.0], 4.0),
        P::Chest => (Dof::XYZ, [-10.0, -10.0, -8.0], [10.0, 10.0, 8.0], 4.0),
        P::Neck => (Dof::XYZ, [-30.0, -40.0, -25.0], [30.0, 40.0, 25.0], 2.0),
        P::Head => (Dof::XYZ, [-40.0, -60.0, -30.0], [40.0, 60.0, 30.0], 1.5),
        P::Clavicle => (Dof::XZ, [-15.0, 0.0, -20.0], [15.0, 0.0, 10.0], 3.0),
        P::UpperArm => (Dof::XYZ, [-120.0, -80.0, -150.0], [60.0, 80.0, 90.0], 1.0),
        P::Forearm => (Dof::X, [0.0; 3], [150.0, 0.0, 0.0], 1.0),
        P::Hand => (Dof::XYZ, [-70.0, -30.0, -30.0], [70.0, 30.0, 30.0], 1.0),
        P::Thumb => (Dof::XZ, [-10.0, 0.0, -30.0], [60.0, 0.0, 30.0], 1.0),
        P::Finger => (Dof::X, [-10.0, 0.0, 0.0], [90.0, 0.0, 0.0], 1.0),
        P::Thigh => (Dof::XYZ, [-110.0, -40.0, -50.0], [30.0, 40.0, 25.0], 1.0),
        P::Shin => (Dof::X, [0.0; 3], [150.0, 0.0, 0.0], 1.0),
        P::Foot => (Dof::XYZ, [-30.0, -15.0, -20.0], [45.0, 15.0, 20.0], 1.0),
        P::Toes => (Dof::X, [-50.0, 0.0, 0.0], [30.0, 0.0, 0.0], 1.0),
    })
}

/// The preset stiffness of a body part: 4 for the spine and chest, 3 for clavicles, 2 for the
/// neck, 1.5 for the head, 1 for the limbs (and for the hips, which get no preset bone).
#[must_use]
pub fn preset_stiffness(part: BodyPart) -> f32 {
    table(part).map_or(1.0, |t| t.3)
}

/// Whether the part is a hinge whose flexion takes the child forwards (`true`: elbow) or
/// backwards (`false`: knee, toes); `None` for ball joints and fingers (which curl towards the
/// palm, see [`preset_frame`]).
fn hinge_flexes_forward(part: BodyPart) -> Option<bool> {
    match part {
        BodyPart::Forearm => Some(true),
        BodyPart::Shin | BodyPart::Toes => Some(false),
        _ => None,
    }
}

/// Unit vector perpendicular to `d`, preferring `a` projected off `d`, else `b`.
fn perpendicular(d: Vec3, a: Vec3, b: Vec3) -> Vec3 {
    (a - d * a.dot(d))
        .try_normalize()
        .or_else(|| (b - d * b.dot(d)).try_normalize())
        .unwrap_or_else(|| d.any_orthonormal_vector())
}

/// The axis frame of a bone: columns `(e₁, e₂, e₃)` as in the module docs.
///
/// A finger's straight rest pose gives no bend plane: it curls about the line across the
/// knuckles, which in both common rest poses (arms out palms down, arms hanging palms in) runs
/// along the character's forward, oriented by the side so that positive `x` curls it towards
/// the palm.
#[must_use]
pub fn preset_frame(class: BoneClass, geometry: &BoneGeometry) -> Quat {
    let d = geometry.direction.try_normalize().unwrap_or(Vec3::Y);
    let f = geometry.forward;
    let part = class.part;
    // The hinge axis a straight rest pose gets, if the part is a hinge.
    let straight = match (part, hinge_flexes_forward(part)) {
        (BodyPart::Finger, _) => {
            // `a × d` is the palm: down with the arms out (d along ±X), inwards with them hanging
            // (d = −Y), for `a = ∓f` on the left and the right (left is `up × forward`).
            let sign = if class.side == Side::Right { 1.0 } else { -1.0 };
            Some(perpendicular(d, f, Vec3::Z) * sign)
        }
        // `f × d` turns `d` towards `−f`: backwards. For a bone along the forward (toes) that
        // cross product is tiny and its sign follows the slightest tilt (a toe 2° up got the
        // axis of one 2° down, reversed: positive `x` lifted it); there the side axis comes
        // from the parent (the foot, forward and down), whose `f × a` has the sign of a toe
        // tilted down, for which positive `x` curls it down.
        (_, Some(forward)) => {
            let side = f.cross(d);
            let side = if side.length() >= 0.3 {
                side
            } else {
                geometry.parent_direction.map(|a| f.cross(a)).filter(|s| s.length() >= 0.3).unwrap_or(side)
            };
            Some(perpendicular(d, side, Vec3::X) * if forward { -1.0 } else { 1.0 })
        }
        (_, None) => None,
    };
    let e1 = match straight {
        Some(straight) => {
            // A bent rest pose shows the bend plane; flexing goes on bending the same way. Not
            // for a finger bent sideways: its first joint's parent direction is the hand's (the
            // mean over its fingers), so a finger spread in the palm seems bent in the palm's
            // plane; only a bend across the palm (within 60° of the straight hinge's plane) is
            // a curl.
            let bent = geometry
                .parent_direction
                .map(|a| a.cross(d))
                .filter(|n| n.length() > 0.1)
                .map(Vec3::normalize)
                .filter(|n| part != BodyPart::Finger || n.dot(straight).abs() >= 0.5);
            match bent {
                // `a × d` turns `d` further from the parent: more of the bend the rest pose shows.
                // Flip it only when that bend clearly goes against the anatomical way.
                Some(n) if n.dot(straight) < -0.5 => -n,
                Some(n) => n,
                None => straight,
            }
        }
        None => perpendicular(d, f.cross(d), Vec3::X),
    };
    let e2 = (d - e1 * d.dot(e1)).normalize();
    let e3 = e1.cross(e2);
    Quat::from_mat3(&Mat3::from_cols(e1, e2, e3)).normalize()
}

/// The preset [`Bone`] for a classified bone, or `None` for parts that get none (the hips).
#[must_use]
pub fn preset_bone(class: BoneClass, geometry: &BoneGeometry) -> Option<Bone> {
    let (dof, mut min, mut max, stiffness) = table(class.part)?;
    // (Hinges, fingers among them, turn about `x` only: nothing to mirror.)
    if class.side == Side::Right
        && hinge_flexes_forward(class.part).is_none()
        && class.part != BodyPart::Finger
    {
        (min, max) = ([min[0], -max[1], -max[2]], [max[0], -min[1], -min[2]]);
    }
    let deg = |v: [f32; 3]| Vec3::from(v.map(f32::to_radians));
    Some(
        Bone::new(dof)
            .with_limits(deg(min), deg(max))
            .with_euler(EulerRot::XYZ)
            .with_stiffness(Vec3::splat(stiffness))
            .with_frame(preset_frame(class, geometry)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn class(part: BodyPart, side: Side) -> Option<BoneClass> {
        Some(BoneClass { part, side })
    }

    #[test]
    fn names_of_every_convention() {
        use BodyPart as P;
        use Side::{Center as C, Left as L, Right as R};
        let cases = [
            ("mixamorig:LeftArm", class(P::UpperArm, L)),
            ("mixamorig:LeftForeArm", class(P::Forearm, L)),
            ("mixamorig:RightHand", class(P::Hand, R)),
            ("mixamorig:RightShoulder", class(P::Clavicle, R)),
            ("mixamorig:LeftUpLeg", class(P::Thigh, L)),
            ("mixamorig:LeftLeg", class(P::Shin, L)),
            ("mixamorig:RightToeBase", class(P::Toes, R)),
            ("mixamorig:Spine1", class(P::Spine, C)),
            ("mixamorig:Hips", class(P::Hips, C)),
            ("mixamorig:LeftHandIndex2", class(P::Finger, L)),
            ("mixamorig:HeadTop_End", None),
            ("leftUpperArm", class(P::UpperArm, L)),
            ("leftLowerArm", class(P::Forearm, L)),
            ("rightUpperLeg", class(P::Thigh, R)),
            ("rightLowerLeg", class(P::Shin, R)),
            ("upperChest", class(P::Chest, C)),
            ("leftThumbProximal", class(P::Thumb, L)),
            ("J_Bip_L_UpperArm", class(P::UpperArm, L)),
            ("upper_arm.L", class(P::UpperArm, L)),
            ("forearm.R", class(P::Forearm, R)),
            ("thigh.L", class(P::Thigh, L)),
            ("shin.R", class(P::Shin, R)),
            ("hand.L", class(P::Hand, L)),
            ("toe.L", class(P::Toes, L)),
            ("spine.001", class(P::Spine, C)),
            ("DEF-upper_arm.L.001", class(P::UpperArm, L)),
            ("lhumerus", class(P::UpperArm, L)),
            ("rradius", class(P::Forearm, R)),
            ("lwrist", class(P::Hand, L)),
            ("rfemur", class(P::Thigh, R)),
            ("ltibia", class(P::Shin, L)),
            ("lclavicle", class(P::Clavicle, L)),
            ("lowerback", class(P::Spine, C)),
            ("thorax", class(P::Chest, C)),
            ("upperneck", class(P::Neck, C)),
            ("root", None),
            ("LeftUpperArm", class(P::UpperArm, L)),
            ("RightForearm", class(P::Forearm, R)),
            ("RightShin", class(P::Shin, R)),
            ("b_RightUpperArm_06", class(P::UpperArm, R)),
            ("b_Tail01_012", None),
            ("Bip01 L UpperArm", class(P::UpperArm, L)),
            ("Bip01 R Forearm", class(P::Forearm, R)),
            ("Bip01 L Calf", class(P::Shin, L)),
            ("Bip01 R Thigh", class(P::Thigh, R)),
            ("Bip01 L Clavicle", class(P::Clavicle, L)),
            ("Bip001 R Hand", class(P::Hand, R)),
            ("Bip01 L Finger0", class(P::Thumb, L)),
            ("Bip01 L Finger02", class(P::Thumb, L)),
            ("Bip01 R Finger11", class(P::Finger, R)),
            ("Bip01 L Toe0", class(P::Toes, L)),
            ("Bip01 Spine1", class(P::Spine, C)),
            ("Bip01 Head", class(P::Head, C)),
            ("Bip01 L Finger0Nub", None),
            ("Bip01 HeadNub", None),
            ("Bip01_L_Finger0", class(P::Thumb, L)),
            ("Bip01_R_Forearm", class(P::Forearm, R)),
            // Mixamo without the namespace's colon, and Autodesk's Human IK.
            ("mixamorigLeftForeArm", class(P::Forearm, L)),
            ("mixamorigRightHand", class(P::Hand, R)),
            ("mixamorig_LeftUpLeg", class(P::Thigh, L)),
            ("mixamorigHips", class(P::Hips, C)),
            ("Character1_LeftForeArm", class(P::Forearm, L)),
            ("Character1_Spine", class(P::Spine, C)),
            // The Unreal mannequin.
            ("upperarm_l", class(P::UpperArm, L)),
            ("lowerarm_r", class(P::Forearm, R)),
            ("hand_r", class(P::Hand, R)),
            ("thigh_l", class(P::Thigh, L)),
            ("calf_r", class(P::Shin, R)),
            ("foot_l", class(P::Foot, L)),
            ("ball_r", class(P::Toes, R)),
            ("clavicle_l", class(P::Clavicle, L)),
            ("neck_01", class(P::Neck, C)),
            ("spine_03", class(P::Spine, C)),
            ("lowerarm_twist_01_l", None),
            // VRM's `J_Bip` names, more Mixamo, end bones.
            ("J_Bip_L_LowerArm", class(P::Forearm, L)),
            ("J_Bip_R_Foot", class(P::Foot, R)),
            ("mixamorig:LeftShoulder", class(P::Clavicle, L)),
            ("mixamorig:LeftToe_End", None),
            ("head_end", None),
            // Rigify's metarig trunk.
            ("spine", class(P::Spine, C)),
            ("spine.003", class(P::Chest, C)),
            ("spine.004", class(P::Neck, C)),
            ("spine.005", class(P::Neck, C)),
            ("spine.006", class(P::Head, C)),
            ("DEF-spine.006", class(P::Head, C)),
            ("f_index.01.L", class(P::Finger, L)),
            // BVH and Kinect hips.
            ("LeftHip", class(P::Thigh, L)),
            ("Hips", class(P::Hips, C)),
        ];
        for (name, expected) in cases {
            assert_eq!(classify(name), expected, "classify({name:?})");
        }
    }

    #[test]
    fn hinge_frames_flex_the_anatomical_way_whatever_the_local_axes() {
        // The same straight arm hanging down, described in three different local frames.
        for local in
            [Quat::IDENTITY, Quat::from_rotation_z(1.0), Quat::from_euler(EulerRot::YXZ, 0.4, 2.0, -1.0)]
        {
            let to_local = |v: Vec3| local.inverse() * v;
            let geometry = BoneGeometry {
                direction: to_local(Vec3::NEG_Y),
                parent_direction: Some(to_local(Vec3::NEG_Y)),
                forward: to_local(Vec3::Z),
            };
            let left = |part| BoneClass { part, side: Side::Left };
            let elbow = preset_frame(left(BodyPart::Forearm), &geometry);
            let knee = preset_frame(left(BodyPart::Shin), &geometry);
            // Positive x (about the frame's X axis) by 90°: the child's direction afterwards.
            let bend =
                |frame: Quat| local * (Quat::from_axis_angle(frame * Vec3::X, 1.5) * geometry.direction);
            assert!(bend(elbow).dot(Vec3::Z) > 0.9, "elbow flexion must go forwards: {}", bend(elbow));
            assert!(bend(knee).dot(Vec3::NEG_Z) > 0.9, "knee flexion must go backwards: {}", bend(knee));
        }
    }

    #[test]
    fn toes_along_the_forward_curl_down_whatever_their_tilt() {
        // A foot going forward and down, its toes along the forward tilted 2° up, level and
        // 2° down, in a twisted local frame: positive x curls each toe down (a toe 2° up used
        // to get the reversed axis and lift).
        let local = Quat::from_euler(EulerRot::YXZ, 0.4, 2.0, -1.0);
        let to_local = |v: Vec3| local.inverse() * v;
        for tilt in [0.035f32, 0.0, -0.035] {
            let toe = Vec3::new(0.0, tilt, 1.0).normalize();
            let geometry = BoneGeometry {
                direction: to_local(toe),
                parent_direction: Some(to_local(Vec3::new(0.0, -0.7, 0.7).normalize())),
                forward: to_local(Vec3::Z),
            };
            for side in [Side::Left, Side::Right] {
                let frame = preset_frame(BoneClass { part: BodyPart::Toes, side }, &geometry);
                let curled = local * (Quat::from_axis_angle(frame * Vec3::X, 0.5) * geometry.direction);
                assert!(curled.y < toe.y - 0.3, "{side:?} toe tilted {tilt}: curled to {curled}");
            }
        }
    }

    #[test]
    fn straight_fingers_curl_towards_the_palm() {
        // Arms out, palms down (a T-pose: the left arm along +X with forward +Z), and arms
        // hanging with the palms in, each finger straight, in a twisted local frame: positive x
        // curls the finger down, then inwards (before, the straight-finger axis was `f × d`, and
        // a T-pose finger swung sideways, level).
        let local = Quat::from_euler(EulerRot::YXZ, 0.4, 2.0, -1.0);
        let to_local = |v: Vec3| local.inverse() * v;
        for (side, out) in [(Side::Left, Vec3::X), (Side::Right, Vec3::NEG_X)] {
            for (direction, palm) in [(out, Vec3::NEG_Y), (Vec3::NEG_Y, -out)] {
                let geometry = BoneGeometry {
                    direction: to_local(direction),
                    parent_direction: Some(to_local(direction)),
                    forward: to_local(Vec3::Z),
                };
                let frame = preset_frame(BoneClass { part: BodyPart::Finger, side }, &geometry);
                let curled = local * (Quat::from_axis_angle(frame * Vec3::X, 1.2) * geometry.direction);
                assert!(
                    curled.dot(palm) > 0.9,
                    "{side:?} finger along {direction}: curled to {curled}, palm {palm}"
                );
            }
        }
    }

    #[test]
    fn spread_fingers_curl_towards_the_palm() {
        // A left hand in a T-pose (along +X, palm down, forward +Z) whose fingers fan out in the
        // palm: the first joint's parent direction is the hand's, the mean towards all its
        // children, thumb included. The pinky, 14° off it in the palm's plane, still curls
        // down (it used to get the palm's normal as its hinge and swing sideways, level).
        let here = Vec3::ZERO;
        let kids = [
            Vec3::new(0.09, 0.0, 0.025),
            Vec3::new(0.095, 0.0, 0.005),
            Vec3::new(0.09, 0.0, -0.015),
            Vec3::new(0.08, 0.0, -0.035),
            Vec3::new(0.025, -0.01, 0.03),
        ];
        let hand = kids.iter().map(|k| *k - here).sum::<Vec3>().normalize();
        for finger in &kids[..4] {
            let geometry = BoneGeometry {
                direction: finger.normalize(),
                parent_direction: Some(hand),
                forward: Vec3::Z,
            };
            let frame = preset_frame(BoneClass { part: BodyPart::Finger, side: Side::Left }, &geometry);
            let curled = Quat::from_axis_angle(frame * Vec3::X, 1.2) * geometry.direction;
            assert!(curled.dot(Vec3::NEG_Y) > 0.85, "finger along {finger}: curled to {curled}, not down");
        }
    }

    #[test]
    fn bent_rest_pose_gives_the_bend_plane() {
        // An arm bent sideways at rest: the hinge follows that plane, not the forward hint.
        let geometry = BoneGeometry {
            direction: Vec3::new(0.5, -0.866, 0.0),
            parent_direction: Some(Vec3::NEG_Y),
            forward: Vec3::Z,
        };
        let frame = preset_frame(BoneClass { part: BodyPart::Forearm, side: Side::Left }, &geometry);
        let axis = frame * Vec3::X;
        assert!(axis.dot(Vec3::Z).abs() > 0.99, "hinge axis {axis} must be normal to the bend plane");
        // And signed so that a positive angle (the preset's limits are 0 to 150°) bends the
        // arm further the way it is bent, away from the upper arm's line, not back through it.
        let bend = |d: Vec3| d.angle_between(Vec3::NEG_Y);
        let flexed = Quat::from_axis_angle(axis, 0.2) * geometry.direction;
        assert!(
            bend(flexed) > bend(geometry.direction) + 0.19,
            "a positive angle must bend further: {} -> {}",
            bend(geometry.direction),
            bend(flexed)
        );
    }
}
