//! The headless ECS benchmark harness shared by `benches/ecs.rs` and `benches/full_body.rs`:
//! an app with a fixed compute pool, timing of the IK systems alone, and one child process per
//! configuration (Bevy's task pools are set once per process).

use std::process::Command;
use std::time::{Duration, Instant};

use bevy::app::TaskPoolThreadAssignmentPolicy;
use bevy::prelude::*;
use bevy::tasks::available_parallelism;
use bevy_jacobian_ik::prelude::*;

/// Frames run before measuring: the first ones solve from the rest pose.
const WARM_UP_FRAMES: usize = 20;

#[derive(Resource, Default)]
struct Timing {
    start: Option<Instant>,
    frames: Vec<Duration>,
    measuring: bool,
}

/// A headless app whose IK runs on `threads` compute threads (1: `IkPlugin { parallel: false }`,
/// on the calling thread only), timing the IK systems from just before `IkSystems::Prepare` to
/// just after `IkSystems::Writeback`.
pub fn app(threads: usize) -> App {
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
            .after(IkSystems::Writeback)
            // (Before propagation, which also follows the IK: its time is not the IK's.)
            .before(TransformSystems::Propagate),
        ),
    );
    app
}

/// Runs the warm-up frames, then `frames` measured ones. Returns the median and mean ms per
/// frame of the IK systems and the share of chains that report `reached` at the end.
pub fn measure(app: &mut App, frames: usize) -> (f64, f64, f64) {
    for _ in 0..WARM_UP_FRAMES {
        app.update();
    }
    app.world_mut().resource_mut::<Timing>().measuring = true;
    for _ in 0..frames {
        app.update();
    }
    let mut q = app.world_mut().query::<&IkStatus>();
    let (mut reached, mut total) = (0usize, 0usize);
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

/// In a child process (`--child CHARACTERS THREADS`): runs `run` once, prints its result and
/// returns `true`. Otherwise returns `false`.
pub fn child(frames: usize, run: impl Fn(usize, usize, usize) -> (f64, f64, f64)) -> bool {
    let args: Vec<String> = std::env::args().collect();
    let Some(pos) = args.iter().position(|a| a == "--child") else { return false };
    let characters: usize = args[pos + 1].parse().expect("characters");
    let threads: usize = args[pos + 2].parse().expect("threads");
    let (median, mean, rate) = run(characters, threads, frames);
    println!("RESULT {median} {mean} {rate}");
    true
}

/// Prints the Markdown table for 100 and 1,000 characters on 1 and 2 threads, each
/// configuration measured in a child process of this executable.
pub fn table(chains_per_character: usize) {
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
                characters * chains_per_character,
                v[0],
                v[1],
                v[2] * 100.0
            );
            medians.push(v[0]);
        }
        println!("|  |  | 1 → 2 speed-up | {:.2}× |  |  |", medians[0] / medians[1]);
    }
}
