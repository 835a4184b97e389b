//! Solver benchmark: our methods against the `k` crate's `JacobianIkSolver` on the same chains
//! and the same 10,000 reachable cold-start targets.
//!
//! `cargo bench --bench solver` first prints a table (solve rate at 1e-3·reach, median and p95
//! iterations, median µs per solve, ns per iteration, and the ratio to a measured arithmetic
//! floor), then runs criterion on each chain and solver. Each row is the least-total-time pass of
//! `BENCH_PASSES` (5) over the targets, the passes of all contenders and the floor taken round
//! robin, and the floor the least of its measurements. On the 7-DOF arm a last row is a
//! reference, not a solver: the same iteration written out by hand for that arm alone
//! ([`UnrolledArm::solve`]), which shows how close to the floor one solve at a time can come.
//! `BENCH_TARGETS=N` uses fewer targets; `BENCH_SKIP_K=1` leaves `k` out; `BENCH_CHAIN=text`
//! keeps only the chains whose name contains `text` (`7-DOF`, `10 joints`, `30 joints`), and
//! `BENCH_SOLVER=name` only the table's row of that solver (`ours DLS`, for a profile of it).
//! With the 7-DOF arm, a line after the table times the 3×3 eigen-decomposition (SDLS's, and the
//! pseudo-inverse's near singular poses) on that arm's matrices, closed form against Jacobi.

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use bevy_jacobian_ik::solver::linalg::Sym3;
use bevy_jacobian_ik::solver::{Chain, Dof, Joint, Method, SolveSettings, Solver, fast_sin_cos4};
use criterion::Criterion;
use glam::{Affine3A, DVec3, Mat3A, Vec3, Vec3A, Vec4};
use k::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use k::{InverseKinematicsSolver, JointType, NodeBuilder, SerialChain};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

const SEED: u64 = 0x1c_2026;

/// A benchmark chain: ours, and the same kinematics as a `k` serial chain.
struct Bench {
    name: &'static str,
    chain: Chain,
    targets: Vec<Vec3>,
}

/// The 7-DOF arm: shoulder 3, elbow 1, wrist 3; the effector at the hand's tip.
fn arm7() -> Chain {
    Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
        .with_joint(Joint::new(Vec3::X * 0.30, Dof::Y))
        .with_joint(Joint::new(Vec3::X * 0.25, Dof::XYZ))
        .with_effector(Vec3::X * 0.08)
}

/// `n` ball joints, 0.1 apart along a wiggly, mostly upward line.
fn snake(n: usize, rng: &mut StdRng) -> Chain {
    let mut chain = Chain::new(Affine3A::IDENTITY);
    for i in 0..n {
        let dir = Vec3::new(rng.random_range(-1.0..1.0), 2.0, rng.random_range(-1.0..1.0)).normalize();
        let t = if i == 0 { Vec3::ZERO } else { dir * 0.1 };
        chain = chain.with_joint(Joint::new(t, Dof::XYZ));
    }
    chain.with_effector(Vec3::Y * 0.1)
}

fn random_targets(chain: &Chain, n: usize, rng: &mut StdRng) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            let mut posed = chain.clone();
            for link in &mut posed.links {
                for axis in 0..3 {
                    if link.joint.dof.has(axis) {
                        link.joint.angles[axis] = rng.random_range(-1.0..1.0);
                    }
                }
            }
            posed.effector_position()
        })
        .collect()
}

