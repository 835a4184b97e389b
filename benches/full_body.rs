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

#[path = "support/ecs_harness.rs"]
mod ecs_harness;
#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;

use std::hint::black_box;
use std::time::{Duration, Instant};

use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy_jacobian_ik::prelude::*;
use bevy_jacobian_ik::solver::{BodyProblem, BodySettings, BodySolver, Goal, Priority, Skeleton};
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
    (humanoid_glb::solver_skeleton(), move |name: &str| humanoid_glb::index(&specs, name))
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
        p.goals.push(Goal::pin(skeleton, index(foot)).expect("a joint").with_priority(Priority::Primary));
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
            e.insert(ik.bone());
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
    let mut app = ecs_harness::app(threads);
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
    ecs_harness::measure(&mut app, frames)
}

fn main() {
    let frames: usize = std::env::var("FULL_BODY_FRAMES").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    if ecs_harness::child(frames, run_ecs) {
        return;
    }
    let (skeleton, problem) = solver_table();
    println!("\nFull body through the plugin (5 chains per character, IkRootMotion)");
    ecs_harness::table(5);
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
