//! Debug drawing of chains with gizmos (feature `gizmos`): add [`IkGizmosPlugin`].
//!
//! Draws, for every [`IkChain`], its bones (joint to joint along the chain's path), the target,
//! the effector, the error segment between them and, optionally, an arc per limited hinge showing
//! its range. Runs in [`PostUpdate`] after transform propagation, only while the [`IkGizmos`]
//! group is enabled in the `GizmoConfigStore`.

use bevy::color::palettes::css;
use bevy::gizmos::config::{GizmoConfigGroup, GizmoConfigStore};
use bevy::prelude::*;
use bevy::transform::TransformSystems;

use crate::components::{Bone, BoneWritten, IkChain, IkStatus};
use crate::solver::{Joint, find_path};
use crate::systems::placed_root;

/// Gizmo config group of IK debug drawing; toggle it with
/// `GizmoConfigStore::config_mut::<IkGizmos>().0.enabled`.
#[derive(Clone, Debug, PartialEq, Reflect, GizmoConfigGroup)]
#[reflect(Default)]
pub struct IkGizmos {
    /// Lines along each chain's bones.
    pub bones: bool,
    /// A sphere on each chain's target.
    pub target: bool,
    /// A cross on each chain's effector and the segment from it to the target.
    pub effector: bool,
    /// Arcs showing the range of each limited single-axis bone (hinge).
    pub limits: bool,
    /// Size of spheres, crosses and arcs, as a fraction of the chain's length.
    pub scale: f32,
}

impl Default for IkGizmos {
    fn default() -> Self {
        Self { bones: true, target: true, effector: true, limits: false, scale: 0.04 }
    }
}

/// Adds [`IkGizmos`] drawing. Needs `IkPlugin` and Bevy's gizmo plugin (part of
/// `DefaultPlugins`).
#[derive(Debug, Default, Clone)]
pub struct IkGizmosPlugin;

impl Plugin for IkGizmosPlugin {
    fn build(&self, app: &mut App) {
        app.init_gizmo_group::<IkGizmos>().add_systems(
            PostUpdate,
            draw_chains
                .after(TransformSystems::Propagate)
                .run_if(|store: Res<GizmoConfigStore>| store.config::<IkGizmos>().0.enabled),
        );
    }
}