/// The same chain for `k`: a ball joint becomes three revolute joints X, Y, Z (glam's intrinsic
/// XYZ order), the effector a fixed joint.
fn k_chain(chain: &Chain) -> SerialChain<f32> {
    let v = |v: Vec3| Vector3::new(v.x, v.y, v.z);
    let mut nodes = Vec::new();
    for (i, link) in chain.links.iter().enumerate() {
        let mut first = true;
        for axis in 0..3 {
            if !link.joint.dof.has(axis) {
                continue;
            }
            let unit = [Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()][axis];
            let t = if first { link.joint.translation } else { Vec3::ZERO };
            first = false;
            nodes.push(
                NodeBuilder::new()
                    .name(&format!("j{i}_{axis}"))
                    .translation(Translation3::from(v(t)))
                    .joint_type(JointType::Rotational { axis: unit })
                    .into_node(),
            );
        }
    }
    nodes.push(
        NodeBuilder::new()
            .name("effector")
            .translation(Translation3::from(v(chain.effector)))
            .joint_type(JointType::Fixed)
            .into_node(),
    );
    for pair in nodes.windows(2) {
        pair[1].set_parent(&pair[0]);
    }
    let end = nodes.last().expect("at least the effector");
    SerialChain::from_end(end)
}

fn k_target(p: Vec3) -> Isometry3<f32> {
    Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), UnitQuaternion::identity())
}

fn k_position_only() -> k::Constraints {
    k::Constraints { rotation_x: false, rotation_y: false, rotation_z: false, ..Default::default() }
}

/// The solvers compared.
#[derive(Clone, Copy)]
enum Contender {
    /// Ours, one solve at a time: the name, the method and the rest-pose pull.
    Ours(&'static str, Method, f32),
    /// Damped least squares through `Solver::solve_batch`: four solves in SIMD lanes.
    OursBatch,
    KDefault,
    KTuned,
    /// The 7-DOF arm's damped least-squares iteration written out by hand for that one arm: a
    /// reference for how fast one solve at a time can go (see [`UnrolledArm::solve`]).
    UnrolledArm,
}

impl Contender {
    fn name(self) -> &'static str {
        match self {
            Self::Ours(name, ..) => name,
            Self::OursBatch => "ours DLS, 4 lanes (`solve_batch`)",
            Self::KDefault => "k (defaults)",
            Self::KTuned => "k (tuned: ×1.0, 100 tries)",
            Self::UnrolledArm => "reference: hand-unrolled DLS loop for this arm",
        }
    }
}

const CONTENDERS: [Contender; 9] = [
    Contender::Ours("ours DLS", Method::damped_least_squares(), 0.0),
    // With the example's rest-pose pull: a reached solve goes on until the pull settles.
    Contender::Ours("ours DLS, rest pull 0.05", Method::damped_least_squares(), 0.05),
    Contender::OursBatch,
    Contender::Ours("ours SDLS", Method::selectively_damped(), 0.0),
    // The paper's γ_max, against the default π.
    Contender::Ours(
        "ours SDLS, `gamma_max` π/4",
        Method::SelectivelyDamped { gamma_max: core::f32::consts::FRAC_PI_4 },
        0.0,
    ),
    Contender::Ours("ours pseudo-inverse", Method::pseudo_inverse(), 0.0),
    Contender::KDefault,
    Contender::KTuned,
    Contender::UnrolledArm,
];

fn k_solver(contender: Contender, reach: f32) -> k::JacobianIkSolver<f32> {
    match contender {
        Contender::KTuned => k::JacobianIkSolver::new(1e-3 * reach, 1.0, 1.0, 100),
        _ => k::JacobianIkSolver::default(),
    }
}

struct Row {
    rate: f64,
    median_iterations: Option<u32>,
    p95_iterations: Option<u32>,
    median_us: f64,
    ns_per_iteration: f64,
    /// Total time of the timed solves, seconds.
    total_s: f64,
}

fn percentile<T: Copy + Ord>(v: &mut [T], p: usize) -> T {
    v.sort_unstable();
    v[(v.len() - 1) * p / 100]
}

