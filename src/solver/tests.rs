//! Solver tests: Jacobian against finite differences, property tests over random chains, bad
//! input, pinned chains, scale invariance and the step/epsilon study.

use glam::{Affine3A, DAffine3, DQuat, DVec3, EulerRot, Quat, Vec3};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::{Config, TestRunner};

use super::*;

use super::joint::ALL_EULER_ORDERS as ORDERS;

/// A random chain and a pose within its limits.
#[derive(Clone, Debug)]
struct Case {
    chain: Chain,
    /// Angles within limits, one per link; their FK is a reachable target.
    pose: Vec<Vec3>,
}

impl Case {
    fn target(&self) -> Vec3 {
        let mut c = self.chain.clone();
        c.set_angles(&self.pose);
        c.effector_position()
    }
}

fn finite_or(v: f32, fallback: f32) -> f32 {
    if v.is_finite() { v } else { fallback }
}

/// One random joint and a random in-limit angle triple for it.
fn joint_strategy(unlimited_ball: bool) -> impl Strategy<Value = (Joint, Vec3)> {
    (
        prop::array::uniform3(-1.0f32..1.0),
        0.2f32..1.0,
        prop::array::uniform3(-3.1f32..3.1),
        0usize..24,
        0u8..8,
        prop::array::uniform3(0.05f32..3.0),
        prop::array::uniform3(0.05f32..3.0),
        prop::array::uniform3(0.0f32..1.0),
        0u8..4,
    )
        .prop_map(move |(dir, len, rest, order, dof, lo, hi, u, kind)| {
            let dir = Vec3::from(dir).try_normalize().unwrap_or(Vec3::Y);
            let mut joint = Joint::new(dir * len, Dof::from_bits(dof))
                .with_rest(Quat::from_euler(EulerRot::XYZ, rest[0], rest[1], rest[2]))
                .with_euler(ORDERS[order]);
            if unlimited_ball {
                joint.dof = Dof::XYZ;
            } else if kind > 0 {
                // Three in four joints have limits around the rest pose.
                joint.min = -Vec3::from(lo);
                joint.max = Vec3::from(hi);
            }
            let u = Vec3::from(u);
            let lo = Vec3::new(
                finite_or(joint.min.x, -3.1),
                finite_or(joint.min.y, -3.1),
                finite_or(joint.min.z, -3.1),
            );
            let hi = Vec3::new(
                finite_or(joint.max.x, 3.1),
                finite_or(joint.max.y, 3.1),
                finite_or(joint.max.z, 3.1),
            );
            let mut pose = lo + (hi - lo) * u;
            for axis in 0..3 {
                if !joint.dof.has(axis) {
                    pose[axis] = 0.0;
                }
            }
            (joint, pose)
        })
}

fn case_strategy(
    joints: core::ops::RangeInclusive<usize>,
    unlimited_ball: bool,
) -> impl Strategy<Value = Case> {
    prop::collection::vec(joint_strategy(unlimited_ball), joints).prop_map(|mut joints| {
        // The end bone's own angles cannot move its origin: some other joint must be free.
        let last = joints.len() - 1;
        if joints[..last].iter().all(|(j, _)| j.dof.is_none()) {
            joints[0].0.dof = Dof::XYZ;
        }
        // The first joint sits at the base: its translation does not change the reach.
        let mut chain = Chain::new(Affine3A::IDENTITY);
        let mut pose = Vec::new();
        for (joint, angles) in joints {
            chain.push(joint, LinkDirection::Forward);
            pose.push(angles);
        }
        Case { chain, pose }
    })
}

fn sample<S: Strategy>(strategy: &S, runner: &mut TestRunner) -> S::Value {
    strategy.new_tree(runner).expect("strategy generates values").current()
}

fn within_limits(chain: &Chain) -> bool {
    chain.links.iter().all(|l| {
        let j = &l.joint;
        (0..3).all(|a| !j.dof.has(a) || (j.angles[a] >= j.min[a] && j.angles[a] <= j.max[a]))
    })
}

fn all_finite(chain: &Chain) -> bool {
    chain.links.iter().all(|l| l.joint.angles.is_finite())
}

// ---------------------------------------------------------------------------------------------
// Jacobian

/// Forward kinematics in f64, written independently of the solver (`DAffine3` products).
fn fk_f64(chain: &Chain, angles: &[[f64; 3]]) -> DVec3 {
    let b = chain.base;
    let mut frame = DAffine3::from_mat3_translation(
        glam::DMat3::from_cols(
            Vec3::from(b.matrix3.x_axis).as_dvec3(),
            Vec3::from(b.matrix3.y_axis).as_dvec3(),
            Vec3::from(b.matrix3.z_axis).as_dvec3(),
        ),
        Vec3::from(b.translation).as_dvec3(),
    );
    for (link, a) in chain.links.iter().zip(angles) {
        let j = &link.joint;
        let rest = DQuat::from_xyzw(j.rest.x.into(), j.rest.y.into(), j.rest.z.into(), j.rest.w.into());
        let frame_q =
            DQuat::from_xyzw(j.frame.x.into(), j.frame.y.into(), j.frame.z.into(), j.frame.w.into());
        let rot = rest * frame_q * DQuat::from_euler(j.euler, a[0], a[1], a[2]) * frame_q.conjugate();
        let local =
            DAffine3::from_scale_rotation_translation(j.scale.as_dvec3(), rot, j.translation.as_dvec3());
        frame = match link.direction {
            LinkDirection::Forward => frame * local,
            LinkDirection::Reversed => frame * local.inverse(),
        };
    }
    frame.transform_point3(chain.effector.as_dvec3())
}

fn check_jacobian(chain: &Chain) {
    let columns = chain.jacobian();
    let angles: Vec<[f64; 3]> = chain.angles().map(|a| [a.x.into(), a.y.into(), a.z.into()]).collect();
    let reach = f64::from(chain.link_lengths().iter().sum::<f32>());
    let h = 1e-5;
    let mut k = 0;
    for (i, link) in chain.links.iter().enumerate() {
        for axis in 0..3 {
            if !link.joint.dof.has(axis) {
                continue;
            }
            let mut plus = angles.clone();
            let mut minus = angles.clone();
            plus[i][axis] += h;
            minus[i][axis] -= h;
            let fd = (fk_f64(chain, &plus) - fk_f64(chain, &minus)) / (2.0 * h);
            let col = columns[k].as_dvec3();
            let err = (col - fd).length();
            let scale = fd.length().max(0.01 * reach);
            assert!(
                err <= 1e-3 * scale,
                "column of link {i} angle {axis} ({:?}, {:?}): analytic {col:?} vs finite difference {fd:?}",
                link.joint.euler,
                link.direction
            );
            k += 1;
        }
    }
    assert_eq!(k, columns.len(), "one column per free angle");
}

#[test]
fn jacobian_matches_finite_differences_for_all_orders() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=12, false);
    let angle = prop::array::uniform3(-2.0f32..2.0);
    for order in ORDERS {
        for _ in 0..20 {
            let mut case = sample(&strategy, &mut runner);
            for link in &mut case.chain.links {
                link.joint.euler = order;
                link.joint.dof = Dof::XYZ;
                link.joint.angles = Vec3::from(sample(&angle, &mut runner));
            }
            check_jacobian(&case.chain);
        }
    }
}

#[test]
fn jacobian_with_scales_reversed_links_and_offset() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=10, false);
    let scale = prop::array::uniform3(0.3f32..3.0);
    for n in 0..100 {
        let mut case = sample(&strategy, &mut runner);
        case.chain.base = Affine3A::from_scale_rotation_translation(
            Vec3::from(sample(&scale, &mut runner)),
            Quat::from_rotation_y(0.7),
            Vec3::new(1.0, 2.0, 3.0),
        );
        case.chain.effector = Vec3::new(0.1, -0.2, 0.3);
        let reversed = n % 4;
        for (i, link) in case.chain.links.iter_mut().enumerate() {
            link.joint.dof = Dof::XYZ;
            link.joint.angles = Vec3::new(0.3, -0.4, 0.5) * (i as f32 + 1.0).sin();
            link.joint.scale = Vec3::from(sample(&scale, &mut runner));
            if i < reversed {
                link.direction = LinkDirection::Reversed;
            }
        }
        check_jacobian(&case.chain);
    }
}

#[test]
fn jacobian_with_axis_frames_on_both_paths() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=10, false);
    let angle = prop::array::uniform3(-2.0f32..2.0);
    for n in 0..80 {
        let mut case = sample(&strategy, &mut runner);
        for (i, link) in case.chain.links.iter_mut().enumerate() {
            let a = Vec3::from(sample(&angle, &mut runner));
            link.joint.frame = Quat::from_euler(EulerRot::ZXY, a.x, a.y * 0.7, a.z * 1.3);
            link.joint.dof = Dof::XYZ;
            link.joint.angles = Vec3::from(sample(&angle, &mut runner));
            if n % 2 == 1 {
                // Non-uniform scale: the general (affine) path.
                link.joint.scale = Vec3::new(1.0, 1.3, 0.8);
            }
            if n % 3 == 2 && i == 0 {
                link.direction = LinkDirection::Reversed;
            }
        }
        check_jacobian(&case.chain);
    }
}

#[test]
fn axis_frame_keeps_rest_pose_and_turns_about_its_axes() {
    let frame = Quat::from_rotation_arc(Vec3::X, Vec3::new(0.0, 0.6, 0.8));
    let rest = Quat::from_rotation_z(0.4);
    let mut joint = Joint::new(Vec3::ZERO, Dof::X).with_rest(rest).with_frame(frame);
    assert!(joint.rotation().angle_between(rest) < 1e-6, "zero angles must give the rest rotation");
    joint.angles.x = 0.9;
    let expected = rest * Quat::from_axis_angle(Vec3::new(0.0, 0.6, 0.8), 0.9);
    assert!(joint.rotation().angle_between(expected) < 1e-5, "angle x must turn about the frame's X");
    let (a, _, _) = joint.euler_part(joint.rotation()).to_euler(EulerRot::XYZ);
    assert!((a - 0.9).abs() < 1e-5, "euler_part must recover the angle, got {a}");
}

// ---------------------------------------------------------------------------------------------
// Property tests

/// Solve rate over seeded random reachable cases, cold start, default settings.
#[test]
fn reaches_at_least_99_percent_of_reachable_targets() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=30, false);
    let settings = SolveSettings::default();
    let mut solver = Solver::new();
    let cases = 1000;
    let mut reached = 0;
    let mut iterations = Vec::new();
    for _ in 0..cases {
        let case = sample(&strategy, &mut runner);
        let target = case.target();
        let mut chain = case.chain.clone();
        let report = solver.solve(&mut chain, target, &settings).expect("valid chain");
        assert!(within_limits(&chain), "limits exceeded");
        assert!(all_finite(&chain), "non-finite angle");
        let err = (chain.effector_position() - target).length();
        assert!(
            (err - report.error).abs() <= 1e-4 * report.reach,
            "report error {} vs measured {err}",
            report.error
        );
        if !report.reached {
            println!(
                "miss: {} joints, {:?} after {} iterations, error/epsilon {:.1}",
                chain.links.len(),
                report.stop,
                report.iterations,
                report.error / report.epsilon
            );
        }
        if report.reached {
            assert!(err <= 1e-3 * report.reach * 1.001, "reached but error {err} > 1e-3 reach");
            reached += 1;
            iterations.push(report.iterations);
        }
    }
    iterations.sort_unstable();
    let rate = reached as f64 / cases as f64;
    println!(
        "reached {reached}/{cases} ({:.1}%), median iterations {}, p95 {}",
        rate * 100.0,
        iterations[iterations.len() / 2],
        iterations[iterations.len() * 95 / 100]
    );
    assert!(rate >= 0.99, "solve rate {rate} below 99%");
}

/// The random chains of the test above, with rest-pose pulls from light to strong: the pull
/// must not cost the target, and must still bring the poses closer to rest (the mean of
/// `Σθ²` over the reached poses, against the same solves without a pull). Before the pull was
/// weakened outside epsilon while steps made no headway, a pull of 0.2 reached 98.9% and one
/// of 0.5 or 1.0 97.2% (the misses stopped at `max_iterations`, 1 to 14 × epsilon away).
#[test]
fn rest_pulls_keep_99_percent_of_reachable_targets() {
    let strategy = case_strategy(2..=30, false);
    let mut unpulled = None;
    for weight in [0.0, 0.05, 0.2, 0.5, 1.0] {
        let mut runner = TestRunner::deterministic();
        let settings = SolveSettings::default().with_rest_weight(weight);
        let mut solver = Solver::new();
        let cases = 1000;
        let (mut reached, mut iterations, mut norm) = (0, Vec::new(), 0.0f64);
        for _ in 0..cases {
            let case = sample(&strategy, &mut runner);
            let mut chain = case.chain.clone();
            let report = solver.solve(&mut chain, case.target(), &settings).expect("valid chain");
            assert!(within_limits(&chain) && all_finite(&chain), "rest weight {weight}");
            if report.reached {
                reached += 1;
                norm += chain.angles().map(|a| f64::from(a.length_squared())).sum::<f64>();
            }
            iterations.push(report.iterations);
        }
        iterations.sort_unstable();
        let rate = reached as f64 / cases as f64;
        let norm = norm / f64::from(reached);
        println!(
            "rest weight {weight}: reached {reached}/{cases} ({:.1}%), median iterations {}, mean Σθ² {norm:.3}",
            rate * 100.0,
            iterations[cases / 2]
        );
        assert!(rate >= 0.99, "rest weight {weight}: solve rate {rate} below 99%");
        match unpulled {
            None => unpulled = Some(norm),
            Some(unpulled) => assert!(
                norm < 0.85 * unpulled,
                "rest weight {weight}: mean Σθ² {norm} not clearly below {unpulled} without the pull"
            ),
        }
    }
}