fn draw_chains(
    mut gizmos: Gizmos<IkGizmos>,
    store: Res<GizmoConfigStore>,
    chains: Query<(&IkChain, &IkStatus)>,
    parents: Query<&ChildOf>,
    globals: Query<&GlobalTransform>,
    transforms: Query<&Transform>,
    bones: Query<(&Bone, &BoneWritten)>,
) {
    let config = store.config::<IkGizmos>().1.clone();
    for (chain, status) in &chains {
        let Ok(path) = find_path(chain.start, chain.end, |e| parents.get(e).ok().map(ChildOf::parent)) else {
            continue;
        };
        // Joint positions from start to end through the common ancestor.
        let joints: Vec<Entity> =
            path.up.iter().copied().chain([path.common_ancestor]).chain(path.down.iter().copied()).collect();
        let points: Vec<Vec3> =
            joints.iter().filter_map(|&e| globals.get(e).ok().map(GlobalTransform::translation)).collect();
        let length: f32 = points.windows(2).map(|w| w[0].distance(w[1])).sum();
        let size = (length * config.scale).max(1e-4);
        let color = if status.problem.is_some() {
            css::RED
        } else if status.reached {
            css::LIME
        } else {
            css::ORANGE
        };
        if config.bones {
            gizmos.linestrip(points.iter().copied(), color);
        }
        let target = globals.get(chain.target).map(GlobalTransform::translation).ok();
        let effector = globals.get(chain.end).map(|g| g.transform_point(chain.effector_offset)).ok();
        if config.target
            && let Some(t) = target
        {
            gizmos.sphere(Isometry3d::from_translation(t), size, css::DEEP_SKY_BLUE);
        }
        if config.effector
            && let (Some(e), Some(t)) = (effector, target)
        {
            match (chain.aim, globals.get(chain.end)) {
                // A look-at: the aimed ray, as long as the distance to the target.
                (Some(axis), Ok(end)) => {
                    let from = end.translation();
                    let axis = Vec3::from(crate::solver::body::unit_direction(axis));
                    let ray = (end.rotation() * axis).normalize_or_zero() * from.distance(t);
                    gizmos.line(from, from + ray, css::YELLOW);
                    gizmos.line(from + ray, t, css::MAGENTA);
                }
                _ => {
                    gizmos.cross(Isometry3d::from_translation(e), size, css::YELLOW);
                    gizmos.line(e, t, css::MAGENTA);
                }
            }
        }
        if config.limits {
            for (k, &joint) in joints.iter().enumerate() {
                let (Ok((bone, written)), Ok(global)) = (bones.get(joint), globals.get(joint)) else {
                    continue;
                };
                if bone.dof.count() != 1 {
                    continue;
                }
                let axis = (0..3).find(|&a| bone.dof.has(a)).unwrap_or(0);
                let (lo, hi) = (bone.min[axis], bone.max[axis]);
                if !(lo.is_finite() && hi.is_finite()) {
                    continue;
                }
                // The arc lies in the plane normal to the hinge's rest axis, through the joint:
                // the angle turns about the coordinate axis its Euler order gives it, in the
                // bone's axis frame.
                // (A skeleton root that IK re-placed turns in its placement, the rest of its
                // `Transform`.)
                let placed = transforms.get(joint).ok().and_then(|t| placed_root(t, written));
                let parent_rotation = match placed {
                    Some((local, _)) => global.compute_transform().rotation * local.rotation.inverse(),
                    None => parents
                        .get(joint)
                        .ok()
                        .and_then(|p| globals.get(p.parent()).ok())
                        .map_or(Quat::IDENTITY, |g| g.compute_transform().rotation),
                };
                // The bone's direction: towards its child on the chain, or the effector offset at
                // the end.
                let child = [k + 1, k.wrapping_sub(1)]
                    .into_iter()
                    .filter_map(|c| joints.get(c))
                    .find(|&&c| parents.get(c).is_ok_and(|p| p.parent() == joint));
                let along = match child {
                    Some(&c) => transforms.get(c).map_or(Vec3::ZERO, |t| t.translation),
                    None if joint == chain.end => chain.effector_offset,
                    None => Vec3::ZERO,
                };
                let Some(arc) = limit_arc(bone, axis, along) else { continue };
                let rotation = parent_rotation * arc;
                // At most a full turn: the gizmo's resolution grows with the angle, and limits of
                // ±1e30 would ask for billions of points every frame.
                gizmos.arc_3d(
                    (hi - lo).min(core::f32::consts::TAU),
                    size * 3.0,
                    Isometry3d::new(global.translation(), rotation),
                    css::WHITE,
                );
            }
        }
    }
}

