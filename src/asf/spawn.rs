//! Spawning an ASF skeleton as entities with [`Bone`]s, and AMC playback under IK.

use std::sync::Arc;

use bevy::ecs::entity::{EntityMapper, MapEntities};
use bevy::prelude::*;

use super::parse::{AmcMotion, AsfChannel, AsfError, AsfSkeleton, channel_angles, channel_translation};
use crate::components::Bone;
use crate::rig;
use crate::solver::Dof;

/// How [`spawn_asf_skeleton`] builds the entities.
#[derive(Clone, Debug, PartialEq)]
pub struct AsfSpawnSettings {
    /// Metres per file length unit; `None`: the CMU convention, `0.0254 / units.length`
    /// (lengths are inches times the `length` unit).
    pub scale: Option<f32>,
    /// Where the skeleton's root stands: the root's rest transform, and the frame AMC root
    /// motion is applied in.
    pub transform: Transform,
    /// Give bones the stiffness of their body part (spine and chest stiffer than the limbs),
    /// from [`rig::classify`] of their names; `false`: stiffness 1 everywhere.
    pub stiffness_by_name: bool,
}

impl Default for AsfSpawnSettings {
    fn default() -> Self {
        Self { scale: None, transform: Transform::IDENTITY, stiffness_by_name: true }
    }
}

/// On every entity [`spawn_asf_skeleton`] makes: which bone of the file it is and its segment.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct AsfJoint {
    /// Index into [`AsfSkeleton::bones`]; `None` for the root.
    pub bone: Option<usize>,
    /// Unit direction of the bone from this joint to its end, in the joint's own frame.
    pub direction: Vec3,
    /// Length of the bone in metres (zero for the root).
    pub length: f32,
}

impl AsfJoint {
    /// The bone's end in the joint's frame: a chain's effector offset to reach with the tip of a
    /// bone rather than its joint.
    #[must_use]
    pub fn tip(&self) -> Vec3 {
        self.direction * self.length
    }
}

/// On the root entity of a spawned skeleton: what AMC playback needs to pose it.
///
/// Reflected for inspectors (the parsed skeleton is not: it is shared data, not a setting), and
/// its joints are mapped when a scene is spawned.
#[derive(Component, Clone, Debug, Default, Reflect)]
#[reflect(Component, Debug, Default)]
#[component(map_entities)]
pub struct AsfSkeletonRoot {
    /// The parsed skeleton.
    #[reflect(ignore)]
    pub skeleton: Arc<AsfSkeleton>,
    /// Metres per file length unit.
    pub scale: f32,
    /// The root's placement ([`AsfSpawnSettings::transform`]).
    pub placement: Transform,
    /// The entity of every bone, by index into [`AsfSkeleton::bones`].
    pub joints: Vec<Entity>,
}

/// The joints are entities of the spawned skeleton.
impl MapEntities for AsfSkeletonRoot {
    fn map_entities<E: EntityMapper>(&mut self, mapper: &mut E) {
        for joint in &mut self.joints {
            *joint = mapper.get_mapped(*joint);
        }
    }
}

/// Plays an [`AmcMotion`] on the skeleton whose root entity carries this component (next to
/// [`AsfSkeletonRoot`]).
///
/// Each frame, after Bevy's animation and before IK, the bones' local rotations and the root's
/// translation and rotation are set from the motion at [`time`](Self::time), so IK chains on the
/// skeleton work on top of it exactly as on a glTF clip. Frames are interpolated (spherically for
/// rotations). Translation and length channels of bones (`tx ty tz l`) are parsed but not
/// played: the CMU skeletons animate none.
///
/// Reflected for inspectors (speed, looping and time can be tuned live; the motion itself is
/// not reflected).
#[derive(Component, Clone, Debug, Reflect)]
#[reflect(Component, Debug)]
pub struct AmcPlayback {
    /// The motion.
    #[reflect(ignore)]
    pub motion: Arc<AmcMotion>,
    /// Frames per second (CMU captures are 120).
    pub frame_rate: f32,
    /// Playback speed (1 = real time, 0 = paused).
    pub speed: f32,
    /// Start again after the last frame; otherwise hold it.
    pub looping: bool,
    /// Seconds since the first frame.
    pub time: f32,
}

