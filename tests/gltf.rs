//! IK on real glTF characters made by other people, loaded headless (no renderer, no GPU):
//! the rig helper on the Fox and the Cesium Man, and a chain on the Fox while it plays its Walk clip.
//!
//! The models live in `../shared/assets` (with their licences), outside the repository; when that
//! folder is absent each test prints why it is skipped and passes.

#![cfg(feature = "gltf")]

mod common;

use std::path::PathBuf;

use bevy::animation::graph::{AnimationGraph, AnimationGraphHandle};
use bevy::animation::{AnimationPlayer, AnimationPlugin};
use bevy::asset::{AssetPlugin, RenderAssetUsages};
use bevy::gltf::{Gltf, GltfAssetLabel, GltfLoaderSettings, GltfPlugin};
use bevy::image::ImagePlugin;
use bevy::mesh::MeshPlugin;
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::world_serialization::{WorldAsset, WorldAssetRoot, WorldSerializationPlugin};
use bevy_jacobian_ik::gltf::{IkRig, IkRigReady, bone_from_extras, find_named};
use bevy_jacobian_ik::prelude::*;
use common::{bones_within_limits, reaches_fk_targets};

#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;

/// `../shared/assets`, if present.
fn shared_assets() -> Option<PathBuf> {
    let dir = common::repo_dir::repo_dir().join("../shared/assets");
    if dir.join("fox/Fox.glb").is_file() {
        Some(dir.canonicalize().unwrap_or(dir))
    } else {
        println!("skipped: ../shared/assets/fox/Fox.glb not found (the shared models are optional)");
        None
    }
}

/// A headless app that loads glTF files from `assets` and plays animations.
/// The repo's own `assets/` folder (the bundled humanoid).
fn repo_assets() -> PathBuf {
    common::repo_dir::repo_dir().join("assets")
}

fn gltf_app(assets: PathBuf) -> App {
    let mut app = App::new();
    if std::env::var_os("IK_TEST_LOG").is_some() {
        app.add_plugins(bevy::log::LogPlugin::default());
    }
    app.add_plugins((
        MinimalPlugins,
        TransformPlugin,
        AssetPlugin { file_path: assets.to_string_lossy().into_owned(), ..default() },
        ImagePlugin::default(),
        MeshPlugin,
        WorldSerializationPlugin,
        GltfPlugin::default(),
        AnimationPlugin,
        IkPlugin::default(),
    ));
    // Every problem report, collected as it is sent: `Messages` keeps a message for two
    // message updates only, and when those happen depends on the wall clock.
    app.init_resource::<Reports>();
    app.add_systems(Last, |mut reader: MessageReader<IkProblemReported>, mut reports: ResMut<Reports>| {
        reports.0.extend(reader.read().cloned());
    });
    // `App::run` would call these; tests drive `update` themselves. The glTF loader is only
    // registered in `GltfPlugin::finish`.
    app.finish();
    app.cleanup();
    app
}

/// Every [`IkProblemReported`] sent so far.
#[derive(Resource, Default)]
struct Reports(Vec<IkProblemReported>);

/// How many problem reports were sent for `chain`.
fn reports_for(app: &App, chain: Entity) -> usize {
    app.world().resource::<Reports>().0.iter().filter(|m| m.chain == chain).count()
}

/// Loader settings: no meshes or materials (only the node hierarchy and animations). Every
/// load of one file must use the same settings, or the file is loaded again and its scene
/// instances respawned.
fn no_meshes(s: &mut GltfLoaderSettings) {
    s.load_meshes = RenderAssetUsages::empty();
    s.load_materials = RenderAssetUsages::empty();
}

/// The scenes of a loaded glTF file, and its animation clips by name.
type LoadedGltf = (Vec<Handle<WorldAsset>>, HashMap<Box<str>, Handle<AnimationClip>>);

/// Loads a glTF file with [`no_meshes`] and waits until it is loaded. Its scenes and clips are
/// then taken from the `Gltf` asset, so the file is loaded exactly once.
fn load_gltf(app: &mut App, path: &str) -> LoadedGltf {
    let handle: Handle<Gltf> =
        app.world().resource::<AssetServer>().load_builder().with_settings(no_meshes).load(path.to_owned());
    let loaded = update_until(app, |app| app.world().resource::<Assets<Gltf>>().get(&handle).is_some());
    let gltf = loaded.then(|| app.world().resource::<Assets<Gltf>>().get(&handle)).flatten();
    let gltf = gltf.unwrap_or_else(|| panic!("{path} did not load within {LOAD_WAIT:?}"));
    (gltf.scenes.clone(), gltf.named_animations.clone())
}

/// How long a test waits for a file to load or a scene to spawn: generous, since the loads run
/// on task pools of a machine that may be busy with other builds (a wait is measured in time,
/// not in frames, which a fast machine runs through before the disk answers).
const LOAD_WAIT: std::time::Duration = std::time::Duration::from_secs(60);

