//! Many humanoids (`--count N`, default 200) reach for targets orbiting in front of them; the
//! frame time and the time IK takes (from `IkSystems::Prepare` to `IkSystems::Writeback`) are
//! shown on screen.
//!
//! Run with `cargo run --release --example crowd -- --count 500`.

mod support;

use std::time::{Duration, Instant};

use bevy::app::AnimationSystems;
use bevy::prelude::*;
use bevy::transform::TransformSystems;
use bevy_jacobian_ik::prelude::*;

#[derive(Component)]
struct Orbit {
    centre: Vec3,
    phase: f32,
}

/// When IK (its three phases, prepare to write-back) started this frame, and smoothed timings.
#[derive(Resource, Default)]
struct Timings {
    start: Option<Instant>,
    ik: f32,
    frame: f32,
}

#[derive(Component)]
struct Readout;

fn main() -> AppExit {
    support::check_args(&["--count"], None);
    let count: usize = match support::arg("--count").map(|c| c.parse::<usize>()) {
        None => 200,
        Some(Ok(count @ 1..=20_000)) => count,
        Some(_) => {
            eprintln!("error: --count takes a whole number of characters from 1 to 20000");
            std::process::exit(2);
        }
    };
    let side = (count as f32).sqrt().ceil();
    App::new()
        .add_plugins(support::ExamplePlugin {
            title: "bevy_jacobian_ik: crowd",
            panel: false,
            flags: &["--count"],
            camera: (
                Vec3::new(side * 0.45, side * 0.5 + 2.0, side * 1.3 + 2.5),
                Vec3::new(0.0, 0.6, side * 0.2),
            ),
            // The rows run 0.9 m apart from z = 0 back and across x = 0: ground under all of them
            // (up to 20,000 characters, 127 m deep).
            ground: (4.0 * 0.9 * side + 10.0).max(60.0),
            ..default()
        })
        .insert_resource(Count(count))
        .init_resource::<Timings>()
        .add_systems(Startup, (setup, no_gizmos))
        .add_systems(Update, (orbit, readout))
        // Right before the first IK phase and right after the last: the wall time from before
        // `IkSystems::Prepare` to after `IkSystems::Writeback` (other PostUpdate systems not
        // ordered against them may run in between on the multi-threaded executor).
        .add_systems(
            PostUpdate,
            (
                ik_started.after(AnimationSystems).before(IkSystems::Prepare),
                ik_finished.after(IkSystems::Writeback).before(TransformSystems::Propagate),
            ),
        )
        .run()
}

#[derive(Resource)]
struct Count(usize);

/// Debug lines for hundreds of chains would cost more than their IK: off here.
fn no_gizmos(mut store: ResMut<GizmoConfigStore>) {
    store.config_mut::<IkGizmos>().0.enabled = false;
}

fn setup(
    mut commands: Commands,
    assets: Res<AssetServer>,
    count: Res<Count>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let side = (count.0 as f32).sqrt().ceil() as usize;
    // One mesh and material for all targets (they draw in one batch); they orbit by themselves,
    // so they are not draggable.
    let (mesh, material) = support::target_look(&mut meshes, &mut materials, Color::srgb(0.9, 0.2, 0.1));
    for i in 0..count.0 {
        let (row, col) = (i / side, i % side);
        let origin = Vec3::new((col as f32 - side as f32 / 2.0) * 0.9, 0.0, row as f32 * -0.9);
        let character = support::spawn_humanoid(&mut commands, &assets, Transform::from_translation(origin));
        let centre = origin + Vec3::new(-0.3, 1.25, 0.35);
        let target = support::spawn_target_with(&mut commands, mesh.clone(), material.clone(), centre);
        commands.entity(target).insert(Orbit { centre, phase: i as f32 * 0.7 });
        commands.spawn(
            IkChainByName::new(character, "RightUpperArm", "RightHand", target)
                .with_chain(|chain| chain.with_effector_offset(support::RIGHT_PALM)),
        );
    }
    commands.spawn((
        Readout,
        Text::new(""),
        TextFont { font_size: FontSize::Px(22.0), ..default() },
        Node { position_type: PositionType::Absolute, top: px(12), left: px(12), ..default() },
    ));
}

fn orbit(time: Res<Time>, mut targets: Query<(&mut Transform, &Orbit)>) {
    let t = time.elapsed_secs();
    for (mut transform, o) in &mut targets {
        let a = t * 1.3 + o.phase;
        transform.translation = o.centre + Vec3::new(a.cos() * 0.15, a.sin() * 0.15, (a * 0.5).sin() * 0.1);
    }
}

fn ik_started(mut timings: ResMut<Timings>) {
    timings.start = Some(Instant::now());
}

fn ik_finished(mut timings: ResMut<Timings>, time: Res<Time>) {
    let ik = timings.start.map_or(Duration::ZERO, |s| s.elapsed()).as_secs_f32() * 1000.0;
    let frame = time.delta_secs() * 1000.0;
    // Exponential smoothing so the numbers can be read.
    timings.ik += (ik - timings.ik) * 0.1;
    timings.frame += (frame - timings.frame) * 0.1;
}

fn readout(
    timings: Res<Timings>,
    count: Res<Count>,
    chains: Query<&IkStatus>,
    mut text: Query<&mut Text, With<Readout>>,
) {
    let reached = chains.iter().filter(|s| s.reached).count();
    for mut t in &mut text {
        t.0 = format!(
            "{} characters, {reached} reached\nframe {:.1} ms\nIK {:.2} ms",
            count.0, timings.frame, timings.ik
        );
    }
}
