//! Shared helpers for the headless App tests.

#![allow(dead_code, reason = "each test file uses a different subset")]

use bevy::math::Affine3A;
use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

#[path = "../../examples/support/repo_dir.rs"]
pub mod repo_dir;

/// A headless app: `MinimalPlugins`, `TransformPlugin` and `IkPlugin`.
pub fn test_app() -> App {
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, IkPlugin::default()));
    app.finish();
    app.cleanup();
    app
}

/// How many bones had their `Transform` changed in the last frame, after
/// [`track_changed_bones`].
#[derive(Resource, Default)]
pub struct ChangedBones(pub usize);

/// What IK writes the `Transform` of: bones, and a skeleton root with [`IkRootMotion`].
type WrittenByIk = Or<(With<Bone>, With<IkRootMotion>)>;

/// Counts, at the end of every frame, the bones whose `Transform` changed (in
/// [`ChangedBones`]), and a skeleton root with [`IkRootMotion`] (which IK writes too).
pub fn track_changed_bones(app: &mut App) {
    app.init_resource::<ChangedBones>();
    app.add_systems(
        Last,
        |q: Query<(), (Changed<Transform>, WrittenByIk)>, mut changed: ResMut<ChangedBones>| {
            changed.0 = q.iter().count();
        },
    );
}

/// The bones changed in the last frame (see [`track_changed_bones`]).
pub fn changed_bones(app: &App) -> usize {
    app.world().resource::<ChangedBones>().0
}

/// A small deterministic random source (splitmix64), so tests need no extra crates.
pub struct Rng(pub u64);

impl Rng {
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// A random unit vector.
    pub fn direction(&mut self) -> Vec3 {
        Vec3::new(self.range(-1.0, 1.0), self.range(-1.0, 1.0), self.range(-1.0, 1.0))
            .try_normalize()
            .unwrap_or(Vec3::Y)
    }
}

/// The IK angles of a bone from its current local rotation.
pub fn angles_of(bone: &Bone, transform: &Transform) -> Vec3 {
    let rest = bone.rest.unwrap_or(transform.rotation);
    let euler = bone.frame.inverse() * rest.inverse() * transform.rotation * bone.frame;
    let (a, b, c) = euler.to_euler(bone.euler);
    Vec3::new(a, b, c)
}

/// Whether every free angle of every bone is within its limits, and the bone's rotation is
/// `rest · from_euler(euler, angles)`.
pub fn bones_within_limits(world: &mut World) -> bool {
    let mut q = world.query::<(Entity, &Bone, &Transform, Option<&Name>)>();
    q.iter(world).all(|(e, bone, t, name)| {
        let a = bone.angles;
        let rest = bone.rest.unwrap_or(Quat::IDENTITY);
        let expected = rest * bone.frame * Quat::from_euler(bone.euler, a.x, a.y, a.z) * bone.frame.inverse();
        let consistent = expected.dot(t.rotation).abs() > 1.0 - 1e-5;
        let within = (0..3).all(|i| !bone.dof.has(i) || (a[i] >= bone.min[i] && a[i] <= bone.max[i]));
        if !(consistent && within) {
            println!(
                "bone {e} {name:?}: angles {a} (min {}, max {}), rotation {}consistent with them",
                bone.min,
                bone.max,
                if consistent { "" } else { "NOT " }
            );
        }
        consistent && within
    })
}

/// Whether every `Transform` in the world is finite, except those of `made_bad` (which a test
/// made non-finite on purpose).
pub fn all_transforms_finite_except(world: &mut World, made_bad: &[Entity]) -> bool {
    let mut q = world.query::<(Entity, &Transform)>();
    q.iter(world).all(|(e, t)| {
        made_bad.contains(&e) || (t.translation.is_finite() && t.rotation.is_finite() && t.scale.is_finite())
    })
}

/// Whether every `Transform` in the world is finite.
pub fn all_transforms_finite(world: &mut World) -> bool {
    all_transforms_finite_except(world, &[])
}

