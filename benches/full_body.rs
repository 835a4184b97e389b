//! Full-body IK benchmark: the bundled humanoid's skeleton (34 joints) with five goals, both
//! feet planted (primary, position and orientation), both hands reaching moving targets and the
//! head looking at a third, the root free to move; every frame warm-starts from the last.
//!
//! `cargo bench --bench full_body` prints
//! 1. the solver alone: µs per solve, iterations, goals reached, over a 2,000-frame motion;
//! 2. the plugin: ms per frame of the IK systems for 100 and 1,000 such characters on 1 and 2
//!    threads (each configuration in its own process, as in `benches/ecs.rs`);
//!
//! then runs the criterion measurement of the warm solve. `FULL_BODY_FRAMES=N` changes the
//! number of measured ECS frames.

#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;

use std::hint::black_box;
use std::process::Command;
use std::time::{Duration, Instant};

use bevy::app::TaskPoolThreadAssignmentPolicy;
use bevy::math::Affine3A;
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::tasks::available_parallelism;
use bevy_jacobian_ik::prelude::*;
use bevy_jacobian_ik::solver::{BodyProblem, BodySettings, BodySolver, Goal, Joint, Priority, Skeleton};
use criterion::Criterion;

/// The hand targets circle these points (character frame), the head's target moves in front.
const LEFT_HAND: Vec3 = Vec3::new(0.28, 1.15, 0.35);
const RIGHT_HAND: Vec3 = Vec3::new(-0.28, 1.15, 0.35);
const LOOK: Vec3 = Vec3::new(0.0, 1.6, 1.5);

fn motion(t: f32, phase: f32) -> [Vec3; 3] {
    let a = t * 2.0 + phase;
    let circle = |c: Vec3, s: f32| c + Vec3::new(a.cos() * s, (a * 1.3).sin() * s, (a * 0.7).sin() * s);
    [
        circle(LEFT_HAND, 0.08),
        circle(RIGHT_HAND, 0.08),
        LOOK + Vec3::new((a * 0.5).sin() * 0.6, (a * 0.8).cos() * 0.3, 0.0),
    ]
}

fn skeleton() -> (Skeleton, impl Fn(&str) -> usize) {
    let specs = humanoid_glb::skeleton();
    let mut skeleton = Skeleton::new(Affine3A::IDENTITY);
    for spec in &specs {
        let mut joint = Joint::fixed(spec.translation).with_rest(spec.rotation);
        if let Some(ik) = spec.ik {
            joint.dof = Dof::from_flags(ik.dof.contains('x'), ik.dof.contains('y'), ik.dof.contains('z'));
            joint.min = Vec3::from(ik.min.map(f32::to_radians));
            joint.max = Vec3::from(ik.max.map(f32::to_radians));
            joint.stiffness = Vec3::from(ik.stiffness);
        }
        skeleton.add(spec.parent, joint).expect("parents first");
    }
    let names: Vec<&'static str> = specs.iter().map(|s| s.name).collect();
    (skeleton, move |n: &str| names.iter().position(|x| *x == n).expect("joint"))
}

/// The five-goal problem; returns it with the indices of the goals to move each frame.
fn problem(skeleton: &Skeleton, index: &impl Fn(&str) -> usize) -> BodyProblem {
    let mut p = BodyProblem::new(skeleton);
    for (start, end) in [
        ("LeftThigh", "LeftFoot"),
        ("RightThigh", "RightFoot"),
        ("Spine", "LeftHand"),
        ("Spine", "RightHand"),
        ("Neck", "Head"),
    ] {
        p.add_chain(skeleton, index(start), index(end)).expect("connected");
    }
    p.floating_root = true;
    for foot in ["LeftFoot", "RightFoot"] {
        p.goals.push(Goal::pin(skeleton, index(foot)).with_priority(Priority::Primary));
    }
    let [l, r, look] = motion(0.0, 0.0);
    p.goals.push(Goal::position(index("LeftHand"), l));
    p.goals.push(Goal::position(index("RightHand"), r));
    p.goals.push(Goal::look_at(index("Head"), Vec3::Z, look));
    p
}

