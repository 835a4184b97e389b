//! Full-body IK: the bundled humanoid keeps both feet planted (the left one on a step), reaches
//! with both hands for two targets you drag with the mouse, and looks at a third (yellow).
//!
//! Five chains on one skeleton, solved as one problem every frame: the feet are primary goals
//! with position and orientation (flat on the step and the ground), the hands and the head's
//! look-at are secondary, so they use only the freedom the feet leave; `IkRootMotion` lets the
//! hips drop and turn; pole entities in front of the knees keep them bending forwards. The panel
//! tunes every chain (priority, target rotation weight, damping, limits; a full-body problem
//! always solves by damped least squares).
//!
//! Run with `cargo run --release --example full_body` (`--screenshot PATH` saves a picture and
//! exits).

mod support;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

/// Height of the step under the left foot, metres.
const STEP: f32 = 0.18;

fn main() -> AppExit {
    App::new()
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: full body",
            camera: (Vec3::new(-1.5, 1.45, 2.6), Vec3::new(0.0, 0.85, 0.0)),
            ..default()
        })
        .add_systems(Startup, setup)
        .run()
}

fn setup(
    mut commands: Commands,
    assets: Res<AssetServer>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let character = support::spawn_humanoid(&mut commands, &assets, Transform::default());
    commands.entity(character).insert(IkRootMotion::default());

    // The step under the left foot (the humanoid's left is +X), a little forward.
    commands.spawn((
        Name::new("Step"),
        Mesh3d(meshes.add(Cuboid::new(0.3, STEP, 0.45))),
        MeshMaterial3d(materials.add(Color::srgb(0.55, 0.5, 0.45))),
        Transform::from_xyz(0.12, STEP * 0.5, 0.12),
        Pickable::IGNORE,
    ));

    // The five chains share the spine or the root, so they are solved together, with the
    // settings of the first spawned (the left foot: see `IkStatus::settings_from`); the poles
    // and the root's way home settle the pose, so no rest-pose pull is set.
    // Foot targets: where each foot joint stands (8 cm above its sole), flat. Their rotation is
    // part of the goal (`IkTarget::WITH_ROTATION`).
    let feet = [
        ("Left foot", "LeftThigh", "LeftFoot", Vec3::new(0.10, STEP + 0.08, 0.12), 0.10),
        ("Right foot", "RightThigh", "RightFoot", Vec3::new(-0.10, 0.08, -0.02), -0.10),
    ];
    for (name, thigh, foot, at, x) in feet {
        let target = commands
            .spawn((
                Name::new(format!("{name} target")),
                Transform::from_translation(at),
                IkTarget::WITH_ROTATION,
            ))
            .id();
        // Knees bend towards a point well in front of them.
        let pole =
            commands.spawn((Name::new(format!("{name} knee pole")), Transform::from_xyz(x, 0.5, 1.5))).id();
        commands.spawn((
            Name::new(name),
            IkChainByName::new(character, thigh, foot, target)
                .with_chain(move |chain| chain.with_priority(IkPriority::Primary).with_pole(pole)),
        ));
    }

    // Hands: from the spine, so bending the spine serves both (and the feet hold).
    let hands = [
        (
            "Left hand",
            "LeftHand",
            Vec3::new(0.3, 1.12, 0.4),
            support::LEFT_PALM,
            Color::srgb(0.15, 0.35, 0.9),
        ),
        (
            "Right hand",
            "RightHand",
            Vec3::new(-0.34, 0.98, 0.42),
            support::RIGHT_PALM,
            Color::srgb(0.9, 0.15, 0.1),
        ),
    ];
    for (name, hand, at, palm, color) in hands {
        let target = support::spawn_target(&mut commands, &mut meshes, &mut materials, at, color);
        commands.spawn((
            Name::new(name),
            IkChainByName::new(character, "Spine", hand, target)
                .with_chain(move |chain| chain.with_effector_offset(palm)),
        ));
    }

    // The head looks at the yellow target: its forward axis (+Z) points at it.
    let look = support::spawn_target(
        &mut commands,
        &mut meshes,
        &mut materials,
        Vec3::new(-0.6, 1.3, 1.4),
        Color::srgb(0.95, 0.8, 0.1),
    );
    commands.spawn((
        Name::new("Look at"),
        IkChainByName::new(character, "Neck", "Head", look).with_chain(|chain| chain.with_look_at(Vec3::Z)),
    ));
}
