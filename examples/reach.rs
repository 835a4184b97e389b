//! The main scene: the bundled humanoid reaches with its right arm (shoulder to hand) for a
//! target sphere you drag with the mouse, with gizmos and the tuning panel.
//!
//! Run with `cargo run --release --example reach` (`--screenshot PATH` saves a picture and exits).

mod support;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

fn main() -> AppExit {
    App::new()
        .add_plugins(support::ExamplePlugin { title: "bevy_jacobian_ik: reach", ..default() })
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
    let target = support::spawn_target(
        &mut commands,
        &mut meshes,
        &mut materials,
        Vec3::new(-0.38, 1.32, 0.38),
        Color::srgb(0.9, 0.15, 0.1),
    );
    // Bones and limits come from the file's IK extras; the chain is found by name once the
    // scene is ready. The effector is the palm, 8 cm past the wrist along the hand.
    commands.spawn((
        Name::new("Right arm"),
        IkChainByName::new(character, "RightUpperArm", "RightHand", target)
            .with_chain(|chain| chain.with_effector_offset(support::RIGHT_PALM).with_rest_weight(0.05)),
    ));
}