#[test]
fn settle_iterations_bounds_the_pull_within_epsilon() {
    // Iterations after the first pose within epsilon are the pull's alone: at most
    // `settle_iterations` of them, and the more of them, the closer to rest the pose ends.
    let strategy = case_strategy(2..=30, false);
    let mut previous = f64::INFINITY;
    for settle in [0, 4, 32, u32::MAX] {
        let mut runner = TestRunner::deterministic();
        let settings = SolveSettings::default()
            .with_rest_weight(0.05)
            .with_settle_iterations(settle)
            .with_recorded_errors(true);
        let mut solver = Solver::new();
        let (mut spent, mut norm, mut reached) = (Vec::new(), 0.0f64, 0);
        for case in 0..300 {
            let sampled = sample(&strategy, &mut runner);
            let mut chain = sampled.chain.clone();
            let report = solver.solve(&mut chain, sampled.target(), &settings).expect("valid chain");
            if !report.reached || report.restarts > 0 {
                continue;
            }
            reached += 1;
            norm += chain.angles().map(|a| f64::from(a.length_squared())).sum::<f64>();
            let first =
                report.errors.iter().position(|&e| e <= report.epsilon).expect("a pose within epsilon");
            let n = report.iterations - first as u32;
            assert!(n <= settle, "settle {settle}, case {case}: {n} iterations within epsilon");
            spent.push(n);
        }
        // The bound is checked on most cases, not on the few a skip leaves (measured: 295).
        assert!(reached >= 280, "settle {settle}: only {reached} of 300 reached without restarts");
        spent.sort_unstable();
        let norm = norm / f64::from(reached);
        println!(
            "settle_iterations {settle}: {reached} reached without restarts, iterations within epsilon median {} max {}, \
             mean Σθ² {norm:.3}",
            spent[spent.len() / 2],
            spent[spent.len() - 1]
        );
        if settle > 0 && settle < u32::MAX {
            // The bound is reached, not only respected.
            assert_eq!(spent[spent.len() - 1], settle, "settle {settle}: the bound never cut a solve short");
        }
        assert!(norm <= previous, "settle {settle}: mean Σθ² {norm} above {previous} with fewer iterations");
        previous = norm;
    }
}

proptest! {
    // A fixed seed: CI runs the same cases every time (and no failure files are written).
    #![proptest_config(Config {
        cases: 256,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1c_2026),
        failure_persistence: None,
        ..Config::default()
    })]

    /// Every solve keeps every angle within limits, never produces a NaN, and never ends worse
    /// than it started, for every method.
    #[test]
    fn solves_stay_within_limits_and_finite(case in case_strategy(2..=30, false), method in 0usize..4, far in 0.0f32..3.0) {
        let method = [Method::damped_least_squares(), Method::selectively_damped(), Method::pseudo_inverse(), Method::Transpose][method];
        let settings = SolveSettings::default().with_method(method);
        // Targets anywhere: reachable, near, or far out.
        let target = case.target() * (1.0 + far);
        let mut chain = case.chain.clone();
        let start = chain.effector_position().distance(target);
        let report = solve(&mut chain, target, &settings).expect("valid chain");
        prop_assert!(within_limits(&chain), "limits exceeded");
        prop_assert!(all_finite(&chain), "non-finite angle");
        prop_assert!(report.error.is_finite(), "non-finite error");
        prop_assert!(report.error <= start * (1.0 + 1e-5) + 1e-6, "ended worse than it started");
    }

    /// Targets beyond reach of an unlimited ball-jointed chain: the chain stretches towards the
    /// target and stops at about (distance − reach): within 5% of the reach (the last few
    /// percent of stretching are slow, near the singular straight pose).
    #[test]
    fn unreachable_targets_end_on_the_target_side(case in case_strategy(2..=12, true), dir in prop::array::uniform3(-1.0f32..1.0), beyond in 1.05f32..3.0) {
        let mut chain = case.chain.clone();
        let reach = chain.reach();
        let root = chain.base.transform_point3(chain.links[0].joint.translation);
        let dir = Vec3::from(dir).try_normalize().unwrap_or(Vec3::X);
        let target = root + dir * reach * beyond;
        let report = solve(&mut chain, target, &SolveSettings::default()).expect("valid chain");
        let p = chain.effector_position();
        prop_assert!(p.is_finite() && all_finite(&chain), "non-finite output");
        prop_assert!(!report.reached, "an unreachable target cannot be reached");
        prop_assert!((p - root).dot(target - root) > 0.0, "effector ended on the far side");
        let bound = target.distance(root) - reach;
        prop_assert!(report.error <= bound + 0.05 * reach, "error {} > (distance - reach) {} + 5% of reach", report.error, bound);
    }
}

// ---------------------------------------------------------------------------------------------
// Bad input

fn arm() -> Chain {
    Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
        .with_joint(Joint::new(Vec3::X, Dof::Z))
        .with_joint(Joint::fixed(Vec3::X))
}

fn expect_error(mut chain: Chain, target: Vec3, expected: SolveError) {
    let before = chain.clone();
    let result = solve(&mut chain, target, &SolveSettings::default());
    assert_eq!(result, Err(expected), "wrong outcome");
    // Debug text, since NaN != NaN.
    assert_eq!(format!("{chain:?}"), format!("{before:?}"), "a failed solve must leave the chain untouched");
    assert!(!expected.to_string().is_empty(), "errors explain themselves");
}

#[test]
fn bad_targets_are_errors() {
    for target in [Vec3::NAN, Vec3::new(f32::INFINITY, 0.0, 0.0), Vec3::new(0.0, f32::NEG_INFINITY, 1.0)] {
        expect_error(arm(), target, SolveError::NonFiniteTarget);
    }
}

#[test]
fn zero_length_bones_are_errors() {
    // The last bone has no length: the elbow sits on the hand.
    let mut chain = arm();
    chain.links[2].joint.translation = Vec3::ZERO;
    expect_error(chain, Vec3::ONE, SolveError::ZeroLengthBone { link: 1 });
    // Every bone has zero length.
    let mut chain = arm();
    chain.links[1].joint.translation = Vec3::ZERO;
    chain.links[2].joint.translation = Vec3::ZERO;
    expect_error(chain, Vec3::ONE, SolveError::ZeroLengthBone { link: 0 });
}

#[test]
fn non_unit_rest_or_frame_rotations_are_errors() {
    // A rest of length 2 is turned to a matrix 4 times too long by the forward pass, but
    // composed as quaternions by `Joint::rotation`: the solve and `effector_position` would
    // measure different poses (a "reached" report 4 units off). Slightly off is fine.
    for (rest, frame) in [
        (Quat::from_xyzw(0.0, 0.0, 0.0, 2.0), Quat::IDENTITY),
        (Quat::IDENTITY, Quat::from_xyzw(0.0, 0.0, 0.1, 1.0)),
    ] {
        let mut chain = arm();
        chain.links[1].joint.rest = rest;
        chain.links[1].joint.frame = frame;
        expect_error(chain, Vec3::new(0.5, 1.0, 0.2), SolveError::NonUnitRotation { link: 1 });
    }
    let mut chain = arm();
    chain.links[1].joint.rest = Quat::from_xyzw(0.0, 0.0, 0.0, 1.0 + 2e-5);
    solve(&mut chain, Vec3::new(0.5, 1.0, 0.2), &SolveSettings::default()).expect("within 1e-4 of unit");
}

#[test]
fn a_free_angle_locked_by_stiffness_is_not_part_of_the_reach() {
    // Link 0's angles are free but locked (infinite stiffness): the chain that can move starts
    // at link 1, 1 long, not 11 (the relative epsilon and damping would be 11 times too loose).
    let mut chain = Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ).with_stiffness(Vec3::INFINITY))
        .with_joint(Joint::new(Vec3::X * 10.0, Dof::Z))
        .with_joint(Joint::fixed(Vec3::X));
    let report = solve(&mut chain, Vec3::new(10.6, 0.8, 0.0), &SolveSettings::default()).expect("valid");
    assert_eq!(report.reach, 1.0, "{report:?}");
    assert!((chain.reach() - 1.0).abs() < 1e-6, "Chain::reach says the same: {}", chain.reach());
    assert!(report.reached && report.error <= 1e-3, "{report:?}");
    // The batch takes the same reach.
    let mut chains = vec![chain.clone(); 5];
    for c in &mut chains {
        c.links[1].joint.angles = Vec3::ZERO;
    }
    let mut reports = Vec::new();
    Solver::new().solve_batch(
        chains.iter_mut().map(|c| (c, Vec3::new(10.6, 0.8, 0.0))),
        &SolveSettings::default(),
        &mut reports,
    );
    for r in &reports {
        assert_eq!(r.as_ref().expect("valid").reach, 1.0);
    }
}

#[test]
fn recording_errors_with_no_iteration_bound_reserves_little() {
    let mut chain = arm();
    let settings = SolveSettings::default().with_max_iterations(u32::MAX).with_recorded_errors(true);
    let report = solve(&mut chain, Vec3::new(0.5, 1.0, 0.2), &settings).expect("valid");
    assert!(report.reached && report.errors.len() == report.iterations as usize + 1, "{report:?}");
    assert!(report.errors.capacity() <= 257, "reserved {}", report.errors.capacity());
}

#[test]
fn clamping_to_invalid_limits_leaves_the_angle() {
    // `Joint::clamp_to_limits` is public: min > max or NaN limits must not panic (`f32::clamp`
    // would), the solvers report them.
    let mut joint = Joint::new(Vec3::ZERO, Dof::XYZ)
        .with_limits(Vec3::new(1.0, f32::NAN, -1.0), Vec3::new(0.0, 1.0, 1.0));
    joint.angles = Vec3::new(0.5, 0.5, 2.0);
    joint.clamp_to_limits();
    assert_eq!(joint.angles, Vec3::new(0.5, 0.5, 1.0));
}

#[test]
fn coincident_helper_joints_still_solve() {
    // A zero-length bone between two joints that both still reach the effector is fine: it is
    // how three-node shoulders are often rigged.
    let mut chain = Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::X))
        .with_joint(Joint::new(Vec3::ZERO, Dof::Y))
        .with_joint(Joint::new(Vec3::ZERO, Dof::Z))
        .with_joint(Joint::new(Vec3::X, Dof::Z))
        .with_joint(Joint::fixed(Vec3::X));
    let report = solve(&mut chain, Vec3::new(0.5, 1.2, 0.7), &SolveSettings::default()).expect("valid chain");
    assert!(report.reached, "coincident joints must still solve: {report:?}");
}

#[test]
fn bad_limits_are_errors() {
    let mut chain = arm();
    chain.links[1].joint.min.z = 1.0;
    chain.links[1].joint.max.z = -1.0;
    expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 1, axis: 2 });
    let mut chain = arm();
    chain.links[0].joint.max.y = f32::NAN;
    expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 0, axis: 1 });
    // Infinite limits on the wrong side leave no angle at all (clamping would give ±∞).
    for (min, max) in [(f32::INFINITY, f32::INFINITY), (f32::NEG_INFINITY, f32::NEG_INFINITY)] {
        let mut chain = arm();
        chain.links[1].joint.min.z = min;
        chain.links[1].joint.max.z = max;
        expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 1, axis: 2 });
    }
    // Limits wholly beyond ±WOUND would keep the angle where f32 keeps no fraction of a turn.
    for (min, max) in [(2.0e7, 3.0e7), (f32::NEG_INFINITY, -2.0e4)] {
        let mut chain = arm();
        chain.links[1].joint.min.z = min;
        chain.links[1].joint.max.z = max;
        expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 1, axis: 2 });
    }
    // Limits of locked angles are not used and not checked.
    let mut chain = arm();
    chain.links[1].joint.min.x = 1.0;
    chain.links[1].joint.max.x = -1.0;
    assert!(solve(&mut chain, Vec3::ONE, &SolveSettings::default()).is_ok(), "locked angle limits ignored");
}

#[test]
fn wound_start_angles_are_unwound() {
    // Start angles of many thousand turns (finite, so valid): beyond the range of the fast sine
    // and cosine the forward pass would not be a rotation. Whole turns are taken off first: the
    // solve reaches as from the same rotation near zero, on both solving paths.
    let target = Vec3::new(0.8, 1.1, -0.6);
    for wound in [1.0e5_f32, -3.0e7, 1.0e9] {
        let mut chain = arm();
        chain.links[0].joint.angles = Vec3::new(wound, 0.2, -wound);
        // The same rotation: against glam's `from_euler` of the wound angles (libm's sine and
        // cosine reduce any argument exactly).
        let unwound = joint::unwound(glam::Vec3A::from(chain.links[0].joint.angles));
        let (a, b, c) = (wound, 0.2, -wound);
        let exact = Quat::from_euler(EulerRot::XYZ, a, b, c);
        let mut same = chain.links[0].joint;
        same.angles = unwound.into();
        assert!(same.rotation().dot(exact).abs() > 1.0 - 1e-6, "{wound}: the same rotation");
        assert!(
            chain.links[0].joint.rotation().dot(exact).abs() > 1.0 - 1e-6,
            "{wound}: Joint::rotation unwinds"
        );
        // Within limits: a one-sided [0, ∞) takes the turn that keeps the angle inside.
        let mut one_sided = chain.links[0].joint;
        one_sided.min.x = 0.0;
        one_sided.max.x = f32::INFINITY;
        let start = chain::start_angles(&one_sided, true).x;
        assert!((0.0..7.0).contains(&start), "{wound}: {start} within [0, ∞) and near 0");
        let (s0, c0) = (start as f64).sin_cos();
        let (s1, c1) = f64::from(wound.max(0.0)).sin_cos();
        assert!((s0 - s1).abs() < 1e-5 && (c0 - c1).abs() < 1e-5, "{wound}: the same angle, a turn apart");
        let settings = SolveSettings::default();
        let mut batched = [chain.clone()];
        let report = solve(&mut chain, target, &settings).expect("valid");
        assert!(report.reached, "{wound}: {report:?}");
        assert!(
            chain.links[0].joint.angles.abs().max_element() < 1e3,
            "{wound}: unwound, {:?}",
            chain.links[0].joint.angles
        );
        assert!(
            chain.effector_position().distance(target) <= report.epsilon * 1.01,
            "{wound}: rigid forward pass"
        );
        let mut reports = Vec::new();
        Solver::new().solve_batch(batched.iter_mut().zip([target]), &settings, &mut reports);
        assert_eq!(batched[0], chain, "{wound}: the batch agrees");
    }
    // Beyond about 1e14 no f64 reduction is exact (2π itself is rounded), but the whole turns
    // still come off (the remainder is exact): the solve runs from an angle within a turn, and
    // the pose it reports is the one `Joint::rotation` gives (before: a NaN forward pass, an
    // error about the base).
    for wound in [1.0e30_f32, -3.0e38] {
        let mut chain = arm();
        chain.links[0].joint.angles = Vec3::new(wound, 0.2, -wound);
        let report = solve(&mut chain, target, &SolveSettings::default()).expect("valid");
        assert!(report.reached, "{wound}: {report:?}");
        assert!(chain.links[0].joint.angles.abs().max_element() < 1e3, "{wound}: unwound");
        assert!(chain.effector_position().distance(target) <= report.epsilon * 1.01, "{wound}");
    }
}

