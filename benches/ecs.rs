//! Headless ECS benchmark of the IK systems: N skeletons of 30 joints with 4 chains each,
//! targets moving smoothly (so every frame warm-starts from the last), on 1 and 2 threads.
//!
//! `cargo bench --bench ecs` runs each configuration in its own process (Bevy's compute task
//! pool is set once per process) and prints ms per frame of the IK systems alone, measured from
//! a system just before `IkSystems::Prepare` to one just after `IkSystems::Writeback`, and the
//! 1 → 2 thread speed-up. `ECS_BENCH_FRAMES=N` changes the number of measured frames.

use std::process::Command;
use std::time::{Duration, Instant};

use bevy::app::TaskPoolThreadAssignmentPolicy;
use bevy::prelude::*;
use bevy::tasks::available_parallelism;
use bevy_jacobian_ik::prelude::*;

#[derive(Resource, Default)]
struct Timing {
    start: Option<Instant>,
    frames: Vec<Duration>,
    measuring: bool,
}

#[derive(Component)]
struct Orbit {
    centre: Vec3,
    radius: f32,
    phase: f32,
}

/// hips → 5 spine joints → head; four limbs of 6 joints from the chest and the hips (30 joints).
fn spawn_character(commands: &mut Commands, origin: Vec3, index: usize) {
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
            ..IkChain::new(first, joint, target)
        });
    }
}

fn run(characters: usize, threads: usize, frames: usize) -> (f64, f64, f64) {
    let mut app = App::new();
    // One thread: IK solves on the calling thread only. Two: a compute pool of two threads.
    let policy = |n: usize| TaskPoolThreadAssignmentPolicy {
        min_threads: n,
        max_threads: n,
        percent: 1.0,
        on_thread_spawn: None,
        on_thread_destroy: None,
    };
    app.add_plugins((
        MinimalPlugins.set(TaskPoolPlugin {
            task_pool_options: TaskPoolOptions {
                min_total_threads: threads + 2,
                max_total_threads: threads + 2,
                io: policy(1),
                async_compute: policy(1),
                compute: policy(threads),
            },
        }),
        TransformPlugin,
        IkPlugin { parallel: threads > 1 },
    ));
    app.init_resource::<Timing>();
    app.add_systems(Startup, move |mut commands: Commands| {
        for i in 0..characters {
            spawn_character(&mut commands, Vec3::new((i % 40) as f32 * 2.0, 0.0, (i / 40) as f32 * 2.0), i);
        }
    });
    app.add_systems(Update, |time: Res<Time>, mut targets: Query<(&mut Transform, &Orbit)>| {
        let t = time.elapsed_secs() * 2.0;
        for (mut transform, orbit) in &mut targets {
            let a = t + orbit.phase;
            transform.translation =
                orbit.centre + Vec3::new(a.cos(), a.sin(), (a * 0.7).sin()) * orbit.radius;
        }
    });
    app.add_systems(
        PostUpdate,
        (
            (|mut timing: ResMut<Timing>| timing.start = Some(Instant::now())).before(IkSystems::Prepare),
            (|mut timing: ResMut<Timing>| {
                if let Some(start) = timing.start.take()
                    && timing.measuring
                {
                    timing.frames.push(start.elapsed());
                }
            })
            .after(IkSystems::Writeback),
        ),
    );
    // Warm up: the first frames solve from the rest pose.
    for _ in 0..20 {
        app.update();
    }
    app.world_mut().resource_mut::<Timing>().measuring = true;
    for _ in 0..frames {
        app.update();
    }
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
    let mut reached = 0usize;
    let mut total = 0usize;
    let mut q = app.world_mut().query::<&IkStatus>();
    for status in q.iter(app.world()) {
        total += 1;
        reached += usize::from(status.reached);
    }
    let timing = app.world().resource::<Timing>();
    let mut ms: Vec<f64> = timing.frames.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    (ms[ms.len() / 2], mean, reached as f64 / total as f64)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = std::env::var("ECS_BENCH_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(100);
    if let Some(pos) = args.iter().position(|a| a == "--child") {
        let characters: usize = args[pos + 1].parse().expect("characters");
        let threads: usize = args[pos + 2].parse().expect("threads");
        let (median, mean, rate) = run(characters, threads, frames);
        println!("RESULT {median} {mean} {rate}");
        return;
    }
    // `cargo bench` passes `--bench`; any other argument is a filter we do not need.
    let exe = std::env::current_exe().expect("current exe");
    println!("available parallelism: {}", available_parallelism());
    println!("\n| characters | chains | threads | median ms/frame | mean ms/frame | chains reached |");
    println!("|---:|---:|---:|---:|---:|---:|");
    for characters in [100usize, 1000] {
        let mut medians = Vec::new();
        for threads in [1usize, 2] {
            let out = Command::new(&exe)
                .args(["--child", &characters.to_string(), &threads.to_string()])
                .output()
                .expect("run child");
            let text = String::from_utf8_lossy(&out.stdout);
            let line = text
                .lines()
                .find(|l| l.starts_with("RESULT"))
                .unwrap_or_else(|| panic!("child failed: {text}"));
            let v: Vec<f64> = line.split_whitespace().skip(1).map(|x| x.parse().expect("number")).collect();
            println!(
                "| {characters} | {} | {threads} | {:.2} | {:.2} | {:.1}% |",
                characters * 4,
                v[0],
                v[1],
                v[2] * 100.0
            );
            medians.push(v[0]);
        }
        println!("|  |  | 1 → 2 speed-up | {:.2}× |  |  |", medians[0] / medians[1]);
    }
}