fn solver_table() -> (Skeleton, BodyProblem) {
    let (mut skeleton, index) = skeleton();
    let mut p = problem(&skeleton, &index);
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let rows: usize = p.goals.iter().map(|g| 3 + 3 * usize::from(g.orientation.is_some())).sum();
    let unknowns: usize = skeleton
        .joints()
        .iter()
        .zip(&p.movable)
        .filter(|(_, m)| **m)
        .map(|(j, _)| j.dof.count())
        .sum::<usize>()
        + 6;
    let frames = 2000;
    let (mut times, mut iterations, mut reached) = (Vec::new(), Vec::new(), 0);
    for f in 0..frames {
        let [l, r, look] = motion(f as f32 / 60.0, 0.0);
        p.goals[2].position = l;
        p.goals[3].position = r;
        p.goals[4].position = look;
        let start = Instant::now();
        let report = solver.solve(&mut skeleton, &p, &settings).expect("valid");
        times.push(start.elapsed().as_secs_f64() * 1e6);
        iterations.push(report.iterations);
        reached += usize::from(report.reached);
    }
    times.sort_by(f64::total_cmp);
    iterations.sort_unstable();
    println!(
        "\nFull body, solver alone: {} joints, {unknowns} unknowns (6 of them the root), {rows} rows, 5 goals",
        skeleton.len()
    );
    println!(
        "\n| frames | goals all reached | median µs/solve | p95 µs/solve | median iterations | p95 iterations |"
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    println!(
        "| {frames} | {:.1}% | {:.1} | {:.1} | {} | {} |",
        100.0 * reached as f64 / frames as f64,
        times[frames / 2],
        times[frames * 95 / 100],
        iterations[frames / 2],
        iterations[frames * 95 / 100]
    );
    (skeleton, p)
}

#[derive(Resource, Default)]
struct Timing {
    start: Option<Instant>,
    frames: Vec<Duration>,
    measuring: bool,
}

#[derive(Component)]
struct Moving {
    goal: usize,
    origin: Vec3,
    phase: f32,
}

fn spawn_character(world: &mut World, origin: Vec3, phase: f32) {
    let root = world.spawn((Transform::from_translation(origin), IkRootMotion::default())).id();
    let mut entities: Vec<Entity> = Vec::new();
    let mut by_name: HashMap<&str, Entity> = HashMap::default();
    for spec in humanoid_glb::skeleton() {
        let parent = spec.parent.map_or(root, |p| entities[p]);
        let mut e = world.spawn((
            Transform::from_translation(spec.translation).with_rotation(spec.rotation),
            ChildOf(parent),
        ));
        if let Some(ik) = spec.ik {
            let dof = Dof::from_flags(ik.dof.contains('x'), ik.dof.contains('y'), ik.dof.contains('z'));
            e.insert(
                Bone::new(dof)
                    .with_limits(
                        Vec3::from(ik.min.map(f32::to_radians)),
                        Vec3::from(ik.max.map(f32::to_radians)),
                    )
                    .with_stiffness(Vec3::from(ik.stiffness)),
            );
        }
        entities.push(e.id());
        by_name.insert(spec.name, e.id());
    }
    let world_of = |name: &str| {
        let specs = humanoid_glb::skeleton();
        let poses = humanoid_glb::bind_pose(&specs);
        let (_, r, t) = poses[humanoid_glb::index(&specs, name)].to_scale_rotation_translation();
        Transform::from_translation(origin + t).with_rotation(r)
    };
    for (thigh, foot) in [("LeftThigh", "LeftFoot"), ("RightThigh", "RightFoot")] {
        let t = world.spawn((world_of(foot), IkTarget::WITH_ROTATION)).id();
        world.spawn(IkChain::new(by_name[thigh], by_name[foot], t).with_priority(IkPriority::Primary));
    }
    for (goal, (start, end)) in
        [("Spine", "LeftHand"), ("Spine", "RightHand"), ("Neck", "Head")].into_iter().enumerate()
    {
        let at = motion(0.0, phase)[goal];
        let t = world
            .spawn((
                Transform::from_translation(origin + at),
                IkTarget::POSITION,
                Moving { goal, origin, phase },
            ))
            .id();
        let chain = IkChain::new(by_name[start], by_name[end], t);
        world.spawn(if goal == 2 { chain.with_look_at(Vec3::Z) } else { chain });
    }
}

fn run_ecs(characters: usize, threads: usize, frames: usize) -> (f64, f64, f64) {
    let mut app = App::new();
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
    for i in 0..characters {
        spawn_character(
            app.world_mut(),
            Vec3::new((i % 40) as f32 * 2.0, 0.0, (i / 40) as f32 * 3.0),
            i as f32,
        );
    }
    app.add_systems(Update, |mut frame: Local<u32>, mut targets: Query<(&mut Transform, &Moving)>| {
        *frame += 1;
        let t = *frame as f32 / 60.0;
        for (mut transform, m) in &mut targets {
            transform.translation = m.origin + motion(t, m.phase)[m.goal];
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
    for _ in 0..20 {
        app.update();
    }
    app.world_mut().resource_mut::<Timing>().measuring = true;
    for _ in 0..frames {
        app.update();
    }
    let mut q = app.world_mut().query::<&IkStatus>();
    let (mut reached, mut total) = (0usize, 0usize);
    for s in q.iter(app.world()) {
        total += 1;
        reached += usize::from(s.reached);
    }
    let timing = app.world().resource::<Timing>();
    let mut ms: Vec<f64> = timing.frames.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let mean = ms.iter().sum::<f64>() / ms.len() as f64;
    (ms[ms.len() / 2], mean, reached as f64 / total as f64)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let frames: usize = std::env::var("FULL_BODY_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    if let Some(pos) = args.iter().position(|a| a == "--child") {
        let characters: usize = args[pos + 1].parse().expect("characters");
        let threads: usize = args[pos + 2].parse().expect("threads");
        let (median, mean, rate) = run_ecs(characters, threads, frames);
        println!("RESULT {median} {mean} {rate}");
        return;
    }
    let (skeleton, problem) = solver_table();

    let exe = std::env::current_exe().expect("current exe");
    println!(
        "\nFull body through the plugin (5 chains per character, IkRootMotion); available parallelism: {}",
        available_parallelism()
    );
    println!("\n| characters | threads | median ms/frame | mean ms/frame | chains reached |");
    println!("|---:|---:|---:|---:|---:|");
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
            println!("| {characters} | {threads} | {:.2} | {:.2} | {:.1}% |", v[0], v[1], v[2] * 100.0);
            medians.push(v[0]);
        }
        println!("|  | 1 → 2 speed-up | {:.2}× |  |  |", medians[0] / medians[1]);
    }
    println!();

    let mut c = Criterion::default().configure_from_args();
    let mut group = c.benchmark_group("full_body");
    group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let mut s = skeleton;
    let mut p = problem;
    let mut f = 0u32;
    group.bench_function("warm solve, 5 goals", |b| {
        b.iter(|| {
            f += 1;
            let [l, r, look] = motion(f as f32 / 60.0, 0.0);
            p.goals[2].position = l;
            p.goals[3].position = r;
            p.goals[4].position = look;
            black_box(solver.solve(&mut s, &p, &settings).ok())
        });
    });
    group.finish();
    c.final_summary();
}