#[test]
fn restart_angles_with_limits_beyond_pi_are_finite_and_within_them() {
    // Limits wholly outside ±π, one end possibly infinite: a restart's random angle is the
    // limit's end nearest to ±π. Before, it fell back to `min`, here −∞, and a solve whose best
    // pose was a restart's returned it.
    for (min, max) in [(f32::NEG_INFINITY, -4.0), (4.0, f32::INFINITY), (-5.0, -4.0), (3.5, 9.0)] {
        for t in [0.0, 0.25, 0.5, 0.999_999] {
            let a = solve::random_angle(min, max, t);
            assert!(a.is_finite() && (min..=max).contains(&a), "[{min}, {max}] at {t}: {a}");
        }
    }
    // Through a solve: the elbow held to [−5, −4] cannot fold enough for a target near the
    // shoulder, so the solve stalls within reach and restarts.
    let mut chain = arm();
    chain.links[1].joint.min.z = -5.0;
    chain.links[1].joint.max.z = -4.0;
    let settings = SolveSettings::default().with_restarts(4).with_max_iterations(400);
    let report = solve(&mut chain, Vec3::new(0.2, 0.1, 0.0), &settings).expect("valid");
    assert!(report.restarts > 0, "the solve restarted: {report:?}");
    assert!(report.error.is_finite() && all_finite(&chain) && within_limits(&chain), "{report:?}");
}

#[test]
fn the_first_bad_axis_is_reported_limits_before_stiffness() {
    // All three angles of a joint are checked at once; the report names the first axis with a
    // problem, and on that axis bad limits come before a bad stiffness.
    let ball = |chain: &mut Chain| chain.links[1].joint.dof = Dof::XYZ;
    let mut chain = arm();
    ball(&mut chain);
    chain.links[1].joint.stiffness.x = -1.0;
    chain.links[1].joint.min.y = f32::NAN;
    expect_error(chain, Vec3::ONE, SolveError::InvalidStiffness { link: 1, axis: 0 });
    let mut chain = arm();
    ball(&mut chain);
    chain.links[1].joint.stiffness.z = f32::NAN;
    chain.links[1].joint.min.z = 2.0;
    chain.links[1].joint.max.z = 1.0;
    expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 1, axis: 2 });
    // An earlier link is reported before a later one.
    let mut chain = arm();
    ball(&mut chain);
    chain.links[1].joint.stiffness.x = 0.0;
    chain.links[0].joint.max = Vec3::NAN;
    chain.links[0].joint.dof = Dof::Z;
    expect_error(chain, Vec3::ONE, SolveError::InvalidLimits { link: 0, axis: 2 });
}

#[test]
fn no_free_dof_is_an_error() {
    let mut chain = arm();
    for link in &mut chain.links {
        link.joint.dof = Dof::NONE;
    }
    expect_error(chain, Vec3::ONE, SolveError::NoFreeDof);
    expect_error(Chain::new(Affine3A::IDENTITY), Vec3::ONE, SolveError::EmptyChain);
}

#[test]
fn non_finite_joints_and_settings_are_errors() {
    let mut chain = arm();
    chain.links[1].joint.translation.y = f32::NAN;
    expect_error(chain, Vec3::ONE, SolveError::NonFiniteJoint { link: 1 });
    let mut chain = arm();
    chain.links[0].joint.rest = Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0);
    expect_error(chain, Vec3::ONE, SolveError::NonFiniteJoint { link: 0 });
    let mut chain = arm();
    chain.base.translation.x = f32::INFINITY;
    expect_error(chain, Vec3::ONE, SolveError::NonFiniteBase);
    let mut chain = arm();
    chain.links[1].joint.stiffness.z = 0.0;
    expect_error(chain, Vec3::ONE, SolveError::InvalidStiffness { link: 1, axis: 2 });
    // A stiffness whose reciprocal overflows: its weight would be infinite (the solve used to
    // stall silently on an infinite J·W·Jᵀ).
    let mut chain = arm();
    chain.links[0].joint.stiffness.y = 1e-39;
    expect_error(chain, Vec3::ONE, SolveError::InvalidStiffness { link: 0, axis: 1 });
    // A reversed link divides by its scale: zero, or so small that its reciprocal overflows
    // (the forward pass used to turn NaN and the solve to blame the base).
    for scale in [0.0, 1e-39] {
        let mut chain = arm();
        chain.links[1].direction = LinkDirection::Reversed;
        chain.links[1].joint.scale = Vec3::new(1.0, scale, 1.0);
        expect_error(chain, Vec3::ONE, SolveError::SingularScale { link: 1 });
    }
    let mut chain = arm();
    for settings in [
        SolveSettings::default().with_step(f32::NAN),
        SolveSettings::default().with_step(0.0),
        // The cap keeps angles where the forward pass's sines are exact.
        SolveSettings::default().with_max_angle_step(f32::INFINITY),
        SolveSettings::default().with_epsilon(Tolerance::Absolute(-1.0)),
        SolveSettings::default().with_method(Method::DampedLeastSquares { lambda: f32::NAN }),
        // Every singular value dropped: the chain could never move.
        SolveSettings::default().with_method(Method::PseudoInverse { threshold: 1.0 }),
        SolveSettings::default().with_method(Method::PseudoInverse { threshold: f32::NAN }),
    ] {
        assert!(
            matches!(solve(&mut chain, Vec3::ONE, &settings), Err(SolveError::InvalidSettings(_))),
            "{settings:?} must be rejected"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Behaviour

#[test]
fn every_method_reaches_a_simple_target() {
    for method in [
        Method::damped_least_squares(),
        Method::selectively_damped(),
        Method::pseudo_inverse(),
        Method::Transpose,
    ] {
        let mut chain = arm();
        let settings = SolveSettings::default().with_method(method).with_max_iterations(1000);
        let target = Vec3::new(0.8, 1.1, -0.6);
        let report = solve(&mut chain, target, &settings).expect("valid chain");
        assert!(report.reached, "{method:?} did not reach: {report:?}");
    }
}

#[test]
fn recorded_errors_describe_the_solve() {
    let mut chain = arm();
    let settings = SolveSettings::default().with_recorded_errors(true);
    let report = solve(&mut chain, Vec3::new(0.5, 1.5, 0.2), &settings).expect("valid chain");
    assert_eq!(
        report.errors.len(),
        report.iterations as usize + 1,
        "one error per iteration plus the final one"
    );
    assert!(
        (report.errors.last().copied().unwrap_or(f32::NAN) - report.error).abs() < 1e-6,
        "last error is the final error"
    );
    assert!(report.errors[0] > report.error, "the solve made progress");
}

#[test]
fn recorded_errors_end_at_the_pose_returned() {
    // A solve cut short (or stalled) on a step it does not keep returns an earlier pose: the
    // history's last value is that pose's error, as the report's is.
    let mut wrong_length = 0;
    let mut state = 0x2545_f491_u32;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 17;
        state ^= state << 5;
        (state >> 8) as f32 / (1u32 << 24) as f32 * 6.0 - 3.0
    };
    for case in 0..400 {
        let mut chain = arm();
        let target = Vec3::new(next(), next(), next());
        let method = [Method::damped_least_squares(), Method::pseudo_inverse(), Method::selectively_damped()]
            [case % 3];
        let settings = SolveSettings::default()
            .with_method(method)
            .with_max_iterations(1 + (case as u32 % 7))
            .with_recorded_errors(true);
        let report = solve(&mut chain, target, &settings).expect("valid chain");
        let last = *report.errors.last().expect("recorded");
        assert_eq!(last.to_bits(), report.error.to_bits(), "case {case}: {report:?}");
        let measured = chain.effector_position().distance(target);
        assert!((measured - report.error).abs() <= 1e-4 * (1.0 + measured), "case {case}: the pose returned");
        wrong_length += usize::from(report.errors.len() != report.iterations as usize + 1);
    }
    assert_eq!(wrong_length, 0, "one value per iteration plus the last");
}

#[test]
fn limits_block_only_what_they_must() {
    // An elbow limited to [0, 2.5]: a target on the "wrong" side is reached by the shoulder
    // turning over instead.
    let mut chain = Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
        .with_joint(Joint::new(Vec3::X, Dof::Z).with_limits(Vec3::ZERO, Vec3::splat(2.5)))
        .with_joint(Joint::fixed(Vec3::X));
    let report =
        solve(&mut chain, Vec3::new(1.2, -0.9, 0.0), &SolveSettings::default()).expect("valid chain");
    assert!(report.reached, "target reachable within limits: {report:?}");
    assert!(within_limits(&chain), "elbow limit respected");
}

/// A human-like arm with limits (shoulder 3, elbow 1, wrist 3; metres): much of the space
/// within its reach it cannot get to.
fn limited_arm() -> Chain {
    let d = f32::to_radians;
    Chain::new(Affine3A::IDENTITY)
        .with_joint(
            Joint::new(Vec3::ZERO, Dof::XYZ)
                .with_limits(Vec3::new(d(-90.0), d(-60.0), d(-30.0)), Vec3::new(d(90.0), d(60.0), d(120.0))),
        )
        .with_joint(
            Joint::new(Vec3::X * 0.30, Dof::Y).with_limits(Vec3::new(0.0, d(-150.0), 0.0), Vec3::ZERO),
        )
        .with_joint(
            Joint::new(Vec3::X * 0.25, Dof::XYZ).with_limits(Vec3::splat(d(-40.0)), Vec3::splat(d(40.0))),
        )
        .with_effector(Vec3::X * 0.08)
}

/// Follows a target along a closed path, frame by frame: from the last result (a scene that
/// stands still but for the target) or from the rest pose each time (a held animation pose).
/// Returns the frames the arm missed, and the pops: frames whose pose jumped (some angle by more
/// than 0.1 rad; the target moves about 2 mm per frame) from that of a frame before that also
/// missed.
/// Where each frame of [`follow_blocked_path`] starts.
#[derive(Clone, Copy, Debug, PartialEq)]
enum FrameStart {
    /// From the last frame's result.
    Last,
    /// From the rest pose (as under an animation that holds it).
    Rest,
    /// From the rest pose, with the last frame's result as the chain's previous pose.
    RestWithPrevious,
}

fn follow_blocked_path(start: FrameStart, settings: &SolveSettings) -> (u32, u32) {
    let mut solver = Solver::new();
    let (mut missed, mut pops) = (0, 0);
    for radius in [0.3f32, 0.45, 0.55] {
        let mut chain = limited_arm();
        let mut before: Option<(Vec<Vec3>, bool)> = None;
        let frames = 1000;
        for f in 0..frames {
            let t = f as f32 / frames as f32 * core::f32::consts::TAU;
            let target = Vec3::new(0.15 * (3.0 * t).sin(), radius * t.cos(), radius * t.sin());
            if start != FrameStart::Last {
                let last: Vec<Vec3> = chain.angles().collect();
                chain = limited_arm();
                if start == FrameStart::RestWithPrevious && f > 0 {
                    chain.previous = last;
                }
            }
            let report = solver.solve(&mut chain, target, settings).expect("valid chain");
            let angles: Vec<Vec3> = chain.angles().collect();
            if let Some((last, last_reached)) = &before {
                let jump =
                    angles.iter().zip(last).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max);
                pops += u32::from(jump > 0.1 && !report.reached && !last_reached);
            }
            missed += u32::from(!report.reached);
            before = Some((angles, report.reached));
        }
    }
    (missed, pops)
}

#[test]
fn restarts_do_not_make_a_blocked_arm_jump() {
    // Where the limits keep the arm from its target, each frame's restarts find other poses
    // that miss it by about as much. A restart's pose replaces that of the attempts before it
    // only when it reaches, or misses by at least `RESTART_MARGIN` less: otherwise, as the
    // target moved, the pose kept jumped between them (before the margin: 49 pops from the
    // last result, 171 from the rest pose; now 7 and 50; without restarts 4 and 10). The
    // frames missed are the same: a pose that reaches always wins. From the rest pose with
    // last frame's result as the chain's previous pose (the first restart starts there), as
    // under animation: 11 pops, and 902 frames missed as from the last result (before, 50
    // and 1,048).
    for start in [FrameStart::Last, FrameStart::Rest, FrameStart::RestWithPrevious] {
        let settings = SolveSettings::default();
        let (missed, pops) = follow_blocked_path(start, &settings);
        let (missed_alone, pops_alone) = follow_blocked_path(start, &settings.with_restarts(0));
        println!(
            "{start:?}: missed {missed} of 3000 frames (without restarts {missed_alone}), pops {pops} ({pops_alone})"
        );
        // The restarts still find the poses that reach.
        assert!(missed + 200 < missed_alone, "restarts help: {missed} vs {missed_alone}");
        let (bound, most_missed) = match start {
            FrameStart::Last => (15, 950),
            FrameStart::Rest => (80, 1100),
            FrameStart::RestWithPrevious => (20, 950),
        };
        assert!(pops <= bound, "{start:?}: {pops} pops, at most {bound}");
        assert!(missed <= most_missed, "{start:?}: {missed} frames missed, at most {most_missed}");
        // The methods without the trust region keep their best pose at every iteration (not
        // only when an attempt ends), under the same rule. They jump more without restarts too
        // (no step is undone). Before the margin: the pseudo-inverse 59 and 151 pops, SDLS 51
        // and 372; now 34 and 103, 20 and 194; without restarts 21 and 57, 30 and 657; from the
        // rest pose with the previous pose 39 and 34.
        for (method, bounds) in
            [(Method::pseudo_inverse(), [45, 125, 50]), (Method::selectively_damped(), [30, 260, 45])]
        {
            let (missed, pops) = follow_blocked_path(start, &settings.with_method(method));
            let (_, pops_alone) = follow_blocked_path(start, &settings.with_method(method).with_restarts(0));
            println!("  {method:?}: missed {missed}, pops {pops} ({pops_alone})");
            let bound = bounds[start as usize];
            assert!(pops <= bound, "{method:?}: {pops} pops, at most {bound}");
        }
    }
}