fn median_f64(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs every target once, timing each solve.
fn measure(bench: &Bench, contender: Contender) -> Row {
    let reach = bench.chain.reach();
    let tolerance = 1e-3 * reach;
    let mut times = Vec::with_capacity(bench.targets.len());
    let mut iterations = Vec::with_capacity(bench.targets.len());
    let mut reached = 0usize;
    let mut total_iterations = 0u64;
    let total_time;
    match contender {
        Contender::Ours(_, method, rest_weight) => {
            let settings = SolveSettings::default().with_method(method).with_rest_weight(rest_weight);
            let mut solver = Solver::new();
            let mut chain = bench.chain.clone();
            // Each solve timed on its own, for the median.
            for &target in &bench.targets {
                chain.clone_from(&bench.chain);
                let start = Instant::now();
                let report = solver.solve(&mut chain, target, &settings).expect("valid chain");
                times.push(start.elapsed().as_secs_f64());
                total_iterations += u64::from(report.iterations);
                iterations.push(report.iterations);
                if chain.effector_position().distance(target) <= tolerance {
                    reached += 1;
                }
            }
            // The total again without a pair of clock reads per solve (as the batch row is timed):
            // the chains copied first, all solves timed at once.
            let mut chains = vec![bench.chain.clone(); bench.targets.len()];
            let start = Instant::now();
            for (chain, &target) in chains.iter_mut().zip(&bench.targets) {
                black_box(solver.solve(chain, target, &settings).ok());
            }
            total_time = start.elapsed().as_secs_f64();
        }
        Contender::OursBatch => {
            // All targets in one batch (the chains are copied outside the timing). A batch has
            // no time per solve: the "median" column shows the mean.
            let settings = SolveSettings::default();
            let mut solver = Solver::new();
            let mut chains = vec![bench.chain.clone(); bench.targets.len()];
            let mut reports = Vec::with_capacity(chains.len());
            let start = Instant::now();
            solver.solve_batch(chains.iter_mut().zip(bench.targets.iter().copied()), &settings, &mut reports);
            total_time = start.elapsed().as_secs_f64();
            times.push(total_time / bench.targets.len() as f64);
            for ((report, chain), &target) in reports.iter().zip(&chains).zip(&bench.targets) {
                let report = report.as_ref().expect("valid chain");
                total_iterations += u64::from(report.iterations);
                iterations.push(report.iterations);
                if chain.effector_position().distance(target) <= tolerance {
                    reached += 1;
                }
            }
        }
        Contender::UnrolledArm => {
            let arm = UnrolledArm::new(&bench.chain).expect("the 7-DOF arm");
            for &target in &bench.targets {
                let start = Instant::now();
                let (its, effector) = black_box(arm.solve(black_box(target)));
                times.push(start.elapsed().as_secs_f64());
                total_iterations += u64::from(its);
                iterations.push(its);
                if effector.distance(target) <= tolerance {
                    reached += 1;
                }
            }
            let start = Instant::now();
            for &target in &bench.targets {
                black_box(arm.solve(black_box(target)));
            }
            total_time = start.elapsed().as_secs_f64();
        }
        Contender::KDefault | Contender::KTuned => {
            let arm = k_chain(&bench.chain);
            let zeros = vec![0.0; arm.dof()];
            let solver = k_solver(contender, reach);
            let constraints = k_position_only();
            for &target in &bench.targets {
                arm.set_joint_positions_clamped(&zeros);
                let goal = k_target(target);
                let start = Instant::now();
                let _ = black_box(solver.solve_with_constraints(&arm, &goal, &constraints));
                times.push(start.elapsed().as_secs_f64());
                let end = arm.end_transform().translation.vector;
                if Vec3::new(end.x, end.y, end.z).distance(target) <= tolerance {
                    reached += 1;
                }
            }
            // Iterations: counted through the null-space hook, which k calls once per iteration
            // (a zero subtask leaves the step unchanged); not part of the timing above.
            let calls = Arc::new(AtomicUsize::new(0));
            let mut counting = k_solver(contender, reach);
            let counter = Arc::clone(&calls);
            counting.set_nullspace_function(Box::new(move |q: &[f32]| {
                counter.fetch_add(1, Ordering::Relaxed);
                vec![0.0; q.len()]
            }));
            for &target in &bench.targets {
                arm.set_joint_positions_clamped(&zeros);
                let before = calls.load(Ordering::Relaxed);
                let _ = counting.solve_with_constraints(&arm, &k_target(target), &constraints);
                iterations.push((calls.load(Ordering::Relaxed) - before) as u32);
            }
            // Time per iteration: a run that can never converge does exactly num_max_try.
            let fixed = k::JacobianIkSolver::new(0.0, 0.0, 0.1, 50);
            let n = bench.targets.len().min(200);
            let start = Instant::now();
            for &target in &bench.targets[..n] {
                arm.set_joint_positions_clamped(&zeros);
                let _ = black_box(fixed.solve_with_constraints(&arm, &k_target(target), &constraints));
            }
            total_time = start.elapsed().as_secs_f64();
            total_iterations = n as u64 * 50;
        }
    }
    let n = bench.targets.len();
    Row {
        rate: reached as f64 / n as f64,
        median_iterations: Some(percentile(&mut iterations.clone(), 50)),
        p95_iterations: Some(percentile(&mut iterations, 95)),
        total_s: if matches!(contender, Contender::Ours(..) | Contender::OursBatch | Contender::UnrolledArm) {
            total_time
        } else {
            times.iter().sum()
        },
        median_us: median_f64(&mut times) * 1e6,
        ns_per_iteration: total_time * 1e9 / total_iterations.max(1) as f64,
    }
}

/// The 3-1-3 arm of [`arm7`] (identity base, ball joints in the XYZ order, an elbow about Y, no
/// limits), for the hand-unrolled reference.
struct UnrolledArm {
    elbow: Vec3A,
    wrist: Vec3A,
    effector: Vec3A,
    reach: f32,
}

impl UnrolledArm {
    /// The arm's lengths, or `None` for any other chain.
    fn new(chain: &Chain) -> Option<Self> {
        let dofs: Vec<Dof> = chain.links.iter().map(|l| l.joint.dof).collect();
        let plain = chain.base == Affine3A::IDENTITY
            && chain.links.iter().all(|l| {
                let j = &l.joint;
                j.rest == glam::Quat::IDENTITY
                    && j.frame == glam::Quat::IDENTITY
                    && j.scale == Vec3::ONE
                    && j.euler == glam::EulerRot::XYZ
                    && j.min == Vec3::NEG_INFINITY
                    && j.max == Vec3::INFINITY
                    && j.stiffness == Vec3::ONE
            });
        (plain && dofs == [Dof::XYZ, Dof::Y, Dof::XYZ] && chain.links[0].joint.translation == Vec3::ZERO)
            .then(|| Self {
                elbow: chain.links[1].joint.translation.into(),
                wrist: chain.links[2].joint.translation.into(),
                effector: chain.effector.into(),
                reach: chain.reach(),
            })
    }

    /// One cold solve: returns the iterations and the effector's final position.
    ///
    /// The iteration of [`Solver::solve`]'s damped least squares with the same arithmetic (the
    /// same sines and cosines, frames by column rotations, columns `â × (p − pivot)`, `J·Jᵀ`,
    /// the damped 3×3 solve by the adjugate, the clamped update), written out for this one arm
    /// with every value in registers and none of the solver's generality: a fixed damping
    /// (0.05·reach), no trust region, no step caps, no limit test, no stall detection, no
    /// restarts, no validation. Its time per iteration is what one solve at a time costs when
    /// it does nothing but the iteration.
    #[inline(never)]
    fn solve(&self, target: Vec3) -> (u32, Vec3) {
        /// The two columns `(u, v)` of a frame turned by an angle about the third (`sin`, `cos`).
        #[inline(always)]
        fn turn(u: Vec3A, v: Vec3A, s: f32, c: f32) -> (Vec3A, Vec3A) {
            (u * c + v * s, v * c - u * s)
        }
        /// A ball joint in the XYZ order: `m` turned about X, Y then Z as the solver's forward
        /// pass does it; returns the three Euler axes.
        #[inline(always)]
        fn ball(m: &mut Mat3A, s: Vec4, c: Vec4) -> [Vec3A; 3] {
            let x = m.x_axis;
            (m.y_axis, m.z_axis) = turn(m.y_axis, m.z_axis, s.x, c.x);
            let y = m.y_axis;
            (m.z_axis, m.x_axis) = turn(m.z_axis, m.x_axis, s.y, c.y);
            let z = m.z_axis;
            (m.x_axis, m.y_axis) = turn(m.x_axis, m.y_axis, s.z, c.z);
            [x, y, z]
        }
        let target = Vec3A::from(target);
        let epsilon = 1e-3 * self.reach;
        let damping = (0.05 * self.reach) * (0.05 * self.reach);
        let (low, high) = (Vec4::NEG_INFINITY, Vec4::INFINITY);
        // Angles 0-3 (shoulder x, y, z, elbow) and 4-6 (wrist x, y, z).
        let (mut a, mut b) = (Vec4::ZERO, Vec4::ZERO);
        let mut iterations = 0;
        loop {
            let ((sa, ca), (sb, cb)) = (fast_sin_cos4(a), fast_sin_cos4(b));
            let mut m = Mat3A::IDENTITY;
            let [x0, x1, x2] = ball(&mut m, sa, ca);
            let elbow = m * self.elbow;
            let x3 = m.y_axis;
            (m.z_axis, m.x_axis) = turn(m.z_axis, m.x_axis, sa.w, ca.w);
            let wrist = elbow + m * self.wrist;
            let [x4, x5, x6] = ball(&mut m, sb, cb);
            let p = wrist + m * self.effector;
            let e = target - p;
            if e.length() <= epsilon || iterations == SolveSettings::DEFAULT_MAX_ITERATIONS {
                return (iterations, p.into());
            }
            let (d0, d1, d2) = (p, p - elbow, p - wrist);
            let cols = [
                x0.cross(d0),
                x1.cross(d0),
                x2.cross(d0),
                x3.cross(d1),
                x4.cross(d2),
                x5.cross(d2),
                x6.cross(d2),
            ];
            let (mut diag, mut off) = (Vec3A::ZERO, Vec3A::ZERO);
            for c in cols {
                diag += c * c;
                off += c * Vec3A::new(c.y, c.z, c.x);
            }
            let ax = Vec3A::new(diag.x + damping, off.x, off.z);
            let ay = Vec3A::new(off.x, diag.y + damping, off.y);
            let az = Vec3A::new(off.z, off.y, diag.z + damping);
            let (r0, r1, r2) = (ay.cross(az), az.cross(ax), ax.cross(ay));
            let y = Vec3A::new(r0.dot(e), r1.dot(e), r2.dot(e)) / ax.dot(r0);
            let d = cols.map(|c| c.dot(y));
            a = (a + Vec4::new(d[0], d[1], d[2], d[3])).clamp(low, high);
            b = (b + Vec4::new(d[4], d[5], d[6], 0.0)).clamp(low, high);
            iterations += 1;
        }
    }
}

/// The arithmetic floor of one iteration: per free angle, the column `L·(a × d)` (24 flops),
/// the gradient `c·e` for the limit test (5), the 3×3 accumulation `A += c·cᵀ` (12), the step
/// `c·y` (5) and the update with clamping (~4): about 50-56 flops per DOF, on the same data
/// layout, with nothing else (no Euler angles, no trigonometry, no forward kinematics).
fn floor_ns_per_iteration(dofs: usize) -> f64 {
    let axes: Vec<Vec3A> = (0..dofs).map(|i| Vec3A::new(1.0, i as f32 * 0.01, 0.5).normalize()).collect();
    let ds: Vec<Vec3A> = (0..dofs).map(|i| Vec3A::new(0.3, 1.0, i as f32 * 0.02)).collect();
    let frames: Vec<Mat3A> = (0..dofs).map(|i| Mat3A::from_rotation_y(i as f32 * 0.1)).collect();
    let mut cols = vec![Vec3A::ZERO; dofs];
    let mut theta = vec![0.0f32; dofs];
    let e = black_box(Vec3A::new(0.1, 0.2, 0.3));
    let y = black_box(Vec3A::new(0.01, -0.02, 0.03));
    let reps = 200_000 / dofs.max(1);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        for _ in 0..reps {
            let mut a = [0.0f32; 6];
            let mut g = 0.0;
            for i in 0..dofs {
                let c = frames[i] * axes[i].cross(ds[i]);
                cols[i] = c;
                g += c.dot(e);
                a[0] += c.x * c.x;
                a[1] += c.x * c.y;
                a[2] += c.x * c.z;
                a[3] += c.y * c.y;
                a[4] += c.y * c.z;
                a[5] += c.z * c.z;
            }
            black_box((a, g));
            for (t, c) in theta.iter_mut().zip(&cols) {
                *t = (*t + 0.5 * c.dot(y)).clamp(-3.0, 3.0);
            }
            black_box(&mut theta);
        }
        best = best.min(start.elapsed().as_secs_f64() * 1e9 / reps as f64);
    }
    best
}

