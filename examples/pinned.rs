//! Start is not an ancestor of end: the chain runs from the left hand to the right hand, so the
//! left hand stays on the wall while the right hand reaches for the target and the body follows.
//!
//! Run with `cargo run --release --example pinned`.

mod support;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

fn main() -> AppExit {
    App::new()
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: pinned",
            camera: (Vec3::new(-0.6, 1.6, 2.9), Vec3::new(0.0, 1.0, 0.0)),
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
    // The wall touches the left hand's palm where it hangs in the bind pose.
    commands.spawn((
        Mesh3d(meshes.add(Cuboid::new(0.05, 1.6, 1.2))),
        MeshMaterial3d(materials.add(Color::srgb(0.65, 0.6, 0.55))),
        Transform::from_xyz(0.50, 0.8, 0.0),
        Pickable::IGNORE,
    ));
    let target = support::spawn_target(
        &mut commands,
        &mut meshes,
        &mut materials,
        Vec3::new(-0.3, 1.15, 0.4),
        Color::srgb(0.9, 0.15, 0.1),
    );
    commands.spawn((
        Name::new("Hand to hand"),
        IkChainByName::new(character, "LeftHand", "RightHand", target)
            .with_chain(|chain| chain.with_effector_offset(support::RIGHT_PALM).with_rest_weight(0.05)),
    ));
}