#[test]
fn a_previous_pose_is_checked_and_one_equal_to_the_start_changes_nothing() {
    let target = Vec3::new(0.1, -0.3, -0.3);
    let settings = SolveSettings::default();
    let plain = limited_arm();
    for bad in [vec![Vec3::ZERO; plain.links.len() - 1], {
        let mut p = vec![Vec3::ZERO; plain.links.len()];
        p[1].y = f32::NAN;
        p
    }] {
        let mut chain = plain.clone();
        chain.previous = bad;
        let before = chain.clone();
        assert_eq!(Solver::new().solve(&mut chain, target, &settings), Err(SolveError::InvalidPrevious));
        // (Compared as text: a NaN is not equal to itself.)
        assert_eq!(format!("{chain:?}"), format!("{before:?}"), "on Err nothing changes");
        // In a batch too, beside chains that are fine.
        // In a batch too, beside chains that are fine, in a lane or as the first chain (whose
        // kinematics the lanes share).
        for at in [2, 0] {
            let mut jobs = vec![plain.clone(); 5];
            jobs[at] = chain.clone();
            let mut reports = Vec::new();
            Solver::new().solve_batch(jobs.iter_mut().map(|c| (c, target)), &settings, &mut reports);
            assert_eq!(reports[at], Err(SolveError::InvalidPrevious));
            assert!(reports.iter().enumerate().all(|(i, r)| i == at || r.is_ok()), "{reports:?}");
        }
    }
    // Angles wound far beyond a turn are taken as a start pose is: unwound, within the limits.
    let mut wound = plain.clone();
    wound.previous = vec![Vec3::splat(3.0e4); plain.links.len()];
    let report = Solver::new().solve(&mut wound, target, &settings).expect("valid");
    assert!(report.error.is_finite() && wound.links.iter().all(|l| l.joint.angles.is_finite()), "{report:?}");
    assert!(
        wound
            .links
            .iter()
            .all(|l| l.joint.angles.cmpge(l.joint.min).all() && l.joint.angles.cmple(l.joint.max).all())
    );
    // A previous pose equal to the start pose would repeat the first attempt: the restarts are
    // those of a chain without one, bit for bit (this target takes restarts).
    let mut alone = plain.clone();
    let mut same = plain.clone();
    same.previous = plain.angles().collect();
    let a = Solver::new().solve(&mut alone, target, &settings).expect("valid");
    let b = Solver::new().solve(&mut same, target, &settings).expect("valid");
    assert!(a.restarts > 0, "{a:?}");
    assert_eq!((a, alone.angles().collect::<Vec<_>>()), (b, same.angles().collect::<Vec<_>>()));
    // And in the lanes of a batch (chains at the start pose again).
    let mut same = plain.clone();
    same.previous = plain.angles().collect();
    let (mut plain_jobs, mut same_jobs) = (vec![plain.clone(); 5], vec![same; 5]);
    let (mut plain_reports, mut same_reports) = (Vec::new(), Vec::new());
    Solver::new().solve_batch(plain_jobs.iter_mut().map(|c| (c, target)), &settings, &mut plain_reports);
    Solver::new().solve_batch(same_jobs.iter_mut().map(|c| (c, target)), &settings, &mut same_reports);
    assert_eq!(plain_reports, same_reports);
    for (p, q) in plain_jobs.iter().zip(&same_jobs) {
        assert_eq!(p.angles().collect::<Vec<_>>(), q.angles().collect::<Vec<_>>());
    }
}

#[test]
fn batches_keep_a_restart_pose_as_single_solves_do() {
    // The lanes of a batch take the same decisions as single solves (one `Control` each),
    // among them which attempt's pose to keep: on the limited arm, targets along a circle where
    // its limits keep it from most of them, from the rest pose.
    let jobs: Vec<(Chain, Vec3)> = (0..64)
        .map(|k| {
            let t = k as f32 / 64.0 * core::f32::consts::TAU;
            (limited_arm(), Vec3::new(0.15 * (3.0 * t).sin(), 0.45 * t.cos(), 0.45 * t.sin()))
        })
        .collect();
    let (batched, reports, alone, expected) = batch_and_single(&jobs, &SolveSettings::default());
    let mut restarted_and_missed = 0;
    for k in 0..jobs.len() {
        assert_eq!(reports[k], expected[k], "job {k}: report");
        assert_eq!(batched[k], alone[k], "job {k}: angles");
        restarted_and_missed += usize::from(reports[k].as_ref().is_ok_and(|r| r.restarts > 0 && !r.reached));
    }
    println!("{restarted_and_missed} of 64 solves missed after restarts, batched as single");
    assert!(restarted_and_missed >= 10, "{restarted_and_missed} solves chose among restarts");
    // With each chain's previous pose the result of the job before it (every other job: lanes
    // with and without one side by side; the first chain, which every lane's kinematics come
    // from, has one), the lanes still give the single solves' results, and the previous poses
    // change some of them.
    let with_previous: Vec<(Chain, Vec3)> = jobs
        .iter()
        .enumerate()
        .map(|(k, (chain, target))| {
            let mut chain = chain.clone();
            if k % 2 == 0 {
                chain.previous = alone[(k + jobs.len() - 1) % jobs.len()].angles().collect();
            }
            (chain, *target)
        })
        .collect();
    let (batched, reports, alone_now, expected) = batch_and_single(&with_previous, &SolveSettings::default());
    let mut changed = 0;
    for k in 0..jobs.len() {
        assert_eq!(reports[k], expected[k], "job {k} with a previous pose: report");
        assert_eq!(
            batched[k].angles().collect::<Vec<_>>(),
            alone_now[k].angles().collect::<Vec<_>>(),
            "job {k}"
        );
        changed += usize::from(alone_now[k].angles().ne(alone[k].angles()));
    }
    println!("{changed} of 64 solves changed by a previous pose, batched as single");
    assert!(changed >= 5, "{changed}");
}

#[test]
fn rest_weight_pulls_towards_rest_without_losing_the_target() {
    // A redundant 4-joint planar-ish arm: many poses reach the target.
    let make = || {
        Chain::new(Affine3A::IDENTITY)
            .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
            .with_joint(Joint::new(Vec3::X, Dof::XYZ))
            .with_joint(Joint::new(Vec3::X, Dof::XYZ))
            .with_joint(Joint::fixed(Vec3::X))
    };
    let target = Vec3::new(1.5, 1.2, 0.3);
    let mut plain = make();
    for link in &mut plain.links {
        link.joint.angles = Vec3::new(0.4, -0.3, 0.6);
    }
    let mut natural = plain.clone();
    let settings = SolveSettings::default().with_max_iterations(300);
    let a = solve(&mut plain, target, &settings).expect("valid chain");
    let b = solve(&mut natural, target, &settings.with_rest_weight(0.1)).expect("valid chain");
    assert!(a.reached && b.reached, "both reach: {a:?} {b:?}");
    let norm = |c: &Chain| c.angles().map(|a| a.length_squared()).sum::<f32>();
    assert!(
        norm(&natural) < norm(&plain) * 0.9,
        "rest weight must bring the pose closer to rest: {} vs {}",
        norm(&natural),
        norm(&plain)
    );
}

/// A 30-joint chain with a rest-pose pull reaches every target (FK of random angles in ±1
/// rad, cold start) with each method that has the pull. Before, damped least squares missed 77
/// of these 500, 1.0 to 7.0 × epsilon away (median 1.6): with the damping at its largest each
/// step was still worse (the pull's second-order drift), was kept, the next one undone, and so
/// on until the solve stalled, and its restarts did the same. The pseudo-inverse (no trust
/// region) missed 2 (1.1 and 1.4 × epsilon). Now all are reached (median 26, 39 and 38
/// iterations for DLS, pseudo-inverse and SDLS, with the pull's gain doubling within epsilon
/// for DLS and `settle_iterations` at 32; 68, 69 and 45 before those two), and 500, 499 and
/// 499 of them end closer to rest than without the pull.
#[test]
fn a_rest_pull_does_not_keep_a_long_chain_from_its_target() {
    let mut state = 0x1234_5678_9abc_def1_u64;
    let mut uniform = |lo: f32, hi: f32| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        lo + (hi - lo) * ((state >> 40) as f32 / (1u64 << 24) as f32)
    };
    let mut chain = Chain::new(Affine3A::IDENTITY);
    for i in 0..30 {
        let dir = Vec3::new(uniform(-1.0, 1.0), 2.0, uniform(-1.0, 1.0)).normalize();
        chain = chain.with_joint(Joint::new(if i == 0 { Vec3::ZERO } else { dir * 0.1 }, Dof::XYZ));
    }
    let chain = chain.with_effector(Vec3::Y * 0.1);
    let targets: Vec<Vec3> = (0..500)
        .map(|_| {
            let mut posed = chain.clone();
            for link in &mut posed.links {
                link.joint.angles = Vec3::new(uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-1.0, 1.0));
            }
            posed.effector_position()
        })
        .collect();
    let mut solver = Solver::new();
    let norm = |c: &Chain| c.angles().map(|a| f64::from(a.length_squared())).sum::<f64>();
    for method in [Method::damped_least_squares(), Method::pseudo_inverse(), Method::selectively_damped()] {
        let settings = SolveSettings::default().with_method(method).with_rest_weight(0.05);
        let (mut missed, mut iterations, mut closer) = (Vec::new(), Vec::new(), 0);
        for (case, &target) in targets.iter().enumerate() {
            let mut solved = chain.clone();
            let report = solver.solve(&mut solved, target, &settings).expect("valid chain");
            assert!(within_limits(&solved) && all_finite(&solved), "{method:?}, case {case}");
            iterations.push(report.iterations);
            if !report.reached {
                missed.push((case, report.error / report.epsilon));
            }
            let mut unpulled = chain.clone();
            solver.solve(&mut unpulled, target, &settings.with_rest_weight(0.0)).expect("valid chain");
            closer += usize::from(norm(&solved) < norm(&unpulled));
        }
        iterations.sort_unstable();
        println!(
            "30 joints with a rest pull, {method:?}: {} of 500 missed, median {} iterations, {closer} of 500 \
             closer to rest than without the pull",
            missed.len(),
            iterations[250]
        );
        assert!(missed.is_empty(), "{method:?}: missed (case, error / epsilon): {missed:?}");
        assert!(closer >= 475, "{method:?}: only {closer} of 500 poses closer to rest than without the pull");
    }
}

#[test]
fn stiffness_moves_stiff_joints_less() {
    let target = Vec3::new(0.6, 0.9, 0.4);
    let settings = SolveSettings::default().with_max_iterations(300);
    let spine_motion = |stiffness: f32| {
        let mut chain = Chain::new(Affine3A::IDENTITY)
            .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ).with_stiffness(Vec3::splat(stiffness)))
            .with_joint(Joint::new(Vec3::Y * 0.5, Dof::XYZ))
            .with_joint(Joint::new(Vec3::X * 0.5, Dof::XYZ))
            .with_joint(Joint::fixed(Vec3::X * 0.5));
        let report = solve(&mut chain, target, &settings).expect("valid chain");
        assert!(report.reached, "stiffness {stiffness} still reaches: {report:?}");
        chain.links[0].joint.angles.length()
    };
    let (soft, stiff, stiffer) = (spine_motion(1.0), spine_motion(10.0), spine_motion(100.0));
    assert!(
        soft > stiff && stiff > stiffer,
        "spine motion must fall with stiffness: {soft} {stiff} {stiffer}"
    );
    assert!(stiffer < 0.7 * soft, "a 100× stiffer spine moves clearly less: {stiffer} vs {soft}");
}

#[test]
fn far_from_the_origin_solves_as_at_it() {
    // A chain 10 km and 100 km from the world's origin (an open world without a floating
    // origin), where f32 positions are 1 mm and 8 mm apart: the solve works relative to the
    // base, so it reaches as at the origin, one at a time and batched.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=12, false);
    let settings = SolveSettings::default();
    for distance in [1.0e4f32, 1.0e5] {
        let (mut jobs, mut reference) = (Vec::new(), Vec::new());
        let (mut far_iterations, mut origin_iterations) = (0, 0);
        for _ in 0..30 {
            let case = sample(&strategy, &mut runner);
            let target = case.target();
            let mut at_origin = case.chain.clone();
            reference.push(solve(&mut at_origin, target, &settings).expect("valid"));
            let mut far = case.chain.clone();
            let offset = Vec3::new(distance, -0.37 * distance, 0.5 * distance);
            far.base.translation += glam::Vec3A::from(offset);
            // The same relative target (as far as f32 holds it out there).
            jobs.push((far, target + offset));
        }
        let mut single: Vec<Chain> = jobs.iter().map(|(c, _)| c.clone()).collect();
        for (k, ((chain, (_, target)), expected)) in single.iter_mut().zip(&jobs).zip(&reference).enumerate()
        {
            let r = solve(chain, *target, &settings).expect("valid");
            assert_eq!(r.reached, expected.reached, "{distance} m, case {k}: {r:?} vs {expected:?}");
            far_iterations += r.iterations;
            origin_iterations += expected.iterations;
        }
        // (Out there the target itself is only known to the f32 spacing: hard cases can take
        // another path, so only the totals are compared.)
        println!("{distance} m from the origin: {far_iterations} iterations, {origin_iterations} at it");
        assert!(
            far_iterations * 2 < origin_iterations * 3,
            "{distance} m: {far_iterations} vs {origin_iterations}"
        );
        let mut batched: Vec<Chain> = jobs.iter().map(|(c, _)| c.clone()).collect();
        let mut reports = Vec::new();
        Solver::new().solve_batch(
            batched.iter_mut().zip(jobs.iter().map(|(_, t)| *t)),
            &settings,
            &mut reports,
        );
        assert_eq!(batched, single, "{distance} m: the batch agrees");
    }
}

/// Far outside the usual scales (bones of a micrometre, a chain a thousand kilometres long) the
/// damped 3×3 solve goes to f64, whose range holds `J·Jᵀ`'s determinant (in f32 it overflowed
/// to infinity and every step came out zero): targets are reached as at unit scale.
#[test]
fn extreme_scales_still_reach() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=12, false);
    for _ in 0..30 {
        let case = sample(&strategy, &mut runner);
        let target = case.target();
        let mut unit = case.chain.clone();
        let reference = solve(&mut unit, target, &SolveSettings::default()).expect("valid");
        for scale in [1e-6f32, 1e7] {
            let mut scaled = case.chain.clone();
            for link in &mut scaled.links {
                link.joint.translation *= scale;
            }
            let r = solve(&mut scaled, target * scale, &SolveSettings::default()).expect("valid");
            assert!(r.error.is_finite() && scaled.links.iter().all(|l| l.joint.angles.is_finite()));
            assert_eq!(r.reached, reference.reached, "×{scale}: {r:?} against {reference:?}");
            assert!(r.iterations <= reference.iterations + 3, "×{scale}: {r:?} against {reference:?}");
        }
    }
}