/// Runs frames (1 ms apart) until `done` holds, for at most [`LOAD_WAIT`]. Returns whether it
/// held.
fn update_until(app: &mut App, mut done: impl FnMut(&App) -> bool) -> bool {
    let start = std::time::Instant::now();
    while start.elapsed() < LOAD_WAIT {
        app.update();
        if done(app) {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    false
}

/// Runs frames until `entity` has [`IkRigReady`].
fn wait_ready(app: &mut App, entity: Entity) -> IkRigReady {
    assert!(
        update_until(app, |app| app.world().get::<IkRigReady>(entity).is_some()),
        "scene not ready within {LOAD_WAIT:?}"
    );
    app.world().get::<IkRigReady>(entity).expect("ready").clone()
}

fn named(app: &mut App, root: Entity, name: &str) -> Entity {
    let mut state = bevy::ecs::system::SystemState::<(Query<&Children>, Query<&Name>)>::new(app.world_mut());
    let (children, names) = state.get(app.world()).expect("queries are valid");
    find_named(root, name, &children, &names).unwrap_or_else(|| panic!("no node {name}"))
}

#[test]
fn rig_helper_attaches_bones_on_fox_and_cesium_man() {
    let Some(assets) = shared_assets() else { return };
    let mut app = gltf_app(assets);
    let fox_scene = load_gltf(&mut app, "fox/Fox.glb").0[0].clone();
    let man_scene = load_gltf(&mut app, "cesium-man/CesiumMan.glb").0[0].clone();
    let fox = app
        .world_mut()
        .spawn((
            WorldAssetRoot(fox_scene),
            IkRig::default()
                .with_bone("b_RightUpperArm_06", Bone::new(Dof::XYZ))
                .with_bone("b_RightForeArm_07", Bone::new(Dof::XYZ))
                .with_bone("no_such_bone", Bone::new(Dof::X)),
        ))
        .id();
    let man = app
        .world_mut()
        .spawn((
            WorldAssetRoot(man_scene),
            IkRig::default()
                .with_bone("Skeleton_arm_joint_R", Bone::new(Dof::XYZ))
                .with_bone("Skeleton_arm_joint_R__2_", Bone::new(Dof::XYZ)),
        ))
        .id();
    let fox_ready = wait_ready(&mut app, fox);
    assert_eq!(fox_ready.missing, vec!["no_such_bone".to_owned()], "a missing name is reported");
    let man_ready = wait_ready(&mut app, man);
    assert!(man_ready.missing.is_empty(), "all CesiumMan names found");
    for (root, name) in [(fox, "b_RightUpperArm_06"), (man, "Skeleton_arm_joint_R__2_")] {
        let bone = named(&mut app, root, name);
        let b = app.world().get::<Bone>(bone).unwrap_or_else(|| panic!("{name} has a Bone"));
        let t = app.world().get::<Transform>(bone).expect("transform");
        assert_eq!(b.rest, Some(t.rotation), "rest taken from the spawned (bind) pose");
    }
    // A reachable target for each arm: forward kinematics of an in-limit pose, via the solver
    // on the spawned hierarchy, then a chain to reach it.
    for (root, start, end) in [
        (fox, "b_RightUpperArm_06", "b_RightHand_08"),
        (man, "Skeleton_arm_joint_R", "Skeleton_arm_joint_R__3_"),
    ] {
        let (start, end) = (named(&mut app, root, start), named(&mut app, root, end));
        app.update();
        let end_now = app.world().get::<GlobalTransform>(end).expect("end").translation();
        let start_now = app.world().get::<GlobalTransform>(start).expect("start").translation();
        // Fold the arm: aim at a point between the shoulder and the hand, off to the side.
        let reach = end_now.distance(start_now);
        let goal = start_now + (end_now - start_now) * 0.6 + Vec3::Y * reach * 0.2;
        let target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
        let chain = app.world_mut().spawn(IkChain::new(start, end, target)).id();
        app.update();
        let status = app.world().get::<IkStatus>(chain).expect("status").clone();
        assert!(status.reached, "{root}: {status:?}");
        let end_after = app.world().get::<GlobalTransform>(end).expect("end").translation();
        assert!(
            end_after.distance(goal) <= status.error * 1.01 + 1e-6,
            "GlobalTransform agrees with the status"
        );
    }
    assert!(bones_within_limits(app.world_mut()), "limits hold");
}

/// Walk clip on three foxes, side by side: no IK, IK at weight 0, IK at weight 0.5 and at 1.
#[test]
fn fox_walk_with_ik_on_top() {
    let Some(assets) = shared_assets() else { return };
    let mut app = gltf_app(assets);
    // Frames of a 60 Hz game, however fast the test runs: 90 frames play 1.5 s of the Walk.
    app.insert_resource(bevy::time::TimeUpdateStrategy::ManualDuration(std::time::Duration::from_secs_f64(
        1.0 / 60.0,
    )));
    let (scenes, clips) = load_gltf(&mut app, "fox/Fox.glb");
    let scene = scenes[0].clone();
    let clip = clips.get("Walk").expect("the Fox has a Walk clip").clone();
    let (graph, node) = AnimationGraph::from_clip(clip);
    let graph = app.world_mut().resource_mut::<Assets<AnimationGraph>>().add(graph);
    let rig = || {
        IkRig::default()
            .with_bone("b_RightUpperArm_06", Bone::new(Dof::XYZ))
            .with_bone("b_RightForeArm_07", Bone::new(Dof::XYZ))
    };
    let weights = [None, Some(0.0), Some(0.5), Some(1.0)];
    let foxes: Vec<Entity> = (0..weights.len())
        .map(|i| {
            app.world_mut()
                .spawn((
                    WorldAssetRoot(scene.clone()),
                    Transform::from_xyz(i as f32 * 300.0, 0.0, 0.0),
                    rig(),
                ))
                .id()
        })
        .collect();
    for &fox in &foxes {
        wait_ready(&mut app, fox);
    }
    // Start every fox's Walk in the same frame.
    let mut players = app.world_mut().query::<(Entity, &mut AnimationPlayer)>();
    let player_entities: Vec<Entity> = players.iter(app.world()).map(|(e, _)| e).collect();
    assert_eq!(player_entities.len(), foxes.len(), "one AnimationPlayer per fox");
    for e in player_entities {
        app.world_mut().entity_mut(e).insert(AnimationGraphHandle(graph.clone()));
        app.world_mut().get_mut::<AnimationPlayer>(e).expect("player").play(node).repeat();
    }
    let paws: Vec<Entity> = foxes.iter().map(|&f| named(&mut app, f, "b_RightHand_08")).collect();
    let shoulders: Vec<Entity> = foxes.iter().map(|&f| named(&mut app, f, "b_RightUpperArm_06")).collect();
    let mut chains = Vec::new();
    let mut targets = Vec::new();
    for (i, weight) in weights.iter().enumerate() {
        let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
        targets.push(target);
        chains.push(
            weight.map(|w| {
                app.world_mut().spawn(IkChain::new(shoulders[i], paws[i], target).with_weight(w)).id()
            }),
        );
    }
    app.update();
    // How far the plain animated paw travels from its first place, against the arm's length:
    // the Walk must really move it for the checks below to mean IK on top of an animation.
    let first_paw = app.world().get::<GlobalTransform>(paws[0]).expect("paw").translation();
    let arm =
        first_paw.distance(app.world().get::<GlobalTransform>(shoulders[0]).expect("shoulder").translation());
    let mut travel: f32 = 0.0;
    for frame in 0..90 {
        // Each fox's target circles around a point a little inside where the plain animated
        // fox's paw was last frame (pulled towards its shoulder, so it stays within reach).
        let paw0 = app.world().get::<GlobalTransform>(paws[0]).expect("paw").translation();
        let shoulder0 = app.world().get::<GlobalTransform>(shoulders[0]).expect("shoulder").translation();
        let reference = paw0.lerp(shoulder0, 0.2);
        let t = frame as f32 * 0.1;
        let offset = Vec3::new(t.cos(), t.sin(), 0.0) * 3.0;
        let goals: Vec<Vec3> =
            (0..targets.len()).map(|i| reference + Vec3::X * (i as f32 * 300.0) + offset).collect();
        for (&target, &goal) in targets.iter().zip(&goals) {
            app.world_mut().get_mut::<Transform>(target).expect("target").translation = goal;
        }
        app.update();
        let paw = |i: usize| {
            app.world()
                .get::<GlobalTransform>(paws[i])
                .unwrap_or_else(|| {
                    panic!(
                        "paw {i} {:?} of {:?}",
                        paws[i],
                        app.world()
                            .inspect_entity(paws[i])
                            .map(|c| c.map(|c| c.name().to_string()).collect::<Vec<_>>())
                    )
                })
                .translation()
        };
        // The plain animated paw this frame, moved over to fox `i`.
        let animated = |i: usize| paw(0) + Vec3::X * (i as f32 * 300.0);
        // Weight 0: exactly the animation.
        assert!(paw(1).distance(animated(1)) < 1e-3, "frame {frame}: weight 0 follows the animation");
        // Weight 1: on this frame's target.
        let full = app.world().get::<IkStatus>(chains[3].expect("chain")).expect("status").clone();
        assert!(full.reached, "frame {frame}: weight 1 reaches: {full:?}");
        assert!(paw(3).distance(goals[3]) <= full.error * 1.01 + 1e-4, "frame {frame}: paw on its target");
        // Weight 0.5: between the animation and the target.
        let d_half = paw(2).distance(goals[2]);
        assert!(
            d_half < animated(2).distance(goals[2]),
            "frame {frame}: weight 0.5 is nearer than the animation"
        );
        assert!(d_half > full.error, "frame {frame}: weight 0.5 does not reach all the way");
        travel = travel.max(paw(0).distance(first_paw));
    }
    println!("fox walk: the animated paw travelled up to {travel:.2} (arm {arm:.2})");
    assert!(travel > 0.2 * arm, "the Walk moves the paw: {travel} of an arm of {arm}");
}

/// Spawns the bundled humanoid and waits for its rig.
fn spawn_humanoid(app: &mut App) -> (Entity, IkRigReady) {
    let (scenes, _) = load_gltf(app, "models/humanoid.glb");
    let character = app.world_mut().spawn(WorldAssetRoot(scenes[0].clone())).id();
    let ready = wait_ready(app, character);
    (character, ready)
}

#[test]
fn humanoid_extras_become_bones() {
    let mut app = gltf_app(repo_assets());
    let (character, ready) = spawn_humanoid(&mut app);
    let joints = humanoid_glb::skeleton();
    let with_ik = joints.iter().filter(|j| j.ik.is_some()).count();
    assert_eq!(ready.from_extras, with_ik, "every joint with IK extras gets a Bone");
    assert!(ready.invalid_extras.is_empty(), "the bundled extras are valid: {:?}", ready.invalid_extras);
    for j in &joints {
        let e = named(&mut app, character, j.name);
        let bone = app.world().get::<Bone>(e);
        let Some(spec) = j.ik else {
            assert!(bone.is_none(), "{} has no IK extras and no Bone", j.name);
            continue;
        };
        let bone = bone.unwrap_or_else(|| panic!("{} has a Bone", j.name));
        for (axis, letter) in ['x', 'y', 'z'].into_iter().enumerate() {
            assert_eq!(bone.dof.has(axis), spec.dof.contains(letter), "{} DOF {letter}", j.name);
            if bone.dof.has(axis) {
                assert!((bone.min[axis] - spec.min[axis].to_radians()).abs() < 1e-6, "{} min", j.name);
                assert!((bone.max[axis] - spec.max[axis].to_radians()).abs() < 1e-6, "{} max", j.name);
                assert_eq!(bone.stiffness[axis], spec.stiffness[axis], "{} stiffness", j.name);
            }
        }
        assert_eq!(bone.rest, Some(j.rotation), "{}: the rest rotation is the bind pose", j.name);
    }
    // Hinges and balls as the README documents them.
    for (name, dof) in
        [("RightForearm", Dof::Y), ("LeftShin", Dof::X), ("RightUpperArm", Dof::XYZ), ("LeftThigh", Dof::XYZ)]
    {
        let e = named(&mut app, character, name);
        assert_eq!(app.world().get::<Bone>(e).expect("bone").dof, dof, "{name}");
    }
}

#[test]
fn a_node_without_a_rotation_takes_its_rest_once_it_has_one() {
    let mut app = gltf_app(repo_assets());
    // A scene made in code: an arm whose rotation is no rotation (a zero quaternion, as a glTF
    // node matrix with a zero-scale axis decomposes to), with IK extras, and a hand on it.
    let mut scene = World::new();
    let zero = Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
    let arm = scene
        .spawn((
            Transform::from_rotation(zero),
            Name::new("Arm"),
            GltfExtras { value: r#"{"ik": {"dof": "z"}}"#.into() },
        ))
        .id();
    scene.spawn((Transform::from_xyz(1.0, 0.0, 0.0), Name::new("Hand"), ChildOf(arm)));
    let scene = app.world_mut().resource_mut::<Assets<WorldAsset>>().add(WorldAsset::new(scene));
    let character = app.world_mut().spawn(WorldAssetRoot(scene)).id();
    let ready = wait_ready(&mut app, character);
    assert_eq!(ready.from_extras, 1, "the arm's extras make a Bone");
    let (arm, hand) = (named(&mut app, character, "Arm"), named(&mut app, character, "Hand"));
    assert_eq!(app.world().get::<Bone>(arm).expect("a bone").rest, None, "no rest from a zero quaternion");
    let target = app.world_mut().spawn((Transform::from_xyz(0.0, 1.0, 0.0), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(arm, hand, target)).id();
    app.update();
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(
        matches!(status.problem, Some(IkProblem::InvalidRotation { bone }) if bone == arm),
        "reported: {:?}",
        status.problem
    );
    // The game (or an animation) gives the arm a rotation: that becomes its rest, and the
    // chain solves. (Stored as the rest, the zero quaternion failed the chain for good.)
    app.world_mut().get_mut::<Transform>(arm).expect("arm").rotation = Quat::IDENTITY;
    app.update();
    app.update();
    assert_eq!(app.world().get::<Bone>(arm).expect("a bone").rest, Some(Quat::IDENTITY));
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert!(status.reached && status.problem.is_none(), "{status:?}");
}

#[test]
fn a_scene_spawned_without_a_parent_is_left_alone() {
    // `WorldInstanceSpawner::spawn` gives the instance no entity to hold it: its ready event is
    // for `Entity::PLACEHOLDER`, and rigging it used to insert `IkRigReady` there, a command
    // that panics. The instance spawns, nothing is rigged in it, and a scene spawned the usual
    // way in the same app is rigged as before.
    use bevy::world_serialization::WorldInstanceSpawner;
    let mut app = gltf_app(repo_assets());
    let (scenes, _) = load_gltf(&mut app, "models/humanoid.glb");
    let instance = app.world_mut().resource_mut::<WorldInstanceSpawner>().spawn(scenes[0].clone());
    assert!(
        update_until(&mut app, |app| app
            .world()
            .resource::<WorldInstanceSpawner>()
            .instance_is_ready(instance)),
        "instance not spawned within {LOAD_WAIT:?}"
    );
    for _ in 0..3 {
        app.update();
    }
    let spawner = app.world().resource::<WorldInstanceSpawner>();
    let spawned: Vec<Entity> = spawner.iter_instance_entities(instance).collect();
    assert!(spawned.len() > 20, "the humanoid's nodes: {}", spawned.len());
    assert!(spawned.iter().all(|&e| app.world().get::<Bone>(e).is_none()), "nothing rigged without a root");
    let character = app.world_mut().spawn(WorldAssetRoot(scenes[0].clone())).id();
    let ready = wait_ready(&mut app, character);
    assert!(ready.from_extras > 0, "{ready:?}");
}

#[test]
fn humanoid_hand_chain_reaches_fk_targets() {
    let mut app = gltf_app(repo_assets());
    let (character, _) = spawn_humanoid(&mut app);
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let offset = Vec3::new(-0.08, 0.0, 0.0);
    let chain = app
        .world_mut()
        .spawn(
            IkChainByName::new(character, "RightUpperArm", "RightHand", target)
                .with_chain(|c| c.with_effector_offset(offset)),
        )
        .id();
    app.update();
    let rate = reaches_fk_targets(&mut app, chain, offset, 200, 11);
    println!("bundled humanoid, right arm: {:.1}% of 200 FK targets reached", rate * 100.0);
    assert!(rate >= 0.98, "reach rate {rate}");
}

#[test]
fn chain_by_name_on_a_scene_that_fails_to_load_is_reported_once() {
    // A malformed file and a missing one, in a folder of their own.
    let dir = std::env::temp_dir().join(format!("bevy_jacobian_ik_broken_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("broken.glb"), b"glTF\x02\x00\x00\x00 this is not a glb").expect("write");
    let mut app = gltf_app(dir.clone());
    let mut chains = Vec::new();
    for file in ["broken.glb", "missing.glb"] {
        let scene = app.world().resource::<AssetServer>().load(GltfAssetLabel::Scene(0).from_asset(file));
        let character = app.world_mut().spawn(WorldAssetRoot(scene)).id();
        let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
        chains.push(
            app.world_mut().spawn(IkChainByName::new(character, "RightUpperArm", "RightHand", target)).id(),
        );
    }
    update_until(&mut app, |app| {
        chains.iter().all(|&c| app.world().get::<IkStatus>(c).is_some_and(|s| s.problem.is_some()))
    });
    for _ in 0..5 {
        app.update();
    }
    for chain in chains {
        let status = app.world().get::<IkStatus>(chain).expect("status");
        assert_eq!(status.problem, Some(IkProblem::SceneFailedToLoad), "chain {chain}");
        assert_eq!(reports_for(&app, chain), 1, "reported once");
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn chain_by_name_waits_for_a_scene_below_the_character() {
    // The character is a plain parent entity holding the glTF scene on a child: the names are
    // looked up once that scene is ready, not reported missing before it spawns. The scene's
    // handle is first a reserved one with no asset (it cannot spawn, however fast the disk),
    // then the loaded humanoid.
    let mut app = gltf_app(repo_assets());
    let (scenes, _) = load_gltf(&mut app, "models/humanoid.glb");
    let nothing_yet = app.world().resource::<Assets<WorldAsset>>().reserve_handle();
    let character = app.world_mut().spawn((Transform::default(), Visibility::default())).id();
    let scene = app.world_mut().spawn((WorldAssetRoot(nothing_yet), ChildOf(character))).id();
    let target = app.world_mut().spawn((Transform::from_xyz(-0.3, 1.2, 0.3), IkTarget::default())).id();
    let chain =
        app.world_mut().spawn(IkChainByName::new(character, "RightUpperArm", "RightHand", target)).id();
    for _ in 0..3 {
        app.update();
    }
    assert!(app.world().get::<IkRigReady>(scene).is_none(), "the scene has not spawned");
    assert_eq!(app.world().get::<IkStatus>(chain).expect("status").problem, None, "waiting, not missing");
    app.world_mut().entity_mut(scene).insert(WorldAssetRoot(scenes[0].clone()));
    wait_ready(&mut app, scene);
    for _ in 0..3 {
        app.update();
    }
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert_eq!(status.problem, None, "{status:?}");
    let hand = named(&mut app, character, "RightHand");
    let made = app.world().get::<IkChain>(chain).expect("the chain was made once the scene spawned");
    assert_eq!(made.end, hand, "the end bone found below the character");
}

#[test]
fn chain_by_name_follows_a_swapped_model_and_a_scene_that_loads_later() {
    // The character holds its model on a child. First the model's file is broken (the chain
    // waits on `SceneFailedToLoad`), then the game puts a good scene there; later it swaps
    // the model for a fresh copy with the same bone names. Each time the chain is made again on
    // the bones that exist.
    let dir = std::env::temp_dir().join(format!("bevy_jacobian_ik_swap_{}", std::process::id()));
    std::fs::create_dir_all(dir.join("models")).expect("temp dir");
    std::fs::copy(repo_assets().join("models/humanoid.glb"), dir.join("models/humanoid.glb")).expect("copy");
    std::fs::write(dir.join("broken.glb"), b"glTF\x02\x00\x00\x00 this is not a glb").expect("write");
    let mut app = gltf_app(dir.clone());
    let (scenes, _) = load_gltf(&mut app, "models/humanoid.glb");
    let broken =
        app.world().resource::<AssetServer>().load(GltfAssetLabel::Scene(0).from_asset("broken.glb"));
    let character = app.world_mut().spawn((Transform::default(), Visibility::default())).id();
    let model = app.world_mut().spawn((WorldAssetRoot(broken), ChildOf(character))).id();
    let target = app.world_mut().spawn((Transform::from_xyz(-0.3, 1.2, 0.3), IkTarget::default())).id();
    let chain =
        app.world_mut().spawn(IkChainByName::new(character, "RightUpperArm", "RightHand", target)).id();
    let problem = |app: &App| app.world().get::<IkStatus>(chain).expect("status").problem;
    assert!(update_until(&mut app, |app| problem(app) == Some(IkProblem::SceneFailedToLoad)));
    // The character's model replaced by a fresh copy of the humanoid, spawned and settled.
    let replace = |app: &mut App, model: Entity| {
        app.world_mut().entity_mut(model).despawn();
        let model = app.world_mut().spawn((WorldAssetRoot(scenes[0].clone()), ChildOf(character))).id();
        wait_ready(app, model);
        for _ in 0..3 {
            app.update();
        }
        model
    };
    // A good scene in place of the broken one.
    let model = replace(&mut app, model);
    let hand = named(&mut app, character, "RightHand");
    assert_eq!(app.world().get::<IkChain>(chain).map(|c| c.end), Some(hand), "made once the bones came");
    assert_eq!(problem(&app), None);
    assert_eq!(reports_for(&app, chain), 1, "the failed load was reported once");
    // The model swapped for a fresh copy: new entities, the same names.
    replace(&mut app, model);
    let new_hand = named(&mut app, character, "RightHand");
    assert_ne!(new_hand, hand, "a new model");
    assert_eq!(
        app.world().get::<IkChain>(chain).map(|c| c.end),
        Some(new_hand),
        "made again on the new bones"
    );
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(status.problem.is_none() && status.reached, "{status:?}");
    let _ = std::fs::remove_dir_all(dir);
}

/// A rigged scene under a level is a skeleton of its own: its root is made an `IkRoot`, so a
/// pinned chain moves the character, not the level (and not what else stands on the level).
#[test]
fn a_rigged_scene_under_a_level_is_its_own_skeleton() {
    let mut app = gltf_app(repo_assets());
    let (scenes, _) = load_gltf(&mut app, "models/humanoid.glb");
    let level_pose = Transform::from_xyz(2.0, 0.0, -1.0).with_rotation(Quat::from_rotation_y(0.4));
    let level = app.world_mut().spawn(level_pose).id();
    let prop = app.world_mut().spawn((Transform::from_xyz(0.5, 0.0, 0.0), ChildOf(level))).id();
    let scene = app.world_mut().spawn((WorldAssetRoot(scenes[0].clone()), ChildOf(level))).id();
    wait_ready(&mut app, scene);
    app.update();
    assert!(app.world().get::<IkRoot>(scene).is_some(), "the scene root is the character's root");
    assert!(app.world().get::<IkRoot>(level).is_none());
    // The left foot stays put while the right hand reaches past where the arm alone can: the
    // body moves about the foot (a pinned chain), and what it moves is the character.
    let foot = named(&mut app, scene, "LeftFoot");
    let hand = named(&mut app, scene, "RightHand");
    let global = |app: &App, e: Entity| *app.world().get::<GlobalTransform>(e).expect("global");
    let (foot_before, prop_before) = (global(&app, foot), global(&app, prop));
    let hand_at = global(&app, hand).translation();
    let goal = hand_at + level_pose.rotation * Vec3::new(0.0, -0.25, 0.35);
    let target = app.world_mut().spawn((Transform::from_translation(goal), IkTarget::default())).id();
    let chain = app.world_mut().spawn(IkChain::new(foot, hand, target)).id();
    for _ in 0..5 {
        app.update();
    }
    let status = app.world().get::<IkStatus>(chain).expect("status").clone();
    assert!(status.reached && status.problem.is_none(), "{status:?}");
    assert_eq!(*app.world().get::<Transform>(level).expect("level"), level_pose, "the level stays");
    assert_eq!(global(&app, prop), prop_before, "what stands on the level stays");
    assert_ne!(
        *app.world().get::<Transform>(scene).expect("scene"),
        Transform::IDENTITY,
        "the character moved"
    );
    let foot_after = global(&app, foot).translation();
    assert!(foot_after.distance(foot_before.translation()) < 1e-3, "the foot stays: {foot_after}");
}

/// Root motion on the entity holding the model wins over the automatic root: put there before
/// the model spawns (the scene root is then not made an `IkRoot`), after it (the automatic one is
/// removed, and back once the root motion is removed), or with the model moved below it later
/// (and a root again once moved out). An automatic root the game removes stays removed. A
/// vehicle's own `IkRoot` above the model does not make the character part of the vehicle's
/// skeleton, even with root motion above the vehicle, and root motion on the scene root itself
/// keeps it a root.
#[test]
fn root_motion_above_wins_over_the_automatic_root() {
    let mut app = gltf_app(repo_assets());
    let (scenes, _) = load_gltf(&mut app, "models/humanoid.glb");
    let spawn = |app: &mut App, holder: Option<Entity>| {
        let mut scene = app.world_mut().spawn(WorldAssetRoot(scenes[0].clone()));
        if let Some(holder) = holder {
            scene.insert(ChildOf(holder));
        }
        let scene = scene.id();
        wait_ready(app, scene);
        app.update();
        scene
    };
    let roots = |app: &App, holder: Entity, scene: Entity| {
        (app.world().get::<IkRoot>(holder).is_some(), app.world().get::<IkRoot>(scene).is_some())
    };
    // Root motion put there before the model spawns.
    let player = app.world_mut().spawn((Transform::default(), IkRootMotion::default())).id();
    let scene = spawn(&mut app, Some(player));
    assert_eq!(roots(&app, player, scene), (true, false), "the player entity is the root");
    // After.
    let player = app.world_mut().spawn(Transform::default()).id();
    let scene = spawn(&mut app, Some(player));
    assert_eq!(roots(&app, player, scene), (false, true), "the scene root, until the game chooses");
    app.world_mut().entity_mut(player).insert(IkRootMotion::default());
    app.update();
    assert_eq!(roots(&app, player, scene), (true, false), "root motion took over");
    app.world_mut().entity_mut(player).remove::<IkRootMotion>();
    app.update();
    assert_eq!(roots(&app, player, scene), (true, true), "root motion removed: a root again");
    // Given way again, then detached from the holder: a root again.
    app.world_mut().entity_mut(player).insert(IkRootMotion::default());
    app.update();
    assert_eq!(roots(&app, player, scene), (true, false));
    app.world_mut().entity_mut(scene).remove::<ChildOf>();
    app.update();
    assert_eq!(roots(&app, player, scene), (true, true), "detached: a root again");
    // A root the game gives a scene that gave way is the game's: kept whatever the holder does.
    app.world_mut().entity_mut(scene).insert(ChildOf(player));
    app.update();
    assert_eq!(roots(&app, player, scene), (true, false));
    app.world_mut().entity_mut(scene).insert(IkRoot);
    app.world_mut().entity_mut(player).remove::<IkRootMotion>();
    app.update();
    app.world_mut().entity_mut(player).insert(IkRootMotion::default());
    app.update();
    assert_eq!(roots(&app, player, scene), (true, true), "the game's own root stays");
    // The model moved below an entity with root motion.
    let scene = spawn(&mut app, None);
    let player = app.world_mut().spawn((Transform::default(), IkRootMotion::default())).id();
    assert_eq!(roots(&app, player, scene), (true, true));
    app.world_mut().entity_mut(scene).insert(ChildOf(player));
    app.update();
    assert_eq!(roots(&app, player, scene), (true, false), "moved below root motion");
    let level = app.world_mut().spawn(Transform::default()).id();
    app.world_mut().entity_mut(scene).insert(ChildOf(level));
    app.update();
    assert_eq!(roots(&app, level, scene), (false, true), "moved out again: a root again");
    // An `IkRoot` the game inserts over the automatic one is the game's: kept below root motion.
    app.world_mut().entity_mut(scene).insert(IkRoot);
    app.update();
    app.world_mut().entity_mut(scene).insert(ChildOf(player));
    app.update();
    assert_eq!(roots(&app, player, scene), (true, true), "the game's root, inserted over ours, stays");
    // A vehicle that is an `IkRoot` of its own carries the character as its base, also on a
    // ship with root motion, before the character spawns or after.
    let ship = app.world_mut().spawn((Transform::default(), IkRootMotion::default())).id();
    let vehicle = app.world_mut().spawn((Transform::default(), IkRoot, ChildOf(ship))).id();
    let scene = spawn(&mut app, Some(vehicle));
    assert_eq!(roots(&app, vehicle, scene), (true, true), "a skeleton of its own on the vehicle");
    let other_ship = app.world_mut().spawn(Transform::default()).id();
    let other_vehicle = app.world_mut().spawn((Transform::default(), IkRoot, ChildOf(other_ship))).id();
    let other = spawn(&mut app, Some(other_vehicle));
    app.world_mut().entity_mut(other_ship).insert(IkRootMotion::default());
    app.update();
    assert_eq!(roots(&app, other_vehicle, other), (true, true), "root motion above the vehicle");
    // An automatic root the game removes stays removed, wherever the scene root goes.
    app.world_mut().entity_mut(other).remove::<IkRoot>();
    app.update();
    let player = app.world_mut().spawn((Transform::default(), IkRootMotion::default())).id();
    app.world_mut().entity_mut(other).insert(ChildOf(player));
    app.update();
    app.world_mut().entity_mut(other).insert(ChildOf(level));
    app.update();
    assert_eq!(roots(&app, level, other), (false, false), "the game's choice is kept");
    // Also when the scene spawns again into the same root.
    app.world_mut().entity_mut(other).remove::<IkRigReady>().insert(WorldAssetRoot(scenes[0].clone()));
    wait_ready(&mut app, other);
    app.update();
    assert_eq!(roots(&app, level, other), (false, false), "the game's choice is kept on a respawn");
    // Root motion on the scene root itself keeps its root when root motion is added above.
    let level = app.world_mut().spawn(Transform::default()).id();
    let scene = spawn(&mut app, Some(level));
    app.world_mut().entity_mut(scene).insert(IkRootMotion::default());
    app.update();
    app.world_mut().entity_mut(level).insert(IkRootMotion::default());
    app.update();
    assert_eq!(roots(&app, level, scene), (true, true), "both stay roots");
}

/// The bundled humanoid's skeleton as a scene made in code (no extras: the humanoid presets
/// rig it), its rotations multiplied by `scale` (1: unit quaternions). Returns the rig's root
/// once its bones are attached.
fn spawn_preset_rig(app: &mut App, scale: f32) -> Entity {
    let mut world = World::new();
    let mut entities: Vec<Entity> = Vec::new();
    for spec in humanoid_glb::skeleton() {
        let rotation = Quat::from_vec4(Vec4::from(spec.rotation) * scale);
        let transform = Transform { translation: spec.translation, rotation, scale: Vec3::ONE };
        let mut entity = world.spawn((Name::new(spec.name), transform));
        if let Some(p) = spec.parent {
            entity.insert(ChildOf(entities[p]));
        }
        entities.push(entity.id());
    }
    let scene = app.world_mut().resource_mut::<Assets<WorldAsset>>().add(WorldAsset::new(world));
    let root = app.world_mut().spawn((WorldAssetRoot(scene), IkRig::humanoid())).id();
    wait_ready(app, root);
    root
}

/// A scene whose node rotations are not unit quaternions (a malformed file; glTF asks for unit
/// ones) gets the same preset bones as with unit ones: the presets read each rotation
/// normalised, as the solver does (before, a rotation of length 1.5 scaled the frames the
/// presets measure bone directions in, and with `bevy/debug_glam_assert` it would assert).
#[test]
fn presets_read_rotations_normalised() {
    let mut app = gltf_app(repo_assets());
    let unit = spawn_preset_rig(&mut app, 1.0);
    let scaled = spawn_preset_rig(&mut app, 1.5);
    let mut compared = 0;
    for spec in humanoid_glb::skeleton() {
        let (a, b) = (named(&mut app, unit, spec.name), named(&mut app, scaled, spec.name));
        let (Some(a), Some(b)) = (app.world().get::<Bone>(a), app.world().get::<Bone>(b)) else {
            assert!(app.world().get::<Bone>(b).is_none(), "{}: a bone on one rig only", spec.name);
            continue;
        };
        compared += 1;
        assert_eq!(a.dof, b.dof, "{}", spec.name);
        assert!(
            a.frame.angle_between(b.frame) < 1e-4,
            "{}: frame {} against {}",
            spec.name,
            a.frame,
            b.frame
        );
        assert!(a.min.abs_diff_eq(b.min, 1e-4) && a.max.abs_diff_eq(b.max, 1e-4), "{}: limits", spec.name);
        let rest = b.rest.expect("rest").normalize();
        assert!(a.rest.expect("rest").angle_between(rest) < 1e-5, "{}: rest", spec.name);
    }
    println!("presets on unit and scaled rotations: {compared} bones compared");
    assert!(compared >= 15, "the presets rig the humanoid: {compared} bones");
}

#[test]
fn chain_by_name_reports_a_missing_name_once() {
    let mut app = gltf_app(repo_assets());
    let (character, _) = spawn_humanoid(&mut app);
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let chain =
        app.world_mut().spawn(IkChainByName::new(character, "RightUpperArm", "RightPaw", target)).id();
    for _ in 0..5 {
        app.update();
    }
    let status = app.world().get::<IkStatus>(chain).expect("status");
    assert_eq!(
        status.problem,
        Some(IkProblem::UnknownBoneName { role: ChainRole::End }),
        "missing end name reported"
    );
    assert!(app.world().get::<IkChain>(chain).is_none(), "no chain is made from a missing name");
    assert_eq!(reports_for(&app, chain), 1, "reported once, not every frame");
    // Fixing the name resolves it.
    app.world_mut().get_mut::<IkChainByName>(chain).expect("by name").end = "RightHand".into();
    app.update();
    assert!(app.world().get::<IkChain>(chain).is_some(), "the fixed name makes the chain");
    // (A namespace prefix looked through, "mixamorig:Hips" found by "Hips", is tested in
    // tests/plugin.rs: a_chain_by_name_finds_bones_spawned_later.)
}

#[test]
fn extras_errors_are_clear() {
    assert_eq!(bone_from_extras(r#"{"other": 1}"#), Ok(None), "no ik key: no bone");
    let cases = [
        ("not json", "not JSON"),
        (r#"{"ik": 3}"#, "must be an object"),
        (r#"{"ik": {}}"#, "`ik.dof` is missing"),
        (r#"{"ik": {"dof": "xw"}}"#, "only the letters x, y and z"),
        (r#"{"ik": {"dof": "x", "min": [10, 0, 0], "max": [5, 0, 0]}}"#, "`ik.min` > `ik.max`"),
        (r#"{"ik": {"dof": "x", "min": [1, 2]}}"#, "array of 3 numbers"),
        (r#"{"ik": {"dof": "x", "min": ["a", 0, 0]}}"#, "must hold numbers"),
        (r#"{"ik": {"dof": "x", "stiffness": 0}}"#, "must be positive"),
        (r#"{"ik": {"dof": "x", "euler": "XYW"}}"#, "expected a glam `EulerRot` name"),
        (r#"{"ik": {"dof": "x", "euler": "XYZE"}}"#, "expected a glam `EulerRot` name"),
        (r#"{"ik": {"dof": "x", "frame": [0, 0, 0, 0]}}"#, "quaternion"),
        (r#"{"ik": {"dof": "x", "min": [1e39, 0, 0]}}"#, "not a finite 32-bit number"),
        (r#"{"ik": {"dof": "x", "Min": [-10, 0, 0]}}"#, "unknown key `ik.Min`"),
        // Locked axes too: the panel can free them later.
        (r#"{"ik": {"dof": "x", "min": [0, 50, 0], "max": [0, 10, 0]}}"#, "`ik.min` > `ik.max` on angle 1"),
        (r#"{"ik": {"dof": "x", "stiffness": [1, -1, 1]}}"#, "must be positive"),
        // Its reciprocal, the weight, would overflow: the solver would reject it later.
        (r#"{"ik": {"dof": "x", "stiffness": 1e-39}}"#, "with a finite reciprocal"),
    ];
    for (json, expected) in cases {
        let err = bone_from_extras(json).expect_err(json);
        assert!(err.contains(expected), "{json}: error {err:?} should mention {expected:?}");
    }
    let bone = bone_from_extras(
        r#"{"ik": {"dof": "xz", "min": [-90, null, -10], "max": [45, 0, 10], "euler": "ZYX"}}"#,
    )
    .expect("valid")
    .expect("a bone");
    assert_eq!(bone.dof, Dof::XZ, "dof letters");
    assert!((bone.min.x + core::f32::consts::FRAC_PI_2).abs() < 1e-6, "degrees to radians");
    assert_eq!(bone.euler, EulerRot::ZYX, "euler order");
    // Any of glam's 24 orders, by its name in any case: proper Euler and extrinsic ones too.
    for (name, order) in [
        ("zxz", EulerRot::ZXZ),
        ("XYX", EulerRot::XYX),
        ("XYZEx", EulerRot::XYZEx),
        ("yzyex", EulerRot::YZYEx),
    ] {
        let json = format!(r#"{{"ik": {{"dof": "x", "euler": "{name}"}}}}"#);
        let bone = bone_from_extras(&json).expect("valid").expect("a bone");
        assert_eq!(bone.euler, order, "{name}");
    }
    // Extreme but finite values stay finite: limits near f32's range (π·x would overflow before
    // the division by 180), a frame with huge or tiny components (whose length over- or
    // underflows).
    let bone = bone_from_extras(r#"{"ik": {"dof": "x", "min": 2e38, "max": 3e38}}"#)
        .expect("valid")
        .expect("a bone");
    assert!(bone.min.is_finite() && bone.max.is_finite(), "limits {} {}", bone.min, bone.max);
    for frame in ["[1e20, 0, 0, 0]", "[1e-30, 0, 0, 1e-30]"] {
        let json = format!(r#"{{"ik": {{"dof": "x", "frame": {frame}}}}}"#);
        let bone = bone_from_extras(&json).expect("valid").expect("a bone");
        assert!((bone.frame.length() - 1.0).abs() < 1e-6, "{frame}: a unit frame, got {}", bone.frame);
    }
}

#[test]
fn presets_and_fk_targets_on_fox_and_cesium_man() {
    let Some(assets) = shared_assets() else { return };
    // The Fox's names follow the humanoid conventions (b_RightUpperArm_06, b_RightForeArm_07):
    // the preset rigs its foreleg with no extras and no per-bone code.
    let mut app = gltf_app(assets.clone());
    let (scenes, _) = load_gltf(&mut app, "fox/Fox.glb");
    let fox = app.world_mut().spawn((WorldAssetRoot(scenes[0].clone()), IkRig::humanoid())).id();
    let ready = wait_ready(&mut app, fox);
    assert!(ready.from_preset >= 8, "preset bones on the fox: {}", ready.from_preset);
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let paw =
        app.world_mut().spawn(IkChainByName::new(fox, "b_RightUpperArm_06", "b_RightHand_08", target)).id();
    app.update();
    let rate = reaches_fk_targets(&mut app, paw, Vec3::ZERO, 100, 5);
    println!("Fox (preset), right foreleg: {:.1}% of 100 FK targets reached", rate * 100.0);
    assert!(rate >= 0.97, "fox reach rate {rate}");

    // CesiumMan's names are its own: an explicit rig.
    let mut app = gltf_app(assets);
    let (scenes, _) = load_gltf(&mut app, "cesium-man/CesiumMan.glb");
    let limits = |d: f32| Bone::new(Dof::XYZ).with_limits(Vec3::splat(-d), Vec3::splat(d));
    let man = app
        .world_mut()
        .spawn((
            WorldAssetRoot(scenes[0].clone()),
            IkRig::default()
                .with_bone("Skeleton_arm_joint_R", limits(1.2))
                .with_bone("Skeleton_arm_joint_R__2_", limits(1.2))
                .with_bone("Skeleton_arm_joint_R__3_", limits(0.6)),
        ))
        .id();
    wait_ready(&mut app, man);
    let target = app.world_mut().spawn((Transform::default(), IkTarget::default())).id();
    let hand = app
        .world_mut()
        .spawn(IkChainByName::new(man, "Skeleton_arm_joint_R", "Skeleton_arm_joint_R__3_", target))
        .id();
    app.update();
    let rate = reaches_fk_targets(&mut app, hand, Vec3::ZERO, 100, 6);
    println!("CesiumMan, right arm: {:.1}% of 100 FK targets reached", rate * 100.0);
    assert!(rate >= 0.97, "CesiumMan reach rate {rate}");
}