/// A random chain of `n` bones under a root entity. Returns (root, bones, target world position
/// made by forward kinematics of random in-limit angles, reach).
pub fn spawn_random_chain(
    world: &mut World,
    rng: &mut Rng,
    n: usize,
    origin: Vec3,
) -> (Entity, Vec<Entity>, Vec3, f32) {
    let root = world.spawn(Transform::from_translation(origin)).id();
    let mut parent = root;
    let mut bones = Vec::new();
    let mut world_pose = Affine3A::from_translation(origin);
    let mut reach = 0.0;
    let orders = [EulerRot::XYZ, EulerRot::ZYX, EulerRot::YXZ, EulerRot::XZY];
    for i in 0..n {
        let length = if i == 0 { 0.0 } else { rng.range(0.2, 1.0) };
        reach += length;
        let translation = rng.direction() * length;
        let rest =
            Quat::from_euler(EulerRot::XYZ, rng.range(-3.0, 3.0), rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
        let mut dof = Dof::from_bits((rng.unit() * 8.0) as u8);
        if i == 0 {
            dof = Dof::XYZ;
        }
        let min = -Vec3::new(rng.range(0.1, 2.5), rng.range(0.1, 2.5), rng.range(0.1, 2.5));
        let max = Vec3::new(rng.range(0.1, 2.5), rng.range(0.1, 2.5), rng.range(0.1, 2.5));
        let euler = orders[(rng.unit() * 4.0) as usize % 4];
        let mut pose = min + (max - min) * Vec3::new(rng.unit(), rng.unit(), rng.unit());
        for axis in 0..3 {
            if !dof.has(axis) {
                pose[axis] = 0.0;
            }
        }
        let posed = rest * Quat::from_euler(euler, pose.x, pose.y, pose.z);
        world_pose *= Affine3A::from_rotation_translation(posed, translation);
        let bone = Bone::new(dof).with_limits(min, max).with_euler(euler).with_rest(rest);
        let e = world
            .spawn((Transform::from_translation(translation).with_rotation(rest), bone, ChildOf(parent)))
            .id();
        bones.push(e);
        parent = e;
    }
    (root, bones, Vec3::from(world_pose.translation), reach)
}

/// The IK bone of `entity`'s local rotation: `rest · F · E(a) · F⁻¹`.
pub fn posed_rotation(bone: &Bone, a: Vec3) -> Quat {
    bone.rest.unwrap_or(Quat::IDENTITY)
        * bone.frame
        * Quat::from_euler(bone.euler, a.x, a.y, a.z)
        * bone.frame.inverse()
}

/// The joints from `end` up to `start` (both included).
pub fn path_up(app: &App, start: Entity, end: Entity) -> Vec<Entity> {
    let mut path = vec![end];
    let mut e = end;
    while e != start {
        e = app.world().get::<ChildOf>(e).expect("start is an ancestor of end").parent();
        path.push(e);
    }
    path
}

/// Targets made by FK of random in-limit poses of the chain's bones: every one is reached, within
/// epsilon in the end bone's `GlobalTransform`, and every bone stays within its limits.
/// Returns the reach rate.
pub fn reaches_fk_targets(app: &mut App, chain: Entity, offset: Vec3, cases: usize, seed: u64) -> f64 {
    let (start, end, target) = {
        let c = app.world().get::<IkChain>(chain).expect("the chain is resolved");
        (c.start, c.end, c.target)
    };
    let path = path_up(app, start, end);
    let movable: Vec<(Entity, Bone)> =
        path.iter().filter_map(|&e| app.world().get::<Bone>(e).map(|b| (e, b.clone()))).collect();
    assert!(movable.len() >= 2, "the chain has at least two bones");
    let mut rng = Rng(seed);
    let mut reached = 0;
    for case in 0..cases {
        // Pose: random in-limit angles, IK off (weight 0 leaves the pose exactly as it is).
        app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 0.0;
        for (e, bone) in &movable {
            let mut a = Vec3::ZERO;
            for axis in 0..3 {
                if bone.dof.has(axis) {
                    a[axis] = rng.range(bone.min[axis].max(-3.0), bone.max[axis].min(3.0));
                }
            }
            app.world_mut().get_mut::<Transform>(*e).expect("bone").rotation = posed_rotation(bone, a);
        }
        app.update();
        let goal = app.world().get::<GlobalTransform>(end).expect("end").transform_point(offset);
        // Back to the rest pose, IK on, target at the posed effector.
        for (e, bone) in &movable {
            app.world_mut().get_mut::<Transform>(*e).expect("bone").rotation =
                posed_rotation(bone, Vec3::ZERO);
        }
        app.world_mut().get_mut::<IkChain>(chain).expect("chain").weight = 1.0;
        app.world_mut().get_mut::<Transform>(target).expect("target").translation = goal;
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        let effector = app.world().get::<GlobalTransform>(end).expect("end").transform_point(offset);
        assert!(status.problem.is_none(), "case {case}: {:?}", status.problem);
        assert!(bones_within_limits(app.world_mut()), "case {case}: limits exceeded");
        if status.reached {
            assert!(
                effector.distance(goal) <= status.error + 1e-4 * (1.0 + goal.length()),
                "case {case}: reported reached but the effector is {} from the target",
                effector.distance(goal)
            );
            reached += 1;
        } else {
            println!("case {case}: not reached, error {}", status.error);
        }
    }
    reached as f64 / cases as f64
}

/// How many `IkProblemReported` messages were sent for `chain` since the last call (the
/// messages are cleared).
pub fn take_reports(app: &mut App, chain: Entity) -> usize {
    let messages = app.world().resource::<Messages<IkProblemReported>>();
    let count = messages.get_cursor().read(messages).filter(|m| m.chain == chain).count();
    app.world_mut().resource_mut::<Messages<IkProblemReported>>().clear();
    count
}

/// hips → spine → chest → {left, right} shoulder → elbow → hand.
pub fn body(world: &mut World) -> (Entity, Entity, Entity) {
    let hips = world.spawn((Transform::from_xyz(0.0, 1.0, 0.0), Bone::new(Dof::XYZ))).id();
    let spine = world
        .spawn((
            Transform::from_xyz(0.0, 0.25, 0.0),
            Bone::new(Dof::XYZ).with_stiffness(Vec3::splat(3.0)),
            ChildOf(hips),
        ))
        .id();
    let chest = world.spawn((Transform::from_xyz(0.0, 0.25, 0.0), Bone::new(Dof::XYZ), ChildOf(spine))).id();
    let mut hands = [Entity::PLACEHOLDER; 2];
    for (side, hand) in [-1.0f32, 1.0].into_iter().zip(&mut hands) {
        let shoulder = world
            .spawn((Transform::from_xyz(0.2 * side, 0.1, 0.0), Bone::new(Dof::XYZ), ChildOf(chest)))
            .id();
        let elbow = world
            .spawn((
                Transform::from_xyz(0.3 * side, 0.0, 0.0),
                Bone::new(Dof::Y).with_limits(Vec3::splat(-2.5), Vec3::splat(2.5)),
                ChildOf(shoulder),
            ))
            .id();
        *hand = world
            .spawn((Transform::from_xyz(0.28 * side, 0.0, 0.0), Bone::new(Dof::XYZ), ChildOf(elbow)))
            .id();
    }
    (hips, hands[0], hands[1])
}

/// An [`IkTarget`] at `at` (world).
pub fn spawn_target(app: &mut App, at: Vec3) -> Entity {
    app.world_mut().spawn((Transform::from_translation(at), IkTarget::default())).id()
}

/// Every entity of `app`'s world saved as a scene (RON, through reflection), as a save game or a
/// prefab would be.
pub fn save_scene(app: &App) -> String {
    use bevy::world_serialization::DynamicWorldBuilder;
    let world = app.world();
    let registry = world.resource::<AppTypeRegistry>().read();
    DynamicWorldBuilder::from_world(world, &registry)
        .extract_entities(world.iter_entities().map(|e| e.id()))
        .build()
        .serialize(&registry)
        .expect("the scene serializes")
}

/// A scene (naming no asset) read with `app`'s type registry.
pub fn read_scene(app: &App, text: &str) -> Result<DynamicWorld, ron::error::SpannedError> {
    use bevy::asset::{AssetPath, LoadFromPath, UntypedHandle};
    use bevy::world_serialization::serde::WorldDeserializer;
    struct NoAssets;
    impl LoadFromPath for NoAssets {
        fn load_from_path_erased(&mut self, _: core::any::TypeId, path: AssetPath<'static>) -> UntypedHandle {
            panic!("the scene names no asset, yet {path} was asked for")
        }
    }
    let registry = app.world().resource::<AppTypeRegistry>().read();
    ron::Options::default()
        .from_str_seed(text, WorldDeserializer { type_registry: &registry, load_from_path: &mut NoAssets })
}

/// Scene `text` read and written into `app`'s world; returns the map from the saved entities to
/// the loaded ones.
pub fn load_scene(app: &mut App, text: &str) -> bevy::ecs::entity::EntityHashMap<Entity> {
    let world = read_scene(app, text).expect("the scene deserializes");
    let mut map = Default::default();
    world.write_to_world(app.world_mut(), &mut map).expect("the scene is written to a world");
    map
}