#[test]
fn scale_invariance() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=20, false);
    let (mut same, mut solves) = (0, 0);
    for _ in 0..50 {
        let case = sample(&strategy, &mut runner);
        let target = case.target();
        let mut unit = case.chain.clone();
        let reference = solve(&mut unit, target, &SolveSettings::default()).expect("valid");
        let mut count = |r: &SolveReport| {
            solves += 1;
            same += usize::from(r.iterations == reference.iterations);
        };
        for scale in [0.01f32, 100.0] {
            // Scaled through the base (a scaled glTF armature node) ...
            let mut scaled = case.chain.clone();
            scaled.base = Affine3A::from_scale(Vec3::splat(scale));
            let r = solve(&mut scaled, target * scale, &SolveSettings::default()).expect("valid");
            count(&r);
            assert_eq!(r.reached, reference.reached, "×{scale} changed the outcome");
            assert!(
                r.iterations.abs_diff(reference.iterations) <= 1,
                "×{scale}: {} vs {} iterations",
                r.iterations,
                reference.iterations
            );
            // ... and through the bone lengths.
            let mut scaled = case.chain.clone();
            for link in &mut scaled.links {
                link.joint.translation *= scale;
            }
            let r = solve(&mut scaled, target * scale, &SolveSettings::default()).expect("valid");
            count(&r);
            assert_eq!(r.reached, reference.reached, "×{scale} lengths changed the outcome");
            assert!(
                r.iterations.abs_diff(reference.iterations) <= 1,
                "×{scale} lengths: {} vs {} iterations",
                r.iterations,
                reference.iterations
            );
        }
    }
    // Within one iteration above (rounding differs at other scales); in fact every one (200 of
    // 200 measured), as the README says.
    println!("scale invariance: {same} of {solves} scaled solves took the unscaled iterations");
    assert_eq!(same, solves, "scaled solves that took other iterations than the unscaled one");
}

/// A small humanoid upper body: hips → spine → chest → {left, right} shoulder → elbow → hand.
fn upper_body() -> (Skeleton, usize, usize, usize) {
    let mut s = Skeleton::new(Affine3A::from_translation(Vec3::new(0.0, 1.0, 0.0)));
    let ball = |t: Vec3| Joint::new(t, Dof::XYZ).with_limits(Vec3::splat(-1.5), Vec3::splat(1.5));
    let hips = s.add(None, Joint::new(Vec3::ZERO, Dof::XYZ)).expect("valid parent");
    let spine = s.add(Some(hips), ball(Vec3::Y * 0.2).with_stiffness(Vec3::splat(3.0))).expect("valid");
    let chest = s.add(Some(spine), ball(Vec3::Y * 0.25).with_stiffness(Vec3::splat(3.0))).expect("valid");
    let mut hands = [0; 2];
    for (side, hand) in [-1.0f32, 1.0].into_iter().zip(&mut hands) {
        let shoulder = s.add(Some(chest), ball(Vec3::new(side * 0.2, 0.1, 0.0))).expect("valid");
        let elbow = s
            .add(
                Some(shoulder),
                Joint::new(Vec3::X * side * 0.3, Dof::Y).with_limits(Vec3::splat(-2.5), Vec3::splat(2.5)),
            )
            .expect("valid");
        *hand = s.add(Some(elbow), ball(Vec3::X * side * 0.28)).expect("valid");
    }
    (s, hips, hands[0], hands[1])
}

#[test]
fn path_through_common_ancestor() {
    let (s, hips, left, right) = upper_body();
    let chain = s.chain(left, right, Vec3::ZERO).expect("connected");
    assert!(chain.path.is_pinned(), "left hand is not an ancestor of the right hand");
    assert_eq!(chain.path.common_ancestor, 2, "chest is the common ancestor");
    assert_eq!(chain.path.up, vec![left, left - 1, left - 2], "hand, elbow, shoulder walked up");
    assert!(!chain.joints.contains(&2), "the common ancestor's own rotation is not part of the chain");
    let plain = s.chain(hips, right, Vec3::ZERO).expect("connected");
    assert!(!plain.path.is_pinned(), "hips are an ancestor of the hand");
    assert_eq!(plain.joints.first(), Some(&hips), "an unpinned chain starts at the start bone");
    assert_eq!(s.chain(left, left, Vec3::ZERO).map(|_| ()), Err(PathError::StartIsEnd), "start == end");
    // The end is an ancestor of the start: only reversed links.
    let up = s.chain(right, hips, Vec3::ZERO).expect("connected");
    assert!(up.chain.links.iter().all(|l| l.direction == LinkDirection::Reversed), "walked up only");
    // Disconnected hierarchies and cycles.
    let parent = |n: usize| match n {
        0 => None,
        1 => Some(0),
        2 => None,
        3 => Some(4),
        4 => Some(3),
        _ => None,
    };
    assert_eq!(find_path(1, 2, parent), Err(PathError::Disconnected), "no common ancestor");
    assert_eq!(find_path(3, 1, parent), Err(PathError::TooDeep), "cycles do not hang");
}

/// `moves_with_chain` against what a solve does: for chains plain and pinned, on skeletons with
/// parts made rigid, every joint whose world transform changes when the chain's angles change
/// (and the pinned start is kept in place) is one the function says moves, and no other.
#[test]
fn what_moves_with_a_chain_matches_apply() {
    let (body, hips, left, right) = upper_body();
    let (spine, chest) = (1, 2);
    let rigid_sets: [&[usize]; 6] = [
        &[],
        &[left, left - 1, left - 2],
        &[left],
        &[right - 2, right - 1, right],
        &[spine, chest],
        &[left - 1, left - 2],
    ];
    let chains = [
        (left, right),
        (right, hips),
        (spine, right),
        (chest, right),
        (right - 2, right),
        (hips, right),
        (right, left - 1),
    ];
    for rigid in rigid_sets {
        let mut s = body.clone();
        for &i in rigid {
            s.joints_mut()[i].dof = Dof::NONE;
        }
        let before = s.world_transforms();
        for (start, end) in chains {
            let mut solved = s.chain(start, end, Vec3::ZERO).expect("connected");
            for (k, link) in solved.chain.links.iter_mut().enumerate() {
                let dof = link.joint.dof;
                let a = Vec3::new(0.3, -0.25, 0.4) + Vec3::splat(0.05 * k as f32);
                link.joint.angles = Vec3::new(
                    if dof.has(0) { a.x } else { 0.0 },
                    if dof.has(1) { a.y } else { 0.0 },
                    if dof.has(2) { a.z } else { 0.0 },
                );
            }
            let mut moved = s.clone();
            moved.apply(&solved);
            let after = moved.world_transforms();
            for node in 0..s.len() {
                let same = (after[node].matrix3 - before[node].matrix3).abs_diff_eq(glam::Mat3A::ZERO, 1e-5)
                    && after[node].translation.abs_diff_eq(before[node].translation, 1e-5);
                assert_eq!(
                    s.moves_with_chain(start, end, node),
                    !same,
                    "chain {start} -> {end}, joint {node}, rigid {rigid:?}"
                );
            }
        }
    }
}

#[test]
fn what_moves_with_a_chain() {
    let (mut s, hips, left, right) = upper_body();
    let (spine, chest, right_shoulder, right_elbow) = (1, 2, right - 2, right - 1);
    // Shoulder to hand: the arm and what hangs from it move, the body and the other arm do not.
    for node in [right_shoulder, right_elbow, right] {
        assert!(s.moves_with_chain(right_shoulder, right, node), "joint {node} is on the arm");
    }
    for node in [hips, spine, chest, left] {
        assert!(!s.moves_with_chain(right_shoulder, right, node), "joint {node} is off the arm");
    }
    // From the spine, the spine's own rotation moves the other arm too, not the hips.
    assert!(s.moves_with_chain(spine, right, left), "the left hand hangs from the spine");
    assert!(!s.moves_with_chain(spine, right, hips), "the hips are above the chain");
    // A start without free angles moves nothing of its own: the chest without angles, from the
    // chest, leaves the left arm in place.
    s.joints_mut()[chest].dof = Dof::NONE;
    assert!(!s.moves_with_chain(chest, right, left), "a rigid start does not carry the other arm");
    assert!(s.moves_with_chain(chest, right, right), "the right arm still moves");
    // Pinned (left hand to right hand): all but the start's own subtree moves.
    assert!(!s.moves_with_chain(left, right, left), "the start keeps its world pose");
    for node in [hips, chest, left - 1, right] {
        assert!(s.moves_with_chain(left, right, node), "joint {node} moves with the body");
    }
    // No chain, nothing moves with it: one joint as start and end, two separate trees, or a
    // pinned path without a free angle.
    assert!(!s.moves_with_chain(right, right, right), "start and end the same joint");
    let mut two = Skeleton::default();
    let a = two.add(None, Joint::new(Vec3::ZERO, Dof::XYZ)).expect("a top joint");
    let b = two.add(None, Joint::new(Vec3::X, Dof::XYZ)).expect("another top joint");
    assert!(!two.moves_with_chain(a, b, b), "no common ancestor");
    let mut rigid = s.clone();
    for j in rigid.joints_mut() {
        j.dof = Dof::NONE;
    }
    assert!(!rigid.moves_with_chain(left, right, hips), "a pinned path with no free angle");
    assert!(s.is_ancestor_or_self(hips, right) && s.is_ancestor_or_self(right, right));
    assert!(!s.is_ancestor_or_self(right, hips) && !s.is_ancestor_or_self(left, right));
}

/// Forward kinematics of a skeleton in f64 (`DAffine3` products), written independently of
/// the solvers: the world transform of every joint, with joint `moved`'s angle `axis` turned
/// by `h` (none for `moved = usize::MAX`).
fn skeleton_fk_f64(s: &Skeleton, placement: DAffine3, moved: usize, axis: usize, h: f64) -> Vec<DAffine3> {
    let q = |q: Quat| DQuat::from_xyzw(q.x.into(), q.y.into(), q.z.into(), q.w.into());
    let mut world: Vec<DAffine3> = Vec::with_capacity(s.len());
    for (i, j) in s.joints().iter().enumerate() {
        let mut a = j.angles.as_dvec3();
        if i == moved {
            a[axis] += h;
        }
        let rotation =
            q(j.rest) * q(j.frame) * DQuat::from_euler(j.euler, a.x, a.y, a.z) * q(j.frame).conjugate();
        let local =
            DAffine3::from_scale_rotation_translation(j.scale.as_dvec3(), rotation, j.translation.as_dvec3());
        world.push(s.parent(i).map_or(placement, |p| world[p]) * local);
    }
    world
}

fn daffine(a: Affine3A) -> DAffine3 {
    let m = a.matrix3;
    DAffine3::from_mat3_translation(
        glam::DMat3::from_cols(
            Vec3::from(m.x_axis).as_dvec3(),
            Vec3::from(m.y_axis).as_dvec3(),
            Vec3::from(m.z_axis).as_dvec3(),
        ),
        Vec3::from(a.translation).as_dvec3(),
    )
}

/// The angular velocity `ω` with `dM/dt = [ω]× · M`, from central differences of a frame
/// `M` (a rotation times a uniform scale, so the scale cancels).
fn angular_velocity(plus: &DAffine3, minus: &DAffine3, at: &DAffine3, h: f64) -> DVec3 {
    let omega = (plus.matrix3 - minus.matrix3) * (1.0 / (2.0 * h)) * at.matrix3.inverse();
    DVec3::new(
        omega.y_axis.z - omega.z_axis.y,
        omega.z_axis.x - omega.x_axis.z,
        omega.x_axis.y - omega.y_axis.x,
    ) * 0.5
}

#[test]
fn full_body_jacobian_matches_finite_differences() {
    // Random trees of 10 joints (random rests, axis frames, Euler orders and masks), with and
    // without a floating root; every position column of every goal against central differences
    // of an independent f64 forward pass, and every orientation column against the angular
    // velocity of the goal's joint. Half the trees have uniform scales (the similarity path),
    // half non-uniform scales, a mirroring joint and a sheared placement (the general path;
    // position goals only: a frame that is not a similarity has no orientation to aim at).
    let mut runner = TestRunner::deterministic();
    let unit = prop::array::uniform3(-1.0f32..1.0);
    let mut columns = 0;
    for case in 0..60 {
        let similar = case % 2 == 0;
        let r = |runner: &mut TestRunner| Vec3::from(sample(&unit, runner));
        let placement = if similar {
            Affine3A::from_scale_rotation_translation(
                Vec3::splat(1.3),
                Quat::from_scaled_axis(r(&mut runner)),
                Vec3::ZERO,
            )
        } else {
            Affine3A::from_scale_rotation_translation(
                Vec3::new(1.2, 0.8, 1.0),
                Quat::from_scaled_axis(r(&mut runner)),
                Vec3::ZERO,
            )
        };
        let mut s = Skeleton::new(placement);
        for i in 0..10 {
            let u = r(&mut runner);
            let parent = (i > 0).then(|| ((u.x * 0.5 + 0.5) * i as f32) as usize % i);
            let mut joint = Joint::new(r(&mut runner) * 0.4, Dof::from_bits(1 + (case + i) as u8 % 7))
                .with_rest(Quat::from_scaled_axis(r(&mut runner) * 2.0))
                .with_frame(Quat::from_scaled_axis(r(&mut runner)))
                .with_euler(ORDERS[(case * 7 + i) % 6])
                .with_limits(Vec3::splat(-3.0), Vec3::splat(3.0));
            joint.angles = r(&mut runner) * 1.5;
            if similar {
                joint.scale = Vec3::splat(0.8 + 0.4 * (u.y * 0.5 + 0.5));
            } else {
                joint.scale = Vec3::new(1.0 + 0.3 * u.y, 0.9, 1.1 - 0.2 * u.z);
                if i == 3 {
                    joint.scale.x = -joint.scale.x;
                }
            }
            s.add(parent, joint).expect("parents first");
        }
        let mut problem = BodyProblem::new(&s);
        problem.movable = vec![true; s.len()];
        problem.floating_root = case % 4 < 2;
        for (k, joint) in [9, 7, 5].into_iter().enumerate() {
            let goal = Goal::position(joint, Vec3::new(0.3, 1.0, 0.2)).with_offset(r(&mut runner) * 0.2);
            problem.goals.push(if similar && k == 1 {
                goal.with_orientation(Quat::from_rotation_y(0.4), 1.0)
            } else {
                goal
            });
        }
        if similar {
            problem.goals.push(Goal::orientation(4, Quat::from_rotation_x(-0.3)));
        }
        let settings = BodySettings::default();
        let mut solver = BodySolver::new();
        let (unknowns, blocks, jac, reach) =
            solver.jacobian_for_test(&mut s, &problem, &settings).expect("a valid problem");
        let n = unknowns.len();
        let reach = f64::from(reach);
        let at = daffine(s.placement);
        let world = skeleton_fk_f64(&s, at, usize::MAX, 0, 0.0);
        let h = 1e-6;
        for (k, &(joint, axis)) in unknowns.iter().enumerate() {
            // The world frames with unknown k moved by ±h.
            let moved = |sign: f64| -> Vec<DAffine3> {
                let d = sign * h;
                match axis {
                    0..3 => skeleton_fk_f64(&s, at, joint, usize::from(axis), d),
                    // The root's translation, in units of the reach.
                    3..6 => {
                        let shift = DVec3::AXES[usize::from(axis - 3)] * (d * reach);
                        skeleton_fk_f64(&s, DAffine3::from_translation(shift) * at, usize::MAX, 0, 0.0)
                    }
                    // The root's rotation about a world axis through joint 0's pivot.
                    _ => {
                        let pivot = world[0].translation;
                        let turn = DAffine3::from_translation(pivot)
                            * DAffine3::from_axis_angle(DVec3::AXES[usize::from(axis - 6)], d)
                            * DAffine3::from_translation(-pivot);
                        skeleton_fk_f64(&s, turn * at, usize::MAX, 0, 0.0)
                    }
                }
            };
            let (plus, minus) = (moved(1.0), moved(-1.0));
            for (b, &(g, kind)) in blocks.iter().enumerate() {
                let goal = &problem.goals[g];
                let column =
                    DVec3::new(jac[3 * b * n + k], jac[(3 * b + 1) * n + k], jac[(3 * b + 2) * n + k]);
                let (fd, what) = match kind {
                    0 => {
                        let point = |w: &[DAffine3]| w[goal.joint].transform_point3(goal.offset.as_dvec3());
                        ((point(&plus) - point(&minus)) / (2.0 * h) * f64::from(goal.weight), "position")
                    }
                    2 => {
                        let omega =
                            angular_velocity(&plus[goal.joint], &minus[goal.joint], &world[goal.joint], h);
                        (omega * f64::from(goal.rotation_weight) * reach, "orientation")
                    }
                    _ => unreachable!("no aim or pole goal here"),
                };
                let scale = fd.length().max(0.01 * reach);
                assert!(
                    (column - fd).length() <= 1e-3 * scale,
                    "case {case}, goal {g} {what} column of joint {joint} unknown {axis}: {column:?} vs finite difference {fd:?}"
                );
                columns += 1;
            }
        }
    }
    println!("full-body Jacobian: {columns} columns checked");
}

