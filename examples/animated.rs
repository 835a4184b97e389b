//! The humanoid plays its idle clip while IK keeps its left hand on a target that circles in
//! front of it: IK runs after the animation every frame, so both show in the same frame.
//!
//! Run with `cargo run --release --example animated`.

mod support;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

#[derive(Component)]
struct Circling {
    centre: Vec3,
    radius: f32,
}

fn main() -> AppExit {
    App::new()
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: animated",
            camera: (Vec3::new(1.1, 1.5, 2.4), Vec3::new(0.2, 1.1, 0.0)),
            ..default()
        })
        .add_systems(Startup, setup)
        .add_systems(Update, circle)
        .run()
}

fn setup(
    mut commands: Commands,
    assets: Res<AssetServer>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let character = support::spawn_humanoid(&mut commands, &assets, Transform::default());
    // Clip 0 is "Idle" (clip 1 is "Wave").
    commands.entity(character).insert(support::PlayClip(0)).observe(support::play_clip);
    let centre = Vec3::new(0.32, 1.2, 0.38);
    // It circles by itself (not draggable).
    let (mesh, material) = support::target_look(&mut meshes, &mut materials, Color::srgb(0.1, 0.6, 0.95));
    let target = support::spawn_target_with(&mut commands, mesh, material, centre);
    commands.entity(target).insert(Circling { centre, radius: 0.12 });
    commands.spawn((
        Name::new("Left arm"),
        IkChainByName::new(character, "LeftUpperArm", "LeftHand", target)
            .with_chain(|chain| chain.with_effector_offset(support::LEFT_PALM)),
    ));
}

fn circle(time: Res<Time>, mut targets: Query<(&mut Transform, &Circling)>) {
    let t = time.elapsed_secs() * 1.5;
    for (mut transform, c) in &mut targets {
        transform.translation = c.centre + Vec3::new(t.cos(), t.sin(), 0.0) * c.radius;
    }
}
