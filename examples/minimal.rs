//! The smallest IK scene: a procedural three-bone arm (no glTF) follows a target you drag.
//!
//! Run with `cargo run --example minimal`.

mod support;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

fn main() -> AppExit {
    App::new()
        // The examples' shared set-up: `DefaultPlugins`, `MeshPickingPlugin` (to drag the
        // target), `IkPlugin::default()` and `IkGizmosPlugin`, a camera, a light and the ground.
        // In your own app, IK needs only `app.add_plugins((DefaultPlugins, IkPlugin::default()))`.
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: minimal",
            panel: false,
            camera: (Vec3::new(0.0, 1.0, 2.6), Vec3::new(0.0, 0.8, 0.0)),
            ..default()
        })
        .add_systems(Startup, setup)
        .run()
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let segment = meshes.add(Capsule3d::new(0.04, 0.3).mesh());
    let material = materials.add(Color::srgb(0.8, 0.7, 0.3));
    // Each bone is a capsule drawn half a bone above its joint, pointing up (+Y).
    let bone = |commands: &mut Commands, parent: Option<Entity>, y: f32, joint: Bone| {
        let mut e = commands.spawn((Transform::from_xyz(0.0, y, 0.0), Visibility::default(), joint));
        e.with_child((
            Mesh3d(segment.clone()),
            MeshMaterial3d(material.clone()),
            Transform::from_xyz(0.0, 0.19, 0.0),
        ));
        if let Some(parent) = parent {
            e.insert(ChildOf(parent));
        }
        e.id()
    };
    let shoulder = bone(&mut commands, None, 0.3, Bone::new(Dof::XZ));
    let elbow = bone(
        &mut commands,
        Some(shoulder),
        0.38,
        Bone::new(Dof::X).with_limits(Vec3::splat(0.0), Vec3::splat(2.6)),
    );
    let wrist = bone(
        &mut commands,
        Some(elbow),
        0.38,
        Bone::new(Dof::XZ).with_limits(Vec3::splat(-1.0), Vec3::splat(1.0)),
    );
    let tip = commands.spawn((Transform::from_xyz(0.0, 0.38, 0.0), ChildOf(wrist))).id();

    let target = support::spawn_target(
        &mut commands,
        &mut meshes,
        &mut materials,
        Vec3::new(0.45, 0.9, 0.3),
        Color::srgb(0.9, 0.15, 0.1),
    );
    commands.spawn(IkChain::new(shoulder, tip, target));
}