#[test]
fn pinned_start_keeps_its_world_pose() {
    let (skeleton, _, left, right) = upper_body();
    let mut solver = Solver::new();
    let mut runner = TestRunner::deterministic();
    let u = prop::array::uniform3(0.0f32..1.0);
    let mut reached = 0;
    for _ in 0..100 {
        let mut s = skeleton.clone();
        let before = s.world_transforms();
        let mut sc = s.chain(left, right, Vec3::ZERO).expect("connected");
        // A reachable target: FK of random in-limit angles of the pinned chain.
        let mut posed = sc.chain.clone();
        for link in &mut posed.links {
            let j = &mut link.joint;
            let r = Vec3::from(sample(&u, &mut runner));
            j.angles = j.min.max(Vec3::splat(-1.5))
                + (j.max.min(Vec3::splat(1.5)) - j.min.max(Vec3::splat(-1.5))) * r;
        }
        let target = posed.effector_position();
        let report = solver.solve(&mut sc.chain, target, &SolveSettings::default()).expect("valid");
        s.apply(&sc);
        let after = s.world_transforms();
        let reach = report.reach;
        let moved = after[left].translation.distance(before[left].translation);
        assert!(moved < 1e-5 * reach, "start moved {moved} (reach {reach})");
        let turned = (0..3)
            .map(|c| (after[left].matrix3.col(c) - before[left].matrix3.col(c)).length())
            .fold(0.0, f32::max);
        assert!(turned < 1e-5, "start turned: its axes moved by {turned}");
        let end = Vec3::from(after[right].translation);
        assert!(
            (end.distance(target) - report.error).abs() < 1e-4 * reach,
            "the skeleton's end matches the chain's"
        );
        if report.reached {
            reached += 1;
        }
    }
    assert!(reached >= 97, "pinned chains reached only {reached}/100");
}

/// A pinned chain applied with every angle as it was (a solve that started at its target)
/// leaves the placement bit for bit: recomputed from the start's pose it differs by rounding,
/// and a still scene re-placed every frame would creep by that.
#[test]
fn a_pinned_chain_that_did_not_move_keeps_the_placement() {
    let (skeleton, _, left, right) = upper_body();
    let mut runner = TestRunner::deterministic();
    let u = prop::array::uniform3(-1.0f32..1.0);
    for case in 0..50 {
        let mut s = skeleton.clone();
        for joint in s.joints_mut() {
            let a = Vec3::from(sample(&u, &mut runner));
            joint.angles =
                Vec3::from_array(core::array::from_fn(|i| if joint.dof.has(i) { a[i] } else { 0.0 }));
        }
        let turn = Quat::from_rotation_y(case as f32 * 0.1);
        s.placement = Affine3A::from_rotation_translation(turn, Vec3::new(1e3, 0.3, -2.0));
        let placement = s.placement;
        let sc = s.chain(left, right, Vec3::ZERO).expect("connected");
        s.apply(&sc);
        assert_eq!(s.placement, placement, "case {case}: no angle changed, the placement is kept");
        // An angle changed: re-placed so that the start stays where the chain was based.
        let mut moved = sc.clone();
        let link =
            moved.chain.links.iter_mut().find(|l| l.joint.dof.has(0)).expect("a joint turning about x");
        link.joint.angles.x += 0.1;
        let mut turned = s.clone();
        turned.apply(&moved);
        assert_ne!(turned.placement, placement, "case {case}: an angle changed, the skeleton is re-placed");
        let start = turned.world_transform(left);
        assert!(start.translation.distance(sc.chain.base.translation) < 1e-3, "case {case}: the start stays");
        assert!(
            start.matrix3.abs_diff_eq(sc.chain.base.matrix3, 1e-5),
            "case {case}: the start keeps its axes"
        );
        // A base set after the chain was built, no angle changed: the start is put there.
        let mut rebased = sc.clone();
        rebased.chain.base = Affine3A::from_translation(Vec3::new(0.0, 0.5, 0.25)) * sc.chain.base;
        let mut shifted = s.clone();
        shifted.apply(&rebased);
        let start = shifted.world_transform(left);
        assert!(
            start.translation.distance(rebased.chain.base.translation) < 1e-3,
            "case {case}: a new base moves the skeleton"
        );
    }
}

/// The classic study of `step` and `epsilon` on a three-joint planar arm: prints the table that
/// README shows, and checks what it teaches.
#[test]
fn step_and_epsilon_study() {
    let steps = [0.1f32, 0.5, 1.0, 2.0, 2.5];
    let epsilons = [1e-1f32, 1e-2, 1e-3];
    let target = Vec3::new(1.2, 1.6, 0.0);
    let mut table = Vec::new();
    println!("| step | epsilon | iterations | final error | reached |");
    println!("|---:|---:|---:|---:|:---:|");
    for &step in &steps {
        for &eps in &epsilons {
            let mut chain = Chain::new(Affine3A::IDENTITY)
                .with_joint(Joint::new(Vec3::ZERO, Dof::Z))
                .with_joint(Joint::new(Vec3::X, Dof::Z))
                .with_joint(Joint::new(Vec3::X, Dof::Z))
                .with_joint(Joint::fixed(Vec3::X));
            let settings = SolveSettings {
                method: Method::pseudo_inverse(),
                step,
                epsilon: Tolerance::Absolute(eps),
                max_iterations: 100,
                max_angle_step: core::f32::consts::PI,
                stall_iterations: 100,
                ..SolveSettings::default()
            };
            let r = solve(&mut chain, target, &settings).expect("valid chain");
            println!(
                "| {step} | {eps:e} | {} | {:.2e} | {} |",
                r.iterations,
                r.error,
                if r.reached { "yes" } else { "no" }
            );
            table.push((step, eps, r));
        }
    }
    let get = |s: f32, e: f32| &table.iter().find(|(a, b, _)| *a == s && *b == e).expect("in table").2;
    for &eps in &epsilons {
        // Step 1 is the full Gauss-Newton step: fastest.
        assert!(get(1.0, eps).reached, "step 1 reaches {eps}");
        assert!(get(1.0, eps).iterations <= get(0.5, eps).iterations, "step 1 beats 0.5 at {eps}");
        assert!(get(0.5, eps).iterations < get(0.1, eps).iterations, "step 0.5 beats 0.1 at {eps}");
        // Beyond 2 the update overshoots by more than it corrects and never settles.
        assert!(!get(2.5, eps).reached, "step 2.5 must not converge at {eps}");
    }
    for &step in &[0.5f32, 1.0] {
        assert!(
            get(step, 1e-1).iterations <= get(step, 1e-2).iterations
                && get(step, 1e-2).iterations <= get(step, 1e-3).iterations,
            "a tighter epsilon needs at least as many iterations (step {step})"
        );
    }
}

#[test]
fn glam_vec3_is_bevy_vec3() {
    use bevy::math::Vec3 as BevyVec3;
    fn same(v: BevyVec3) -> Vec3 {
        v
    }
    assert_eq!(same(Vec3::X), Vec3::X, "bevy and the solver share glam");
}

#[test]
fn locked_angles_keep_their_values_and_turn_the_chain() {
    // Angles that are not free, or free but locked by an infinite stiffness, keep their non-zero
    // values and still turn the chain: the solver's kinematics must agree with the chain's.
    let mut chain = Chain::new(Affine3A::IDENTITY)
        .with_joint(
            Joint::new(Vec3::ZERO, Dof::XZ).with_euler(EulerRot::YXZ).with_angles(Vec3::new(0.3, 0.7, -0.2)),
        )
        .with_joint(Joint::new(Vec3::X * 0.5, Dof::XYZ).with_angles(Vec3::new(0.0, 0.4, 0.0)))
        .with_joint(Joint::new(Vec3::X * 0.4, Dof::Y).with_angles(Vec3::new(0.5, 0.0, 0.9)))
        .with_effector(Vec3::X * 0.2);
    // Locked by stiffness, and out of its limits: the solve clamps it and keeps it there.
    chain.links[1].joint.stiffness.y = f32::INFINITY;
    chain.links[1].joint.min.y = -0.2;
    chain.links[1].joint.max.y = 0.2;

    // The Jacobian (every free angle, the stiff one included) against finite differences of
    // the independent f64 forward kinematics.
    check_jacobian(&chain);

    let mut posed = chain.clone();
    posed.links[0].joint.angles.x = -0.4;
    posed.links[0].joint.angles.z = 0.6;
    posed.links[1].joint.angles.y = 0.2;
    posed.links[1].joint.angles.z = -0.5;
    posed.links[2].joint.angles.y = 0.8;
    let target = posed.effector_position();
    let report = solve(&mut chain, target, &SolveSettings::default()).expect("valid chain");
    assert!(report.reached, "{report:?}");
    let error = chain.effector_position().distance(target);
    assert!(
        error <= report.epsilon * 1.01,
        "the chain's own kinematics give {error}, the report {}",
        report.error
    );
    assert_eq!(chain.links[0].joint.angles.y, 0.7, "locked angle kept");
    assert_eq!(chain.links[1].joint.angles.y, 0.2, "stiff angle clamped into its limits and kept");
    assert_eq!(
        (chain.links[2].joint.angles.x, chain.links[2].joint.angles.z),
        (0.5, 0.9),
        "locked angles kept"
    );
}

#[test]
fn an_error_found_after_the_first_pass_leaves_the_chain_untouched() {
    // The start pose is out of its limits (a solve would clamp it) and the elbow sits on the
    // hand, which only the first forward pass finds out.
    let mut chain = arm();
    chain.links[2].joint.translation = Vec3::ZERO;
    chain.links[0].joint.max = Vec3::splat(0.5);
    chain.links[0].joint.angles = Vec3::new(1.0, -0.3, 2.0);
    expect_error(chain, Vec3::ONE, SolveError::ZeroLengthBone { link: 1 });
}

// ---------------------------------------------------------------------------------------------
// Batches

/// Runs `solve_batch` on copies of the chains, then `Solver::solve` on each chain alone.
/// Returns (batch chains, batch reports, single chains, single reports).
#[expect(clippy::type_complexity, reason = "a test helper returning both runs")]
fn batch_and_single(
    jobs: &[(Chain, Vec3)],
    settings: &SolveSettings,
) -> (Vec<Chain>, Vec<Result<SolveReport, SolveError>>, Vec<Chain>, Vec<Result<SolveReport, SolveError>>) {
    batch_and_single_counted(jobs, settings).0
}

/// [`batch_and_single`], and the number of solves that ran in the batch's SIMD lanes.
#[expect(clippy::type_complexity, reason = "a test helper returning both runs")]
fn batch_and_single_counted(
    jobs: &[(Chain, Vec3)],
    settings: &SolveSettings,
) -> (
    (Vec<Chain>, Vec<Result<SolveReport, SolveError>>, Vec<Chain>, Vec<Result<SolveReport, SolveError>>),
    usize,
) {
    let mut batched: Vec<Chain> = jobs.iter().map(|(c, _)| c.clone()).collect();
    let mut reports = Vec::new();
    let mut solver = Solver::new();
    solver.solve_batch(batched.iter_mut().zip(jobs.iter().map(|j| j.1)), settings, &mut reports);
    assert_eq!(reports.len(), jobs.len(), "one report per chain");
    let mut single = Solver::new();
    let mut alone: Vec<Chain> = jobs.iter().map(|(c, _)| c.clone()).collect();
    let expected = alone.iter_mut().zip(jobs).map(|(c, (_, t))| single.solve(c, *t, settings)).collect();
    ((batched, reports, alone, expected), solver.batch.lane_solves)
}