/// The rotation, in the bone's parent, of the limit arc of the hinge whose free angle is number
/// `free`, for a bone whose offset to the next joint is `along` (in its own frame): local Y the
/// hinge's axis, local X the bone's direction at the lower limit projected on the plane the
/// hinge turns it in (so the arc spans where the bone can point; a right arm's bone along −X
/// too). The bone's other two angles are locked but need not be zero (they are read from the
/// animated pose): the axis and the direction are the solver's own, from the joint at the lower
/// limit. `None` when the bone's rest, frame or locked angles cannot make a rotation.
fn limit_arc(bone: &Bone, free: usize, along: Vec3) -> Option<Quat> {
    // Normalised as the solver uses them.
    let frame = Vec4::from(bone.frame).try_normalize().map(Quat::from_vec4)?;
    let rest = Quat::from_vec4(bone.rest.map_or(Some(Vec4::W), |q| Vec4::from(q).try_normalize())?);
    if !bone.angles.is_finite() {
        return None;
    }
    let mut angles = bone.angles;
    angles[free] = bone.min[free];
    let joint = Joint { rest, frame, euler: bone.euler, angles, ..Joint::new(Vec3::ZERO, bone.dof) };
    let (rotation, axes) = joint.rotation_and_axes();
    let hinge = Vec3::from(axes[free]);
    let direction = rotation * along;
    let start = (direction - hinge * direction.dot(hinge))
        .try_normalize()
        .unwrap_or_else(|| hinge.any_orthonormal_vector());
    let arc = Quat::from_mat3(&Mat3::from_cols(start, hinge, start.cross(hinge)));
    arc.is_finite().then_some(arc)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::Dof;

    #[test]
    fn a_limit_arc_starts_where_the_bone_points_at_its_lower_limit() {
        // Left and right forearms (along +X and −X), a knee (along −Y), hinges about Y and X,
        // with and without an axis frame: the arc's first point is the bone turned to `lo`.
        let frames = [Quat::IDENTITY, Quat::from_rotation_z(0.4)];
        for (along, axis) in [(Vec3::X, 1), (-Vec3::X, 1), (-Vec3::Y, 0), (Vec3::new(0.2, -1.0, 0.1), 0)] {
            for frame in frames {
                for lo in [0.0f32, -0.5, 1.2] {
                    let hinge = [Vec3::X, Vec3::Y, Vec3::Z][axis];
                    let dof = [Dof::X, Dof::Y, Dof::Z][axis];
                    let bone =
                        Bone { frame, ..Bone::new(dof).with_limits(Vec3::splat(lo), Vec3::splat(2.0)) };
                    let arc = limit_arc(&bone, axis, along).expect("a rotation");
                    let start = arc * Vec3::X;
                    // The bone at angle `lo`: frame · R(hinge, lo) · frame⁻¹ · along.
                    let bone = frame * Quat::from_axis_angle(hinge, lo) * frame.inverse() * along;
                    let (plane_normal, bone) = (frame * hinge, bone.normalize());
                    let expected = (bone - plane_normal * bone.dot(plane_normal)).normalize();
                    assert!(
                        start.distance(expected) < 1e-5,
                        "along {along}, axis {axis}, frame {frame}, lo {lo}: {start} vs {expected}"
                    );
                    assert!((arc * Vec3::Y).distance(frame * hinge) < 1e-5);
                }
            }
        }
    }

    #[test]
    fn a_limit_arc_follows_the_locked_angles_of_its_hinge() {
        // A hinge whose two locked angles are not zero, free on each of the three angles (so its
        // factor comes first, in the middle and last of the product), in intrinsic, extrinsic
        // and proper Euler orders, with and without a rest rotation and an axis frame: the
        // arc's plane is normal to the hinge's axis as the solver's own joint rotation turns it
        // (the same way round: the arc sweeps by +angle about it), and its first point is where
        // that rotation puts the bone at the lower limit, projected on the plane.
        let along = Vec3::new(0.1, -1.0, 0.2);
        let lo = -0.7f32;
        for euler in [EulerRot::XYZ, EulerRot::YXZ, EulerRot::ZYX, EulerRot::XZYEx, EulerRot::ZXZ] {
            for (rest, frame) in [
                (Quat::IDENTITY, Quat::IDENTITY),
                (Quat::from_rotation_y(0.6), Quat::from_rotation_z(0.4) * Quat::from_rotation_x(-0.2)),
            ] {
                for free in 0..3 {
                    let dof = [Dof::X, Dof::Y, Dof::Z][free];
                    let mut angles = Vec3::new(0.3, -0.45, 0.25);
                    angles[free] = 0.0;
                    let bone = Bone {
                        rest: Some(rest),
                        frame,
                        angles,
                        ..Bone::new(dof).with_euler(euler).with_limits(Vec3::splat(lo), Vec3::splat(1.0))
                    };
                    let arc = limit_arc(&bone, free, along).expect("a rotation");
                    // The bone's tip as the solver turns it.
                    let tip = |a: f32| {
                        let mut posed = angles;
                        posed[free] = a;
                        Joint { rest, frame, euler, angles: posed, ..Joint::new(Vec3::ZERO, dof) }.rotation()
                            * along
                    };
                    // The hinge's axis: the normal of the circle the tip runs on as the angle grows.
                    let (p0, p1, p2) = (tip(lo), tip(lo + 0.5), tip(lo + 1.0));
                    let axis = (p1 - p0).cross(p2 - p1).normalize();
                    let normal = arc * Vec3::Y;
                    let what = format!("{euler:?}, free {free}, rest {rest}");
                    assert!(normal.distance(axis) < 1e-4, "{what}: plane normal {normal} vs axis {axis}");
                    let bone_dir = tip(lo).normalize();
                    let expected = (bone_dir - normal * bone_dir.dot(normal)).normalize();
                    let start = arc * Vec3::X;
                    assert!(start.distance(expected) < 1e-4, "{what}: {start} vs {expected}");
                }
            }
        }
        // NaN locked angles (an inspector's edit) draw no arc.
        let bone = Bone { angles: Vec3::new(0.0, f32::NAN, 0.0), ..Bone::new(Dof::X) };
        assert_eq!(limit_arc(&bone, 0, along), None);
    }
}
