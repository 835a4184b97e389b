//! Headless ECS benchmark of the IK systems: N skeletons of 30 joints with 4 chains each,
//! targets moving smoothly (so every frame warm-starts from the last), on 1 and 2 threads.
//!
//! `cargo bench --bench ecs` runs each configuration in its own process (Bevy's compute task
//! pool is set once per process) and prints ms per frame of the IK systems alone, measured from
//! a system just before `IkSystems::Prepare` to one just after `IkSystems::Writeback`, and the
//! 1 → 2 thread speed-up. `ECS_BENCH_FRAMES=N` changes the number of measured frames, and
//! `ECS_BENCH_REST=w` gives every chain a rest-pose pull of weight `w` (none by default).

#[path = "support/ecs_harness.rs"]
mod ecs_harness;

use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;

#[derive(Component)]
struct Orbit {
    centre: Vec3,
    radius: f32,
    phase: f32,
}

/// hips → 5 spine joints → head; four limbs of 6 joints from the chest and the hips (30 joints).
fn spawn_character(commands: &mut Commands, origin: Vec3, index: usize) {
    let rest_weight: f32 = std::env::var("ECS_BENCH_REST").ok().and_then(|s| s.parse().ok()).unwrap_or(0.0);
    let hips = commands.spawn((Transform::from_translation(origin + Vec3::Y), Bone::new(Dof::XYZ))).id();
    let mut spine = hips;
    let mut chest = hips;
    for i in 0..5 {
        spine = commands
            .spawn((
                Transform::from_xyz(0.0, 0.12, 0.0),
                Bone::new(Dof::XYZ)
                    .with_limits(Vec3::splat(-0.3), Vec3::splat(0.3))
                    .with_stiffness(Vec3::splat(4.0)),
                ChildOf(spine),
            ))
            .id();
        if i == 3 {
            chest = spine;
        }
    }
    let hips_at = origin + Vec3::Y;
    let chest_at = hips_at + Vec3::Y * 0.12 * 4.0;
    let limbs = [
        (chest, chest_at, Vec3::new(-0.18, 0.0, 0.0), Vec3::new(-1.0, -0.3, 0.0)),
        (chest, chest_at, Vec3::new(0.18, 0.0, 0.0), Vec3::new(1.0, -0.3, 0.0)),
        (hips, hips_at, Vec3::new(-0.1, -0.05, 0.0), Vec3::new(0.0, -1.0, 0.1)),
        (hips, hips_at, Vec3::new(0.1, -0.05, 0.0), Vec3::new(0.0, -1.0, 0.1)),
    ];
    for (k, (parent, parent_at, offset, direction)) in limbs.into_iter().enumerate() {
        let mut joint =
            commands.spawn((Transform::from_translation(offset), Bone::new(Dof::XYZ), ChildOf(parent))).id();
        let first = joint;
        let root = parent_at + offset;
        let mut tip = root;
        // A gently curved limb (a straight one would start in a singular pose).
        let bend = Quat::from_axis_angle(direction.cross(Vec3::Z).normalize(), 0.2);
        let mut dir = direction.normalize();
        for _ in 0..5 {
            let step = dir * 0.15;
            dir = bend * dir;
            tip += step;
            joint = commands
                .spawn((
                    Transform::from_translation(step),
                    Bone::new(Dof::XYZ).with_limits(Vec3::splat(-1.5), Vec3::splat(1.5)),
                    ChildOf(joint),
                ))
                .id();
        }
        // The target circles a point a little inside the rest tip: always within reach.
        let target = commands
            .spawn((
                Transform::from_translation(tip),
                IkTarget::default(),
                Orbit { centre: tip.lerp(root, 0.15), radius: 0.06, phase: index as f32 + k as f32 },
            ))
            .id();
        commands.spawn(IkChain {
            record_errors: std::env::var_os("ECS_BENCH_DEBUG").is_some(),
            rest_weight,
            ..IkChain::new(first, joint, target)
        });
    }
}

fn run(characters: usize, threads: usize, frames: usize) -> (f64, f64, f64) {
    let mut app = ecs_harness::app(threads);
    app.add_systems(Startup, move |mut commands: Commands| {
        for i in 0..characters {
            spawn_character(&mut commands, Vec3::new((i % 40) as f32 * 2.0, 0.0, (i / 40) as f32 * 2.0), i);
        }
    });
    // Driven by the frame count (`ECS_BENCH_FPS` frames per second of the orbit, 60 by
    // default), not the clock: every configuration moves its targets alike, however long its
    // frames take.
    let fps: f32 = std::env::var("ECS_BENCH_FPS").ok().and_then(|s| s.parse().ok()).unwrap_or(60.0);
    app.add_systems(Update, move |mut frame: Local<u32>, mut targets: Query<(&mut Transform, &Orbit)>| {
        *frame += 1;
        let t = *frame as f32 / fps * 2.0;
        for (mut transform, orbit) in &mut targets {
            let a = t + orbit.phase;
            transform.translation =
                orbit.centre + Vec3::new(a.cos(), a.sin(), (a * 0.7).sin()) * orbit.radius;
        }
    });
    let result = ecs_harness::measure(&mut app, frames);
    if std::env::var_os("ECS_BENCH_DEBUG").is_some() {
        let mut q = app.world_mut().query::<(Entity, &IkChain, &IkStatus)>();
        let chains: Vec<(Entity, IkChain, IkStatus)> =
            q.iter(app.world()).take(4).map(|(e, c, s)| (e, c.clone(), s.clone())).collect();
        for (e, c, s) in chains {
            let g = |x: Entity| app.world().get::<GlobalTransform>(x).map(|g| g.translation());
            eprintln!(
                "{e}: start {:?} end {:?} target {:?} reached {} err {}",
                g(c.start),
                g(c.end),
                g(c.target),
                s.reached,
                s.error
            );
        }
    }
    result
}

fn main() {
    let frames: usize = std::env::var("ECS_BENCH_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(100);
    if ecs_harness::child(frames, run) {
        return;
    }
    // `cargo bench` passes `--bench`; any other argument is a filter we do not need.
    ecs_harness::table(4);
}