#[test]
fn batches_of_characters_standing_anywhere_give_bit_for_bit_the_single_solves() {
    // One rig, one start pose, bases moved anywhere (up to 50 km out) but not turned: the reach,
    // computed relative to each base, is the same bit for bit, so every lane gets exactly the
    // single solve's result, wherever its character stands.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=10, false);
    let mut rng = 0x2545_f491_u32;
    let mut next = move || {
        rng ^= rng << 13;
        rng ^= rng >> 17;
        rng ^= rng << 5;
        (rng as f32 / u32::MAX as f32) * 2.0 - 1.0
    };
    for _ in 0..10 {
        let case = sample(&strategy, &mut runner);
        let target = case.target();
        let jobs: Vec<(Chain, Vec3)> = (0..24)
            .map(|k| {
                let mut chain = case.chain.clone();
                let scale = [1.0, 1.0e3, 5.0e4][k % 3];
                let offset = Vec3::new(next(), next(), next()) * scale;
                chain.base.translation += glam::Vec3A::from(offset);
                (chain, target + offset)
            })
            .collect();
        let (batched, reports, alone, expected) = batch_and_single(&jobs, &SolveSettings::default());
        assert_eq!(reports, expected);
        assert_eq!(batched, alone);
    }
}

/// Jobs for one batch of `chain`: `reachable` targets made by its forward kinematics in the
/// poses of other random cases, then `beyond` of them pushed out to three times the reach. A
/// locked angle (infinite stiffness) keeps its value in those poses.
fn batch_jobs(
    chain: &Chain,
    strategy: &impl Strategy<Value = Case>,
    runner: &mut TestRunner,
    reachable: usize,
    beyond: usize,
) -> Vec<(Chain, Vec3)> {
    (0..reachable + beyond)
        .map(|k| {
            let mut other = sample(strategy, runner);
            other.chain = chain.clone();
            other.pose.resize(chain.links.len(), Vec3::ZERO);
            for (pose, link) in other.pose.iter_mut().zip(&chain.links) {
                for axis in 0..3 {
                    if link.joint.stiffness[axis] == f32::INFINITY {
                        pose[axis] = link.joint.angles[axis];
                    }
                }
            }
            let mut target = other.target();
            if k >= reachable {
                target *= 3.0 * chain.reach() / target.length().max(1e-3);
            }
            (chain.clone(), target)
        })
        .collect()
}

#[test]
fn batches_give_bit_for_bit_the_single_solves() {
    // Random rigs (2-12 joints, random DOF masks, limits, Euler orders, rest rotations), each
    // with 23 reachable targets and 3 beyond reach, the same start pose: one batch per rig.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=12, false);
    let mut lanes_used = 0;
    for rig in 0..40 {
        let case = sample(&strategy, &mut runner);
        let jobs = batch_jobs(&case.chain, &strategy, &mut runner, 23, 3);
        let settings = if rig % 2 == 0 {
            SolveSettings::default()
        } else {
            SolveSettings::default().with_recorded_errors(true)
        };
        let ((batched, reports, alone, expected), lanes) = batch_and_single_counted(&jobs, &settings);
        for k in 0..jobs.len() {
            assert_eq!(reports[k], expected[k], "rig {rig}, job {k}: report");
            assert_eq!(batched[k], alone[k], "rig {rig}, job {k}: angles");
        }
        lanes_used += lanes;
    }
    assert!(lanes_used > 900, "the lanes ran ({lanes_used} of 1,040 solves)");
}

#[test]
fn batches_with_a_rest_pose_pull_give_bit_for_bit_the_single_solves() {
    // As above, with a rest-pose pull of each strength (weak, the examples' 0.05, strong, and
    // one that saturates the gain), with and without limits: the lanes take the pull's steps,
    // its cuts and its settling exactly as single solves do.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=12, false);
    let (mut lanes_used, mut total, mut reached, mut pulled) = (0, 0, 0, 0);
    for rig in 0..32 {
        let case = sample(&strategy, &mut runner);
        let jobs = batch_jobs(&case.chain, &strategy, &mut runner, 21, 3);
        let rest_weight = [0.01, 0.05, 0.3, 2.0][rig % 4];
        let mut settings = SolveSettings::default()
            .with_rest_weight(rest_weight)
            .with_limits(rig % 8 != 7)
            .with_recorded_errors(rig % 3 == 0);
        if rig % 5 == 4 {
            // No damping: `f32_damping` declines every step, so each lane is solved in f64
            // one by one (`damped_solve`), then takes the pull in the lanes.
            settings = settings.with_method(Method::DampedLeastSquares { lambda: 0.0 });
        }
        let ((batched, reports, alone, expected), lanes) = batch_and_single_counted(&jobs, &settings);
        for k in 0..jobs.len() {
            assert_eq!(reports[k], expected[k], "rig {rig}, job {k}: report");
            assert_eq!(batched[k], alone[k], "rig {rig}, job {k}: angles");
        }
        lanes_used += lanes;
        total += jobs.len();
        reached += reports.iter().filter(|r| r.as_ref().is_ok_and(|r| r.reached)).count();
        // The pull is at work: the same batch without it ends elsewhere.
        let ((unpulled, ..), _) = batch_and_single_counted(&jobs, &settings.with_rest_weight(0.0));
        pulled += batched.iter().zip(&unpulled).filter(|(a, b)| a != b).count();
    }
    println!(
        "rest-pose pull in the lanes: {lanes_used} of {total} solves in the lanes, {reached} reached, \
         {pulled} ended elsewhere than without the pull"
    );
    assert!(lanes_used > total * 9 / 10, "the lanes ran ({lanes_used} of {total} solves)");
    assert!(reached > total / 2, "the solves reached ({reached} of {total})");
    assert!(pulled > total * 3 / 4, "the pull changed the poses ({pulled} of {total})");
}

/// As [`batches_give_bit_for_bit_the_single_solves`], on rigs with what the random chains there
/// lack: reversed (pinned) links, joint scales (uniform, and on one rig in four non-uniform:
/// the general path), axis frames, angles locked by an infinite stiffness, and the solve
/// without limits; targets reachable and beyond reach (restarts).
#[test]
fn batches_of_rigs_with_reversed_links_scales_frames_and_locked_angles_give_the_single_solves() {
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=9, false);
    let mut solved = 0;
    for rig in 0..24 {
        let mut case = sample(&strategy, &mut runner);
        for (i, link) in case.chain.links.iter_mut().enumerate() {
            let j = &mut link.joint;
            if i % 3 == 1 {
                link.direction = LinkDirection::Reversed;
            }
            if i % 2 == 0 {
                let s = 0.5 + 0.25 * (i % 5) as f32;
                j.scale = if rig % 4 == 3 { Vec3::new(s, 1.0, 1.3) } else { Vec3::splat(s) };
            }
            if i % 3 == 2 {
                j.frame = Quat::from_euler(EulerRot::ZXY, 0.3 * i as f32, -0.7, 1.1).normalize();
            }
            if i % 4 == 0 && j.dof.has(0) && j.dof.count() > 1 {
                j.stiffness.x = f32::INFINITY;
                j.angles.x = 0.2;
            }
        }
        let settings = SolveSettings::default().with_limits(rig % 3 != 0);
        let jobs = batch_jobs(&case.chain, &strategy, &mut runner, 10, 2);
        let (batched, reports, alone, expected) = batch_and_single(&jobs, &settings);
        for k in 0..jobs.len() {
            assert_eq!(reports[k], expected[k], "rig {rig}, job {k}: report");
            assert_eq!(format!("{:?}", batched[k]), format!("{:?}", alone[k]), "rig {rig}, job {k}: angles");
        }
        solved += reports.iter().filter(|r| r.as_ref().is_ok_and(|r| r.reached)).count();
    }
    // (The targets come from other random poses, not all within this rig's limits: what counts
    // is that many solves took steps and reached, 163 of 288 when written.)
    assert!(solved > 120, "the batches solved ({solved} of 288 reached)");
}

#[test]
fn batches_of_one_rig_posed_anywhere_reach_like_single_solves() {
    // One rig, many characters: random start poses, bases turned and moved (as characters in a
    // crowd), targets reachable from each.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(3..=10, false);
    let case = sample(&strategy, &mut runner);
    let turn = prop::array::uniform3(-3.0f32..3.0);
    let mut jobs = Vec::new();
    for _ in 0..300 {
        let mut chain = case.chain.clone();
        let t = sample(&turn, &mut runner);
        chain.base = Affine3A::from_rotation_translation(
            Quat::from_euler(EulerRot::XYZ, t[0], t[1], t[2]),
            Vec3::from(t) * 2.0,
        );
        let start = sample(&strategy, &mut runner);
        let mut pose = start.pose;
        pose.resize(chain.links.len(), Vec3::ZERO);
        // Start angles within limits on the free axes, zero on the others.
        for (link, angles) in chain.links.iter_mut().zip(&pose) {
            for axis in 0..3 {
                if link.joint.dof.has(axis) {
                    link.joint.angles[axis] = angles[axis].clamp(link.joint.min[axis], link.joint.max[axis]);
                }
            }
        }
        let mut goal = case.clone();
        goal.chain.base = chain.base;
        jobs.push((chain, goal.target()));
    }
    let settings = SolveSettings::default();
    let (batched, reports, _, expected) = batch_and_single(&jobs, &settings);
    let (mut reached, mut reached_alone) = (0, 0);
    for ((chain, report), ((_, target), alone)) in
        batched.iter().zip(&reports).zip(jobs.iter().zip(&expected))
    {
        let report = report.as_ref().expect("valid chain");
        assert!(within_limits(chain) && all_finite(chain), "angles within limits and finite");
        let err = chain.effector_position().distance(*target);
        assert!((err - report.error).abs() <= 1e-4 * report.reach, "report error {} vs {err}", report.error);
        assert!(
            (report.reach - alone.as_ref().expect("valid").reach).abs() <= 1e-5 * report.reach,
            "same reach"
        );
        reached += usize::from(report.reached);
        reached_alone += usize::from(alone.as_ref().is_ok_and(|r| r.reached));
    }
    assert!(reached >= 297, "batch reached {reached}/300");
    assert!(reached + 3 >= reached_alone, "batch {reached} vs single {reached_alone}");
}

#[test]
fn batches_report_bad_input_like_single_solves() {
    let good = arm();
    let target = Vec3::new(0.3, 0.4, 0.1);
    let mut bad_limits = arm();
    bad_limits.links[1].joint.min.z = 1.0;
    bad_limits.links[1].joint.max.z = -1.0;
    let mut nan_angle = arm();
    nan_angle.links[0].joint.angles.x = f32::NAN;
    let mut other_rig = arm();
    other_rig.links[1].joint.translation.x *= 1.5;
    let mut sheared = arm();
    sheared.base = Affine3A::from_scale(Vec3::new(1.0, 2.0, 1.0));
    let mut scaled = arm();
    scaled.base = Affine3A::from_scale(Vec3::splat(2.0));
    let jobs = vec![
        (bad_limits.clone(), target),
        (Chain::new(Affine3A::IDENTITY), target),
        (good.clone(), target),
        (good.clone(), Vec3::NAN),
        (nan_angle, target),
        (other_rig, target),
        (sheared, target),
        (scaled, target),
        (bad_limits, target),
        (good.clone(), target * 10.0),
        (good, -target),
    ];
    for settings in [
        SolveSettings::default(),
        SolveSettings::default().with_method(Method::pseudo_inverse()),
        SolveSettings::default().with_rest_weight(0.1),
        SolveSettings::default().with_max_iterations(0),
        SolveSettings::default().with_step(-1.0),
    ] {
        let (batched, reports, alone, expected) = batch_and_single(&jobs, &settings);
        for k in 0..jobs.len() {
            assert_eq!(reports[k], expected[k], "job {k}, {settings:?}");
            // (Compared as text: a NaN angle left as it was is not equal to itself.)
            assert_eq!(
                format!("{:?}", batched[k]),
                format!("{:?}", alone[k]),
                "job {k}, {settings:?}: angles"
            );
        }
    }
    // Lanes whose first forward pass overflows (a finite but huge base): as single solves, an
    // error and the chain left alone, and the lane goes on with the next chain.
    let mut big = arm();
    big.base = Affine3A::from_scale(Vec3::splat(1e37));
    let mut huge = big.clone();
    huge.base.translation = glam::Vec3A::splat(3.39e38);
    let jobs =
        vec![(big.clone(), target * 1e37), (huge.clone(), target), (huge, target), (big, -target * 1e37)];
    let (batched, reports, alone, expected) = batch_and_single(&jobs, &SolveSettings::default());
    assert_eq!(reports[1], Err(SolveError::NonFiniteBase), "overflowing base");
    for k in 0..jobs.len() {
        assert_eq!(reports[k], expected[k], "huge bases, job {k}");
        assert_eq!(format!("{:?}", batched[k]), format!("{:?}", alone[k]), "huge bases, job {k}: angles");
    }
    let mut reports = vec![Ok::<SolveReport, SolveError>(
        solve(&mut arm(), target, &SolveSettings::default()).expect("valid"),
    )];
    Solver::new().solve_batch(core::iter::empty(), &SolveSettings::default(), &mut reports);
    assert!(reports.is_empty(), "an empty batch clears the reports");
}

/// A target beyond reach of `chain` and its floor (the least error any pose can have): from the
/// first free joint's pivot (the origin of the frame after its link), from 1.2 reaches out for
/// case 0 to 4.2 for case `cases`, in a direction that turns with the case.
fn beyond_reach(chain: &Chain, case: usize, cases: usize) -> (Vec3, f32) {
    let reach = chain.reach();
    let first = chain.links.iter().position(|l| !l.joint.dof.is_none()).expect("a free joint");
    let mut frames = Vec::new();
    chain.frames(&mut frames);
    let pivot = Vec3::from(frames[first + 1].translation);
    let direction = Vec3::new(0.3, 1.0, -0.5 + case as f32 / cases as f32).normalize();
    let target = pivot + direction * reach * (1.2 + case as f32 / (cases as f32 / 3.0));
    (target, target.distance(pivot) - reach)
}