impl AmcPlayback {
    /// Plays `motion` at 120 frames per second, looping.
    #[must_use]
    pub fn new(motion: impl Into<Arc<AmcMotion>>) -> Self {
        Self { motion: motion.into(), frame_rate: 120.0, speed: 1.0, looping: true, time: 0.0 }
    }

    /// Sets the frame rate.
    #[must_use]
    pub const fn with_frame_rate(mut self, frame_rate: f32) -> Self {
        self.frame_rate = frame_rate;
        self
    }

    /// The motion's length in seconds: its frames at [`frame_rate`](Self::frame_rate), the
    /// last one held for a frame when looping (it blends back into the first); `None` without
    /// a positive frame rate.
    #[must_use]
    pub fn duration(&self) -> Option<f32> {
        let count = self.motion.frames().len();
        let frames = if self.looping { count } else { count.saturating_sub(1) };
        (self.frame_rate > 0.0 && self.frame_rate.is_finite()).then(|| frames as f32 / self.frame_rate)
    }

    /// Moves [`time`](Self::time) on by `seconds` at [`speed`](Self::speed): wrapped into the
    /// motion when looping (so it never grows large enough to lose precision, and a negative
    /// speed plays backwards), held between the first and last frame otherwise. A NaN or
    /// infinite speed leaves the time where it was; a NaN or infinite time (set by the game)
    /// starts again from 0.
    pub fn advance(&mut self, seconds: f32) {
        if !self.time.is_finite() {
            self.time = 0.0;
        }
        let time = self.time + seconds * self.speed;
        if !time.is_finite() {
            return;
        }
        self.time = match self.duration() {
            Some(duration) if self.looping && duration > 0.0 => time.rem_euclid(duration),
            Some(duration) => time.clamp(0.0, duration),
            None => time,
        };
    }

    /// The fractional frame index at [`time`](Self::time): frames `floor` and `floor + 1`,
    /// blended by the fraction.
    #[must_use]
    pub fn frame_position(&self) -> f32 {
        let count = self.motion.frames().len();
        // (An infinite rate, or a product that overflows, has no frame: `inf % n` is NaN.)
        let f = (self.time * self.frame_rate).max(0.0);
        if count < 2 || !(self.frame_rate > 0.0) || !f.is_finite() {
            return 0.0;
        }
        let last = (count - 1) as f32;
        if self.looping { f % (last + 1.0) } else { f.min(last) }
    }
}