fn benches() -> Vec<Bench> {
    let n: usize = std::env::var("BENCH_TARGETS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let only = std::env::var("BENCH_CHAIN").ok();
    let mut rng = StdRng::seed_from_u64(SEED);
    let mut out = Vec::new();
    for (name, chain) in [
        ("7-DOF arm (3-1-3)", arm7()),
        ("10 joints × 3 DOF", snake(10, &mut rng)),
        ("30 joints × 3 DOF", snake(30, &mut rng)),
    ] {
        let targets = random_targets(&chain, n, &mut rng);
        // (The targets of every chain are drawn, so a chain left out changes no other's.)
        if only.as_deref().is_none_or(|only| name.contains(only)) {
            out.push(Bench { name, chain, targets });
        }
    }
    out
}

/// Checks that the `k` chain has the same kinematics as ours.
fn check_same_kinematics(bench: &Bench) {
    let arm = k_chain(&bench.chain);
    let mut posed = bench.chain.clone();
    let mut q = Vec::new();
    for (i, link) in posed.links.iter_mut().enumerate() {
        for axis in 0..3 {
            if link.joint.dof.has(axis) {
                let a = 0.3 * (i as f32 + axis as f32).sin();
                link.joint.angles[axis] = a;
                q.push(a);
            }
        }
    }
    arm.set_joint_positions(&q).expect("within k's (absent) limits");
    let end = arm.end_transform().translation.vector;
    let ours = posed.effector_position();
    assert!(
        Vec3::new(end.x, end.y, end.z).distance(ours) < 1e-4,
        "{}: k chain differs from ours ({end:?} vs {ours:?})",
        bench.name
    );
}

fn print_table(benches: &[Bench]) {
    println!(
        "\n| chain | solver | solve rate | median it. | p95 it. | median µs/solve | ns/iteration | × floor |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    for bench in benches {
        check_same_kinematics(bench);
        // `BENCH_PASSES` rounds (5 by default), each measuring the floor and then one pass of
        // every contender, round robin; each keeps its least total time. A noisy stretch of this
        // shared machine then falls on all of them alike instead of on whichever was running.
        let passes: usize = std::env::var("BENCH_PASSES").ok().and_then(|s| s.parse().ok()).unwrap_or(5);
        let dofs = bench.chain.dof_count();
        let skip_k = std::env::var_os("BENCH_SKIP_K").is_some();
        let solver = std::env::var("BENCH_SOLVER").ok();
        let contenders: Vec<Contender> = CONTENDERS
            .into_iter()
            .filter(|c| !skip_k || !matches!(c, Contender::KDefault | Contender::KTuned))
            .filter(|c| !matches!(c, Contender::UnrolledArm) || UnrolledArm::new(&bench.chain).is_some())
            .filter(|c| solver.as_deref().is_none_or(|only| c.name() == only))
            .collect();
        let mut floor = f64::INFINITY;
        let mut best: Vec<Option<Row>> = contenders.iter().map(|_| None).collect();
        for _ in 0..passes.max(1) {
            floor = floor.min(floor_ns_per_iteration(dofs));
            for (&contender, best) in contenders.iter().zip(&mut best) {
                let row = measure(bench, contender);
                if best.as_ref().is_none_or(|b| row.total_s < b.total_s) {
                    *best = Some(row);
                }
            }
        }
        let rows: Vec<(Contender, Row)> =
            contenders.into_iter().zip(best).map(|(c, row)| (c, row.expect("at least one pass"))).collect();
        let k_tuned_us = rows
            .iter()
            .find(|(c, _)| matches!(c, Contender::KTuned))
            .map_or(f64::NAN, |(_, row)| row.median_us);
        for (contender, row) in rows {
            let it = |v: Option<u32>| v.map_or("–".to_owned(), |v| v.to_string());
            println!(
                "| {} | {} | {:.1}% | {} | {} | {:.2} | {:.0} | {:.1} |",
                bench.name,
                contender.name(),
                row.rate * 100.0,
                it(row.median_iterations),
                it(row.p95_iterations),
                row.median_us,
                row.ns_per_iteration,
                row.ns_per_iteration / floor
            );
            if matches!(contender, Contender::Ours(..) | Contender::OursBatch) && k_tuned_us.is_finite() {
                println!(
                    "|  | ↳ {:.0}× faster per solve than tuned k |  |  |  |  |  |  |",
                    k_tuned_us / row.median_us
                );
            }
        }
        println!("|  | arithmetic floor ({} DOF) |  |  |  |  | {floor:.0} | 1.0 |", bench.chain.dof_count());
    }
    println!();
}

fn criterion_benches(c: &mut Criterion, benches: &[Bench]) {
    for bench in benches {
        let mut group = c.benchmark_group(format!("solve/{}", bench.name));
        group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
        let reach = bench.chain.reach();
        for contender in CONTENDERS {
            match contender {
                Contender::Ours(name, method, rest_weight) => {
                    let settings = SolveSettings::default().with_method(method).with_rest_weight(rest_weight);
                    let mut solver = Solver::new();
                    let mut chain = bench.chain.clone();
                    let mut i = 0;
                    group.bench_function(name, |b| {
                        b.iter(|| {
                            chain.clone_from(&bench.chain);
                            i = (i + 1) % bench.targets.len();
                            black_box(solver.solve(&mut chain, bench.targets[i], &settings).ok())
                        });
                    });
                }
                Contender::OursBatch if bench.targets.len() > 64 => {
                    // One iteration: a batch of 64 solves.
                    let settings = SolveSettings::default();
                    let mut solver = Solver::new();
                    let mut chains = vec![bench.chain.clone(); 64];
                    let mut reports = Vec::with_capacity(64);
                    let mut i = 0;
                    group.bench_function("ours DLS, 4 lanes, 64 solves", |b| {
                        b.iter(|| {
                            for chain in &mut chains {
                                chain.clone_from(&bench.chain);
                            }
                            i = (i + 64) % (bench.targets.len() - 64);
                            let targets = bench.targets[i..i + 64].iter().copied();
                            solver.solve_batch(chains.iter_mut().zip(targets), &settings, &mut reports);
                            black_box(reports.len())
                        });
                    });
                }
                Contender::OursBatch | Contender::UnrolledArm => {}
                Contender::KDefault | Contender::KTuned => {
                    let arm = k_chain(&bench.chain);
                    let zeros = vec![0.0; arm.dof()];
                    let solver = k_solver(contender, reach);
                    let constraints = k_position_only();
                    let mut i = 0;
                    group.bench_function(contender.name(), |b| {
                        b.iter(|| {
                            arm.set_joint_positions_clamped(&zeros);
                            i = (i + 1) % bench.targets.len();
                            black_box(
                                solver
                                    .solve_with_constraints(&arm, &k_target(bench.targets[i]), &constraints)
                                    .ok(),
                            )
                        });
                    });
                }
            }
        }
        group.finish();
    }
}

/// The matrices `A = J·Jᵀ` of the 7-DOF arm at `n` random poses, each with the eigenvectors of
/// `A` at a pose 0.1 rad away on every angle: a stand-in for the previous step's, which the
/// solver started Jacobi from before it took the closed form (its early steps are larger, its
/// late ones smaller).
fn arm_matrices(n: usize) -> Vec<(Sym3, [DVec3; 3])> {
    let mut rng = StdRng::seed_from_u64(SEED ^ 0xe16e);
    let matrix = |chain: &Chain| {
        let mut a = Sym3::ZERO;
        for c in chain.jacobian() {
            a.add_outer(c.to_array(), 1.0);
        }
        a
    };
    (0..n)
        .map(|_| {
            let mut chain = arm7();
            let angles: Vec<Vec3> = chain
                .angles()
                .map(|_| Vec3::from_array([(); 3].map(|()| rng.random_range(-1.5..1.5))))
                .collect();
            chain.set_angles(&angles);
            let a = matrix(&chain);
            chain.set_angles(&angles.iter().map(|a| *a + 0.1).collect::<Vec<_>>());
            (a, matrix(&chain).eigen().1)
        })
        .collect()
}

/// ns per 3×3 eigen-decomposition on the arm's matrices: Jacobi from the nearby pose's
/// eigenvectors and the closed form the solver uses, the least of five passes each, taken in
/// turn.
fn print_eigen_timings() {
    let matrices = arm_matrices(1000);
    let pass = |closed: bool| {
        let start = Instant::now();
        for _ in 0..20 {
            for &(a, guess) in &matrices {
                let a = black_box(a);
                black_box(if closed { a.eigen_closed_form() } else { a.eigen_near(guess) });
            }
        }
        start.elapsed().as_secs_f64() * 1e9 / (20 * matrices.len()) as f64
    };
    let (mut jacobi, mut closed) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..5 {
        jacobi = jacobi.min(pass(false));
        closed = closed.min(pass(true));
    }
    println!(
        "\n3×3 eigen-decomposition of the 7-DOF arm's A (1,000 poses): Jacobi from the eigenvectors \
         0.1 rad away {jacobi:.0} ns, closed form {closed:.0} ns ({:.1}× faster)",
        jacobi / closed
    );
}

fn main() {
    let benches = benches();
    print_table(&benches);
    if benches.iter().any(|b| b.name.contains("7-DOF")) {
        print_eigen_timings();
    }
    let mut c = Criterion::default().configure_from_args();
    criterion_benches(&mut c, &benches);
    let mut group = c.benchmark_group("eigen (7-DOF arm's A)");
    let matrices = arm_matrices(1000);
    let mut i = 0;
    group.bench_function("Jacobi from a nearby pose's eigenvectors", |b| {
        b.iter(|| {
            i = (i + 1) % matrices.len();
            black_box(black_box(matrices[i].0).eigen_near(matrices[i].1))
        });
    });
    group.bench_function("closed form", |b| {
        b.iter(|| {
            i = (i + 1) % matrices.len();
            black_box(black_box(matrices[i].0).eigen_closed_form())
        });
    });
    group.finish();
    c.final_summary();
}