/// A target beyond reach has a floor no pose goes below: the distance from the first free pivot
/// to it less the reach. Within epsilon of it the solve stops (`OutOfReach`) instead of crawling
/// on towards the straight, singular pose; the floor is never undercut, and limits that keep a
/// chain from it leave the other stops to end the solve. (Before, with damped least squares, the
/// 300 ball-jointed chains below took a median 39 iterations and a 95th percentile of 73.)
#[test]
fn a_target_beyond_reach_stops_within_epsilon_of_the_floor() {
    let mut solver = Solver::new();
    for (unlimited_ball, method) in [
        (true, Method::damped_least_squares()),
        (true, Method::pseudo_inverse()),
        (true, Method::selectively_damped()),
        (false, Method::damped_least_squares()),
    ] {
        let mut runner = TestRunner::deterministic();
        let strategy = case_strategy(2..=12, unlimited_ball);
        let settings = SolveSettings::default().with_method(method);
        let (mut at_floor, mut iterations) = (0, Vec::new());
        for case in 0..300 {
            let case_chain = sample(&strategy, &mut runner).chain;
            let reach = case_chain.reach();
            let (target, floor) = beyond_reach(&case_chain, case, 300);
            let mut chain = case_chain.clone();
            let report = solver.solve(&mut chain, target, &settings).expect("valid chain");
            let measured = chain.effector_position().distance(target);
            assert!(
                measured >= floor - 1e-5 * reach,
                "{method:?}, case {case}: {measured} below the floor {floor}"
            );
            assert!(!report.reached, "{method:?}, case {case}: reached beyond reach");
            if report.stop == StopReason::OutOfReach {
                assert!(
                    report.error <= floor + report.epsilon * (1.0 + 1e-4),
                    "{method:?}, case {case}: stopped at {} with the floor at {floor}",
                    report.error
                );
                at_floor += 1;
            }
            iterations.push(report.iterations);
            // The batch takes the same decisions.
            let mut batched = [case_chain.clone(), case_chain.clone(), case_chain.clone(), case_chain];
            let mut reports = Vec::new();
            solver.solve_batch(batched.iter_mut().map(|c| (c, target)), &settings, &mut reports);
            for r in &reports {
                assert_eq!(r.as_ref().expect("valid chain"), &report, "{method:?}, case {case}: batch");
            }
        }
        iterations.sort_unstable();
        println!(
            "beyond reach, ball joints {unlimited_ball}, {method:?}: {at_floor} of 300 within epsilon of the \
             floor, median {} iterations, p95 {}",
            iterations[150], iterations[285]
        );
        if unlimited_ball && matches!(method, Method::DampedLeastSquares { .. }) {
            assert!(at_floor >= 250, "only {at_floor} of 300 came within epsilon of the floor");
        }
    }
}

/// Beyond reach, with a rest-pose pull (damped least squares): at the floor a pulled step that
/// makes the error grow is the pull's second-order drift, which the task can no longer take
/// back. It is undone and the solve stops there (`OutOfReach`), so that a solve from its own
/// result, as in a scene that stands still, takes one iteration. Before, every such solve
/// raised the damping three times and cut the pull three times, each a rejected step, and
/// returned the same pose: on the fifth solve from the first result 8 iterations (median over
/// 200 chains, p95 12; now 1 and 1). The pose stays nearer the rest pose than without the pull
/// (mean Σθ² 20.43 against 21.84; before, 20.76), and the first solve is shorter (median 38
/// iterations, p95 88; before, 45 and 100).
#[test]
fn a_pull_at_the_floor_settles_beyond_reach() {
    let mut solver = Solver::new();
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=12, true);
    let pulled = SolveSettings::default().with_rest_weight(0.05);
    let (mut first, mut later) = (Vec::new(), Vec::new());
    let (mut norm_pulled, mut norm_free) = (0.0f64, 0.0f64);
    let norm = |chain: &Chain| chain.angles().map(|a| f64::from(a.length_squared())).sum::<f64>();
    for case in 0..200 {
        let case_chain = sample(&strategy, &mut runner).chain;
        let reach = case_chain.reach();
        let (target, floor) = beyond_reach(&case_chain, case, 200);
        let mut chain = case_chain.clone();
        first.push(solver.solve(&mut chain, target, &pulled).expect("valid chain").iterations);
        let mut report = None;
        for frame in 1..=5 {
            let before = chain.clone();
            let r = solver.solve(&mut chain, target, &pulled).expect("valid chain");
            assert!(
                r.error <= before.effector_position().distance(target) + 1e-6 * reach,
                "case {case}: a solve from its own result ended worse: {r:?}"
            );
            if frame == 5 {
                later.push(r.iterations);
            }
            report = Some(r);
        }
        let report = report.expect("five solves");
        if report.stop == StopReason::OutOfReach {
            assert!(report.error <= floor + report.epsilon * (1.0 + 1e-4), "case {case}: {report:?}");
        }
        norm_pulled += norm(&chain);
        let mut free = case_chain;
        solver.solve(&mut free, target, &SolveSettings::default()).expect("valid chain");
        norm_free += norm(&free);
    }
    first.sort_unstable();
    later.sort_unstable();
    let (median, p95) = (later[later.len() / 2], later[later.len() * 95 / 100]);
    println!(
        "beyond reach with a pull of 0.05, 200 chains: first solve median {} iterations, p95 {}; \
         the fifth solve from its result median {median}, p95 {p95}, max {}; mean sum of squared angles {:.2} \
         (without the pull {:.2})",
        first[100],
        first[190],
        later[later.len() - 1],
        norm_pulled / 200.0,
        norm_free / 200.0
    );
    assert!(median <= 1 && p95 <= 2, "a settled pose beyond reach took a median {median}, p95 {p95}");
    assert!(norm_pulled < norm_free, "the pull must keep the pose nearer rest: {norm_pulled} vs {norm_free}");
}

/// A target so far that the square of its distance overflows f32 (2e19 from the base): the
/// error is that distance, not infinity, and the chain turns towards it exactly as towards one
/// at 1e19 in the same direction, one at a time and in a batch alike (both stop as stalled
/// after 12 iterations: at that distance f32 cannot tell the error's progress). Before, the
/// error was infinite and its step's aim (`max_error_step` over the error) zero: the chain did
/// not move.
#[test]
fn a_target_whose_squared_distance_overflows_is_stretched_for() {
    let mut bent = arm();
    bent.links[0].joint.angles = Vec3::new(0.2, 0.5, 1.0);
    bent.links[1].joint.angles.z = 1.2;
    let before = bent.effector_position();
    let targets = [Vec3::new(2e19, 0.0, 0.0), Vec3::new(-3e38, 1e38, 0.0), Vec3::new(1e19, 0.0, 0.0)];
    let jobs: Vec<(Chain, Vec3)> = targets.iter().map(|&t| (bent.clone(), t)).collect();
    let (batched, reports, alone, expected) = batch_and_single(&jobs, &SolveSettings::default());
    for (k, &target) in targets.iter().enumerate() {
        assert_eq!(reports[k], expected[k], "target {target}: batch and single alike");
        assert_eq!(format!("{:?}", batched[k]), format!("{:?}", alone[k]), "target {target}: angles");
        let report = reports[k].clone().expect("a finite target is valid");
        let end = alone[k].effector_position();
        // (In f64: the f32 length of such a target overflows too.)
        let (t64, e64) = (target.as_dvec3(), end.as_dvec3());
        let toward = e64.normalize().dot(t64.normalize());
        let distance = t64.distance(e64);
        assert!(
            report.error.is_finite() && (f64::from(report.error) - distance).abs() <= 1e-6 * distance,
            "target {target}: the error is the distance: {report:?}"
        );
        assert!(
            report.iterations > 0 && toward > 0.9 && end.distance(before) > 0.1,
            "target {target}: the arm stretches for it ({toward} along it, from {before} to {end})"
        );
        assert!(all_finite(&alone[k]) && within_limits(&alone[k]), "target {target}: finite, within limits");
    }
    assert_eq!(format!("{:?}", alone[0]), format!("{:?}", alone[2]), "2e19 as 1e19");
}

#[test]
fn a_reused_preparation_gives_bit_for_bit_fresh_solves() {
    // One solver for a stream of chains: runs of the same rig (new start poses, bases turned,
    // moved, scaled, sheared, a NaN angle, a -0 for a 0, limits on and off, other settings),
    // interleaved with other rigs. Every report and angle must be what a fresh solver gives.
    let mut runner = TestRunner::deterministic();
    let strategy = case_strategy(2..=12, false);
    let turn = prop::array::uniform3(-3.0f32..3.0);
    let mut reused = Solver::new();
    let mut previous: Option<Case> = None;
    let mut solves = 0;
    for rig in 0..30 {
        let case = sample(&strategy, &mut runner);
        for k in 0..12 {
            let mut chain = case.chain.clone();
            let start = sample(&strategy, &mut runner);
            for (link, angles) in chain.links.iter_mut().zip(&start.pose) {
                for axis in (0..3).filter(|&axis| link.joint.dof.has(axis)) {
                    // Start angles partly outside the limits (clamped in with `use_limits`).
                    link.joint.angles[axis] = angles[axis] * 1.5;
                }
            }
            let t = sample(&turn, &mut runner);
            let rotation = Quat::from_euler(EulerRot::XYZ, t[0], t[1], t[2]);
            chain.base = match k % 6 {
                0 => Affine3A::IDENTITY,
                1 => Affine3A::from_rotation_translation(rotation, Vec3::from(t)),
                2 => Affine3A::from_scale_rotation_translation(Vec3::splat(0.01), rotation, Vec3::from(t)),
                3 => Affine3A::from_scale(Vec3::new(1.0, 2.0, 1.0)),
                _ => Affine3A::from_rotation_translation(rotation, Vec3::ZERO),
            };
            match k {
                7 => chain.links[0].joint.angles.x = f32::NAN,
                8 => chain.links[0].joint.translation.x = -0.0,
                _ => {}
            }
            let mut goal = case.clone();
            goal.chain.base = chain.base;
            let target = if k == 9 { goal.target() * 5.0 } else { goal.target() };
            let settings = match k {
                5 => SolveSettings::default().with_limits(false),
                6 => SolveSettings::default().with_method(Method::selectively_damped()),
                10 => SolveSettings::default().with_rest_weight(0.1),
                _ => SolveSettings::default(),
            };
            let mut jobs = vec![(chain, target, settings)];
            if let Some(other) = previous.as_ref().filter(|_| k == 4) {
                // Back to the previous rig and then to this one.
                jobs.insert(0, (other.chain.clone(), other.target(), SolveSettings::default()));
            }
            for (chain, target, settings) in jobs {
                let (mut a, mut b) = (chain.clone(), chain);
                let report = reused.solve(&mut a, target, &settings);
                let fresh = Solver::new().solve(&mut b, target, &settings);
                assert_eq!(report, fresh, "rig {rig}, chain {k}: report");
                // (Compared as text: a NaN angle left as it was is not equal to itself.)
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "rig {rig}, chain {k}: angles");
                solves += 1;
            }
        }
        previous = Some(case);
    }
    assert!(solves > 360, "{solves} solves");
}

#[test]
fn rest_pull_works_within_epsilon_and_settles() {
    // The plugin's case: an arm that already reaches its target, solved again every frame from
    // the last result with a rest-pose pull. Within epsilon the pull moves the arm in the null
    // space; its second-order drift grows the error a little (1e-7 m against an epsilon of
    // 6e-4 m), which the trust region must not take for a failed step (it used to undo the
    // pull four times per solve and leave the pose where it was).
    let mut chain = Chain::new(Affine3A::IDENTITY)
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
        .with_joint(Joint::new(Vec3::X * 0.3, Dof::Z))
        .with_joint(Joint::new(Vec3::X * 0.25, Dof::XYZ))
        .with_joint(Joint::fixed(Vec3::X * 0.08));
    for link in &mut chain.links {
        link.joint.angles = Vec3::new(0.5, -0.4, 0.7);
    }
    let target = Vec3::new(0.2, 0.35, 0.2);
    let plain = SolveSettings::default().with_epsilon(Tolerance::Absolute(1e-5));
    let first = solve(&mut chain, target, &plain).expect("valid chain");
    assert!(first.reached, "reaches without the pull: {first:?}");
    let norm = |c: &Chain| c.angles().map(|a| a.length_squared()).sum::<f32>();
    let unpulled = norm(&chain);

    let pulled = plain.with_rest_weight(0.05).with_recorded_errors(true);
    // Frame by frame, until a solve has nothing left to do (measured: 5 solves of 12, 14, 14, 14
    // and 19 iterations, then 0, each spending at most `settle_iterations` (32) within epsilon;
    // 12, 100, 12 and 39 before the pull's gain doubled within epsilon).
    let mut per_frame = Vec::new();
    let settled_after = (1..=20).find(|frame| {
        let warm = solve(&mut chain, target, &pulled).expect("valid chain");
        per_frame.push(warm.iterations);
        assert!(warm.reached, "frame {frame}: the pull keeps the target: {warm:?}");
        assert!(
            warm.errors.iter().all(|&e| e <= warm.epsilon),
            "frame {frame}: never leaves epsilon: {warm:?}"
        );
        warm.iterations == 0
    });
    println!("reached arm, rest pull: iterations per solve {per_frame:?}");
    assert!(settled_after.is_some(), "the pull settles within 20 solves");
    assert!(
        norm(&chain) < unpulled * 0.9,
        "within epsilon the pull must bring the pose closer to rest: {} vs {unpulled}",
        norm(&chain)
    );

    // Once the pull has settled, a solve from the result is reached at once and changes nothing
    // (the plugin then writes no transform).
    let settled = chain.clone();
    for frame in 1..=5 {
        let again = solve(&mut chain, target, &pulled).expect("valid chain");
        assert!(again.reached && again.iterations == 0, "frame {frame}: {again:?}");
        assert_eq!(chain.angles().collect::<Vec<_>>(), settled.angles().collect::<Vec<_>>(), "frame {frame}");
    }
}

/// `Chain::reach`, `link_lengths` and `jacobian` do not depend on where the chain stands: they
/// work relative to the base's origin, as a solve does (before, at 1e6 from the world's origin
/// the reach was 0.8% off and a Jacobian column 5%).
#[test]
fn chain_measures_are_the_same_far_from_the_origin() {
    let mut near = arm();
    near.links[0].joint.angles = Vec3::new(0.3, -0.4, 0.8);
    near.links[1].joint.angles.z = 0.9;
    for offset in [Vec3::new(5e4, -3.5e4, 1.5e4), Vec3::new(1e6, 2e5, -7e5)] {
        let mut far = near.clone();
        far.base.translation = offset.into();
        assert!((far.reach() - near.reach()).abs() <= 1e-6 * near.reach(), "reach at {offset}");
        for (a, b) in far.link_lengths().into_iter().zip(near.link_lengths()) {
            assert!((a - b).abs() <= 1e-6 * near.reach(), "link length at {offset}: {a} vs {b}");
        }
        for (a, b) in far.jacobian().into_iter().zip(near.jacobian()) {
            assert!(a.distance(b) <= 1e-6 * near.reach(), "Jacobian column at {offset}: {a} vs {b}");
        }
        let report =
            solve(&mut far, offset + Vec3::new(0.5, 0.8, 0.3), &SolveSettings::default()).expect("valid");
        assert_eq!(report.reach, near.reach(), "the reach a solve reports, at {offset}");
    }
}