/// Spawns one entity per bone of `skeleton` (a [`Name`] with the bone's name, a [`Transform`], an
/// [`AsfJoint`], and a [`Bone`] with the file's DOF and limits when it has rotation channels),
/// parented as `:hierarchy` says, under a root entity named `root`. Returns the root.
///
/// A bone's local rotation is `C · R(dof angles) · C⁻¹` with `C` from its `axis`: its `Bone` has
/// that `C` as [`frame`](Bone::frame), identity rest, and the Euler order the `dof` line lists
/// the rotations in (CMU's `rx ry rz`: `Rz · Ry · Rx`, glam's `EulerRot::XYZEx`), angle `i` being
/// the `i`-th rotation of the line, so its limits are the file's. A bone's joint sits at the end of
/// its parent: `direction · length` of the parent, in metres. Works without a renderer; add
/// meshes to the entities to see them, and a `Visibility` to the root and every bone (as the
/// `asf` example does: Bevy warns, B0004, about a mesh whose parent has no visibility).
///
/// # Errors
/// Spawns nothing and returns an [`AsfError`] when the settings cannot place the skeleton: a
/// [`scale`](AsfSpawnSettings::scale) that is not a positive finite number, one so large that a
/// bone would land at an infinite distance, or a [`transform`](AsfSpawnSettings::transform) that
/// is not finite or has a zero scale. (With the default settings a parsed skeleton always
/// spawns: [`AsfSkeleton::parse`] checks the distances in metres.)
pub fn spawn_asf_skeleton(
    commands: &mut Commands,
    skeleton: &AsfSkeleton,
    settings: AsfSpawnSettings,
) -> Result<Entity, AsfError> {
    let scale = settings.scale.unwrap_or_else(|| skeleton.meters_per_unit());
    if !(scale.is_finite() && scale > 0.0) {
        return Err(AsfError::new(0, format!("the spawn scale {scale} is not a positive finite number")));
    }
    let placement = settings.transform;
    if !(placement.is_finite()
        && placement.scale.cmpne(Vec3::ZERO).all()
        && placement.rotation.length() > 0.0)
    {
        return Err(AsfError::new(0, "the spawn transform is not finite, or scales by zero"));
    }
    // The farthest any joint can be from the root's placement, in metres, in any pose.
    let mut distance = vec![0.0_f32; skeleton.bones().len()];
    let root_distance = (skeleton.root.position * scale).length();
    // The root itself too (a skeleton of no bones has nothing else to check).
    if !(root_distance.is_finite() && placement.transform_point(skeleton.root.position * scale).is_finite()) {
        return Err(AsfError::new(
            0,
            format!("at scale {scale}, the root would stand too far from the origin"),
        ));
    }
    for index in skeleton.depth_first() {
        let bone = &skeleton.bones()[index];
        let base = bone.parent.map_or(root_distance, |p| distance[p]);
        distance[index] = base + bone.length * scale;
        let far = placement.transform_point(Vec3::splat(distance[index]));
        if !(distance[index].is_finite() && far.is_finite()) {
            return Err(AsfError::new(
                0,
                format!("at scale {scale}, bone `{}` would end too far from the origin", bone.name),
            ));
        }
    }
    let settings = AsfSpawnSettings {
        transform: Transform { rotation: placement.rotation.normalize(), ..placement },
        ..settings
    };
    let root_order = skeleton.root.rotation_order();
    let root_rotations: Vec<_> = skeleton.root.order.iter().filter_map(|c| c.rotation_axis()).collect();
    let root_frame = skeleton.root.frame();
    let mut root_bone = Bone::new(Dof::from_flags(
        !root_rotations.is_empty(),
        root_rotations.len() > 1,
        root_rotations.len() > 2,
    ))
    .with_euler(root_order.euler())
    .with_rest(settings.transform.rotation)
    .with_frame(root_frame);
    root_bone.stiffness = Vec3::splat(4.0);
    let root_transform = Transform {
        translation: settings.transform.transform_point(skeleton.root.position * scale),
        ..settings.transform
    };
    let root = commands
        .spawn((
            Name::new("root"),
            root_transform,
            AsfJoint { bone: None, direction: Vec3::ZERO, length: 0.0 },
            root_bone,
        ))
        .id();

    let mut joints = vec![Entity::PLACEHOLDER; skeleton.bones().len()];
    for index in skeleton.depth_first() {
        let bone = &skeleton.bones()[index];
        let parent = bone.parent.map_or(root, |p| joints[p]);
        let mut entity = commands.spawn((
            Name::new(bone.name.clone()),
            Transform::from_translation(skeleton.offset(index) * scale),
            AsfJoint { bone: Some(index), direction: bone.direction, length: bone.length * scale },
            ChildOf(parent),
        ));
        let rotations: Vec<(usize, (f32, f32))> = bone.rotations().collect();
        if !rotations.is_empty() {
            let mut min = Vec3::ZERO;
            let mut max = Vec3::ZERO;
            for (slot, (_, (lo, hi))) in rotations.iter().enumerate() {
                min[slot] = *lo;
                max[slot] = *hi;
            }
            let stiffness = if settings.stiffness_by_name {
                rig::classify(&bone.name).map_or(1.0, |class| rig::preset_stiffness(class.part))
            } else {
                1.0
            };
            let n = rotations.len();
            entity.insert(
                Bone::new(Dof::from_flags(true, n > 1, n > 2))
                    .with_euler(bone.rotation_order().euler())
                    .with_limits(min, max)
                    .with_stiffness(Vec3::splat(stiffness))
                    .with_rest(Quat::IDENTITY)
                    .with_frame(bone.frame()),
            );
        }
        joints[index] = entity.id();
    }
    commands.entity(root).insert(AsfSkeletonRoot {
        skeleton: Arc::new(skeleton.clone()),
        scale,
        placement: settings.transform,
        joints,
    });
    Ok(root)
}

