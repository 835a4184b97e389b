//! An Acclaim ASF skeleton playing an AMC motion, drawn as capsules, with IK on the left arm
//! (within the file's own limits) reaching for a target you drag, and the tuning panel.
//!
//! Run with `cargo run --release --example asf -- [SKELETON.asf [MOTION.amc]]` (default: the
//! repo's `assets/mocap/sample.asf` and `wave.amc`; CMU files such as
//! `../shared/assets/cmu-asf-amc/backflip.asf ../shared/assets/cmu-asf-amc/backflip.amc` work
//! too: each path is taken as given). `--screenshot PATH` saves
//! a picture and exits.

mod support;

use std::path::PathBuf;

use bevy::prelude::*;
use bevy_jacobian_ik::asf::{
    AmcMotion, AmcPlayback, AsfJoint, AsfSkeleton, AsfSpawnSettings, spawn_asf_skeleton,
};
use bevy_jacobian_ik::prelude::*;

/// The positional arguments, as the usage shows them.
const USAGE: &str = "[SKELETON.asf [MOTION.amc]]";

/// The files to load: positional arguments, or the repo's sample pair.
fn files() -> (PathBuf, Option<PathBuf>) {
    // Stops at an unknown flag, and prints the usage for `-h` (before the files are read).
    support::check_args(&[], Some(USAGE));
    let mut positional = Vec::new();
    // (As `OsString`s: a path need not be UTF-8.)
    let mut args = std::env::args_os().skip(1);
    while let Some(arg) = args.next() {
        let a = arg.to_string_lossy();
        if a == "--screenshot" {
            args.next();
        } else if !a.starts_with('-') {
            positional.push(PathBuf::from(arg));
        }
    }
    let mocap = support::repo_dir::repo_dir().join("assets/mocap");
    match positional.len() {
        0 => (mocap.join("sample.asf"), Some(mocap.join("wave.amc"))),
        1 => (positional.remove(0), None),
        2 => (positional.remove(0), Some(positional.remove(0))),
        _ => {
            eprintln!("error: at most two files, an ASF skeleton and an AMC motion");
            std::process::exit(2);
        }
    }
}

/// Reads and parses the files, or says what is wrong with them.
fn load() -> Result<(AsfSkeleton, Option<AmcMotion>), String> {
    let (asf_path, amc_path) = files();
    let read = |p: &PathBuf| std::fs::read_to_string(p).map_err(|e| format!("{}: {e}", p.display()));
    let skeleton =
        AsfSkeleton::parse(&read(&asf_path)?).map_err(|e| format!("{}: {e}", asf_path.display()))?;
    let motion = match amc_path {
        Some(p) => {
            Some(AmcMotion::parse(&read(&p)?, &skeleton).map_err(|e| format!("{}: {e}", p.display()))?)
        }
        None => None,
    };
    Ok((skeleton, motion))
}

fn main() -> AppExit {
    let (skeleton, motion) = match load() {
        Ok(loaded) => loaded,
        Err(message) => {
            eprintln!("error: {message}");
            return AppExit::from_code(1);
        }
    };
    App::new()
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: ASF/AMC",
            positional: Some(USAGE),
            camera: (Vec3::new(-0.9, 1.5, 2.6), Vec3::new(0.0, 1.0, 0.0)),
            ..default()
        })
        .insert_resource(Loaded(skeleton, motion))
        .add_systems(Startup, setup)
        .add_systems(Update, add_capsules)
        .run()
}

#[derive(Resource)]
struct Loaded(AsfSkeleton, Option<AmcMotion>);

fn setup(
    mut commands: Commands,
    loaded: Res<Loaded>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let Loaded(skeleton, motion) = &*loaded;
    // Default settings place any skeleton that parsed (the parser checks its size in metres).
    let settings = AsfSpawnSettings::default();
    // Metres per file unit, as the spawn scales the bones (the file's own unit by default).
    let scale = settings.scale.unwrap_or_else(|| skeleton.meters_per_unit());
    let root = spawn_asf_skeleton(&mut commands, skeleton, settings)
        .expect("a parsed skeleton spawns with the default settings");
    if let Some(motion) = motion {
        commands.entity(root).insert(AmcPlayback::new(motion.clone()));
    }
    let target = support::spawn_target(
        &mut commands,
        &mut meshes,
        &mut materials,
        Vec3::new(0.45, 1.35, 0.3),
        Color::srgb(0.9, 0.15, 0.1),
    );
    // The left arm, shoulder to the tip of the hand, within the file's limits.
    // (The spawned joint's `AsfJoint::tip()` is the same offset; the chain is made before the
    // bones exist, so it is computed here from the file.)
    let tip = skeleton.bone("lhand").map_or(Vec3::ZERO, |b| b.direction * b.length * scale);
    commands.spawn((
        Name::new("Left arm"),
        IkChainByName::new(root, "lhumerus", "lhand", target)
            .with_chain(|c| c.with_effector_offset(tip).with_rest_weight(0.05)),
    ));
}

/// Gives every bone of a newly spawned skeleton a capsule along its segment.
fn add_capsules(
    mut commands: Commands,
    joints: Query<(Entity, &AsfJoint), Added<AsfJoint>>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    // Runs every frame: only a frame with new joints makes a material.
    if joints.is_empty() {
        return;
    }
    let material = materials.add(StandardMaterial {
        base_color: Color::srgb(0.85, 0.72, 0.55),
        perceptual_roughness: 0.7,
        ..default()
    });
    for (entity, joint) in &joints {
        commands.entity(entity).insert(Visibility::default());
        if joint.length < 1e-4 {
            continue;
        }
        let radius = (joint.length * 0.18).clamp(0.012, 0.04);
        let mesh = meshes.add(Capsule3d::new(radius, (joint.length - radius).max(0.0)));
        commands.spawn((
            Mesh3d(mesh),
            MeshMaterial3d(material.clone()),
            Transform::from_translation(joint.tip() * 0.5)
                .with_rotation(Quat::from_rotation_arc(Vec3::Y, joint.direction)),
            ChildOf(entity),
            Pickable::IGNORE,
        ));
    }
}