/// Advances every [`AmcPlayback`] and poses its skeleton.
pub(crate) fn play_amc(
    // Optional: an app without `TimePlugin` (a server, a test of the IK alone) runs the plugin
    // without playing motions.
    time: Option<Res<Time>>,
    mut players: Query<(Entity, &mut AmcPlayback, &AsfSkeletonRoot)>,
    mut transforms: Query<&mut Transform>,
    // Skeletons whose motion put the root out of range, and those whose placement is not one,
    // each warned about once.
    mut out_of_range: Local<bevy::ecs::entity::EntityHashSet>,
    mut bad_placement: Local<bevy::ecs::entity::EntityHashSet>,
) {
    let Some(time) = time else { return };
    // A skeleton gone (or no longer playing) is forgotten: back, it is warned about again.
    for warned in [&mut *out_of_range, &mut *bad_placement] {
        if !warned.is_empty() {
            warned.retain(|&root| players.contains(root));
        }
    }
    for (root, mut playback, skeleton_root) in &mut players {
        playback.advance(time.delta_secs());
        let frames = playback.motion.frames();
        if frames.is_empty() {
            continue;
        }
        let position = playback.frame_position();
        let i0 = (position.floor() as usize).min(frames.len() - 1);
        let i1 = if i0 + 1 < frames.len() {
            i0 + 1
        } else if playback.looping {
            0
        } else {
            i0
        };
        let s = position - position.floor();
        let (a, b) = (&frames[i0], &frames[i1]);
        let skeleton = &skeleton_root.skeleton;

        // The root: translation channels in metres, rotation C · R · C⁻¹, in the placement's frame.
        let order = &skeleton.root.order;
        let root_frame = skeleton.root.frame();
        let root_rotation = |values: &[f32]| {
            root_frame
                * skeleton.root.rotation_order().rotation(channel_angles(order, values))
                * root_frame.conjugate()
        };
        // A frame that leaves a bone (or the root) out holds the other frame's values, not zeros.
        let (ra, rb) = held(&a.root, &b.root);
        // An axis the root's `order` does not animate stays at the `position` of the file.
        let rest = skeleton.root.position;
        let translation = root_translation(order, ra, rest).lerp(root_translation(order, rb, rest), s)
            * skeleton_root.scale;
        let rotation = root_rotation(ra).slerp(root_rotation(rb), s);
        // (The placement is a public field: the game may have set a rotation that is not one.
        // One not of unit length is normalised: it would scale the root's frames and motion.)
        let mut placement = skeleton_root.placement;
        let placement_ok = placement.is_finite() && placement.rotation.length_squared() > 1e-12;
        if placement_ok && (placement.rotation.length_squared() - 1.0).abs() > 1e-4 {
            placement.rotation = placement.rotation.normalize();
        }
        let translation = placement.transform_point(translation);
        let placed = placement.rotation * rotation;
        if !ra.is_empty() {
            if !placement_ok {
                if bad_placement.insert(root) {
                    warn!(
                        "AMC motion on {root}: `AsfSkeletonRoot::placement` is not finite or its rotation is zero; the root motion is skipped"
                    );
                }
            } else if !(translation.is_finite() && placed.is_finite()) {
                // In file units the value was finite; in metres, at this scale, it is not.
                if out_of_range.insert(root) {
                    warn!(
                        "AMC motion on {root}: frame {i0} puts the root beyond f32 range at this scale; its root motion is skipped"
                    );
                }
            } else if let Ok(mut t) = transforms.get_mut(root) {
                t.translation = translation;
                t.rotation = placed;
            }
        }

        for (index, bone) in skeleton.bones().iter().enumerate() {
            let (va, vb) = held(a.bone(index), b.bone(index));
            if bone.rotations().next().is_none() || va.is_empty() {
                continue;
            }
            let rotation = bone.rotation(va).slerp(bone.rotation(vb), s);
            if rotation.is_finite()
                && let Some(&entity) = skeleton_root.joints.get(index)
                && let Ok(mut t) = transforms.get_mut(entity)
            {
                t.rotation = rotation;
            }
        }
    }
}

/// The root's translation from its channels: an axis they leave out keeps `rest`.
fn root_translation(order: &[AsfChannel], values: &[f32], rest: Vec3) -> Vec3 {
    let listed = channel_translation(order, values);
    let mut t = rest;
    for channel in order {
        if let Some(axis) = channel.translation_axis() {
            t[axis] = listed[axis];
        }
    }
    t
}

/// The values of one bone (or the root) in two frames to blend between: a frame that does not
/// mention it holds the other's values.
fn held<'a>(a: &'a [f32], b: &'a [f32]) -> (&'a [f32], &'a [f32]) {
    match (a.is_empty(), b.is_empty()) {
        (true, _) => (b, b),
        (_, true) => (a, a),
        _ => (a, b),
    }
}
