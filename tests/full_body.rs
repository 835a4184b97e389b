//! Full-body IK on the bundled humanoid's skeleton, through the public solver API: two hands
//! sharing a spine, a planted foot, orientation goals, pole hints and pins.
//!
//! The skeleton (34 joints, limits, stiffness) comes from the generator of
//! `assets/models/humanoid.glb`, so these are the joints the examples move. Rates are printed
//! (`cargo test --test full_body -- --nocapture`).

#[path = "../examples/support/humanoid_glb.rs"]
mod humanoid_glb;

use bevy_jacobian_ik::solver::{
    BodyError, BodyProblem, BodySettings, BodySolver, Dof, Goal, Joint, MAX_DEPTH, PathError, PoleHint,
    Priority, Skeleton, SolveSettings, Solver, Tolerance,
};
use glam::{Affine3A, Quat, Vec3};

/// The humanoid's skeleton as solver joints, and a name lookup.
fn humanoid() -> (Skeleton, impl Fn(&str) -> usize) {
    let specs = humanoid_glb::skeleton();
    (humanoid_glb::solver_skeleton(), move |name: &str| humanoid_glb::index(&specs, name))
}

/// Deterministic uniform numbers in [0, 1).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// Random angles within the limits for the movable joints, zero elsewhere.
fn random_pose(skeleton: &mut Skeleton, movable: &[bool], rng: &mut Rng) {
    for (joint, &m) in skeleton.joints_mut().iter_mut().zip(movable) {
        joint.angles = Vec3::ZERO;
        if !m {
            continue;
        }
        for axis in 0..3 {
            if joint.dof.has(axis) {
                joint.angles[axis] = joint.min[axis] + (joint.max[axis] - joint.min[axis]) * rng.next();
            }
        }
    }
}

fn rest_pose(skeleton: &mut Skeleton) {
    for joint in skeleton.joints_mut() {
        joint.angles = Vec3::ZERO;
    }
}

fn within_limits(skeleton: &Skeleton) -> bool {
    skeleton.joints().iter().all(|j| {
        (0..3).all(|a| !j.dof.has(a) || (j.angles[a] >= j.min[a] - 1e-5 && j.angles[a] <= j.max[a] + 1e-5))
    })
}

fn position(skeleton: &Skeleton, joint: usize) -> Vec3 {
    Vec3::from(skeleton.world_transform(joint).translation)
}

fn rotation(skeleton: &Skeleton, joint: usize) -> Quat {
    skeleton.world_transform(joint).to_scale_rotation_translation().1
}

/// Both hands from the spine: the skeleton, the problem (chains, no goals), the spine and the
/// two hands.
fn two_hands() -> (Skeleton, BodyProblem, [usize; 3]) {
    let (skeleton, index) = humanoid();
    let (spine, left, right) = (index("Spine"), index("LeftHand"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, spine, left).expect("connected");
    problem.add_chain(&skeleton, spine, right).expect("connected");
    (skeleton, problem, [spine, left, right])
}

/// Whether both hands are within `eps` of their targets.
fn hands_within(skeleton: &Skeleton, hands: [usize; 2], targets: [Vec3; 2], eps: f32) -> bool {
    hands.into_iter().zip(targets).all(|(hand, target)| position(skeleton, hand).distance(target) <= eps)
}

#[test]
fn two_hands_with_a_shared_spine_beat_sequential_chains() {
    let (mut skeleton, mut problem, [spine, left, right]) = two_hands();
    let movable = problem.movable.clone();
    let settings = BodySettings::default();
    let mut body = BodySolver::new();
    let mut single = Solver::new();
    let mut rng = Rng(7);
    let cases = 1000;
    let (mut joint_ok, mut sequential_ok, mut iterations) = (0, 0, Vec::new());
    for _ in 0..cases {
        random_pose(&mut skeleton, &movable, &mut rng);
        let targets = [position(&skeleton, left), position(&skeleton, right)];

        // Jointly.
        rest_pose(&mut skeleton);
        problem.goals.clear();
        problem.goals.push(Goal::position(left, targets[0]));
        problem.goals.push(Goal::position(right, targets[1]));
        let report = body.solve(&mut skeleton, &problem, &settings).expect("valid problem");
        assert!(within_limits(&skeleton), "limits hold");
        let eps = report.epsilon * 1.001;
        let both = hands_within(&skeleton, [left, right], targets, eps);
        assert_eq!(both, report.reached, "the report tells the truth: {report:?}");
        joint_ok += usize::from(both);
        iterations.push(report.iterations);

        // One chain after the other, same tolerance.
        rest_pose(&mut skeleton);
        for (end, target) in [(left, targets[0]), (right, targets[1])] {
            let mut chain = skeleton.chain(spine, end, Vec3::ZERO).expect("connected");
            let s = SolveSettings::default().with_epsilon(Tolerance::Absolute(report.epsilon));
            single.solve(&mut chain.chain, target, &s).expect("valid chain");
            skeleton.apply(&chain);
        }
        let both = hands_within(&skeleton, [left, right], targets, eps);
        sequential_ok += usize::from(both);
    }
    iterations.sort_unstable();
    let rate = |n: usize| 100.0 * n as f64 / cases as f64;
    println!(
        "two hands, shared spine, {cases} FK cases: joint solve {:.1}% (median {} iterations, p95 {}), \
         sequential chains {:.1}%",
        rate(joint_ok),
        iterations[cases / 2],
        iterations[cases * 95 / 100],
        rate(sequential_ok)
    );
    assert!(rate(joint_ok) >= 97.0, "joint solve reached {:.1}% < 97%", rate(joint_ok));
    assert!(joint_ok > sequential_ok, "joint solve must beat sequential chains");
}

/// Weights trade goals off only where they conflict: two hands whose targets the body can reach
/// together (a random pose's) are reached with the left hand weighted from 1 to f32's largest.
/// Beyond a ratio of about 30 some take more than the 100 iterations: the heavy goal's steps are
/// barely damped, and the light one closes in while the heavy one holds. (The regulariser of
/// the least-squares system used to be a fraction of its whole trace: one goal 10⁵ times
/// heavier than the other swamped the lighter one's rows, and from 10⁵ on most of these cases
/// reached neither hand.)
#[test]
fn goals_weighted_far_apart_that_do_not_conflict_are_reached() {
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let movable = problem.movable.clone();
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let mut rng = Rng(11);
    let weights = [1.0, 3.0, 10.0, 30.0, 1e2, 1e5, 1e10, 1e38];
    let mut reached = [0; 8];
    let cases = 40;
    for _ in 0..cases {
        random_pose(&mut skeleton, &movable, &mut rng);
        let targets = [position(&skeleton, left), position(&skeleton, right)];
        for (weight, reached) in weights.into_iter().zip(&mut reached) {
            rest_pose(&mut skeleton);
            problem.goals.clear();
            problem.goals.push(Goal::position(left, targets[0]).with_weight(weight));
            problem.goals.push(Goal::position(right, targets[1]));
            let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid problem");
            let both = hands_within(&skeleton, [left, right], targets, report.epsilon * 1.001);
            assert_eq!(both, report.reached, "the report tells the truth: {report:?}");
            *reached += usize::from(both);
        }
    }
    println!("two hands reached, of {cases}, with the left hand weighted {weights:?}: {reached:?}");
    for (weight, reached) in weights.into_iter().zip(reached) {
        let least = if weight <= 30.0 { cases - 1 } else { cases * 85 / 100 };
        assert!(reached >= least, "weight {weight:e}: {reached} of {cases} reached");
    }
}

/// Where goals conflict, their weights set the compromise, as the step weighs their rows: two
/// position goals on one hand end at the weighted mean of their targets, and a heavier rotation
/// weight trades position error for angle. (The trust region and the choice of the best pose
/// used to count every goal alike: at weights 1 and 10 the hand ended 0.224 from the heavier
/// target, where the compromise is 0.003 from it, and rotation weight 10 ended 0.56 rad off
/// against 0.18 at weight 1.)
/// A hand goal beyond the reach of its chain (farther from the top movable joint than the
/// chain is long, the root fixed): no pose does better for it than stretching towards it, so
/// the solve takes no restarts, as a chain's does not. A scene that stands still then costs
/// stall detection's 12 iterations per solve from the last result, where restarts from random
/// poses took every solve to `max_iterations` (100). On this humanoid: the first solve 34
/// iterations (before: 100, two restarts), the reachable hand 2.6 cm from its target (before
/// 3.5 cm: it does not come within its tolerance while the other hand stretches, either way)
/// and the far one 0.8 mm farther from its own, 3.2650 m.
#[test]
fn a_goal_beyond_reach_takes_no_restarts() {
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let (near, far) = (position(&skeleton, left) + Vec3::new(0.1, 0.15, 0.2), Vec3::new(-4.0, 1.5, 1.0));
    problem.goals.push(Goal::position(left, near));
    problem.goals.push(Goal::position(right, far));
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let first = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
    let mut iterations = Vec::new();
    let mut last = first.clone();
    for _ in 0..5 {
        let before: Vec<f32> = last.goals.iter().map(|g| g.error).collect();
        last = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        for (g, b) in last.goals.iter().zip(&before) {
            assert!(g.error <= b + 1e-6 * last.reach, "a solve from its own result ended worse: {last:?}");
        }
        iterations.push(last.iterations);
    }
    println!("a hand beyond reach: first solve {first:?}; the next five solves {iterations:?} iterations");
    assert_eq!((first.restarts, last.restarts), (0, 0), "restarts beyond reach");
    assert!(!last.goals[1].reached, "the far goal cannot be reached");
    assert!(
        iterations.iter().all(|&i| i <= settings.stall_iterations),
        "solves from the last result took {iterations:?} iterations"
    );
}

#[test]
fn weights_set_the_compromise_between_goals_that_conflict() {
    let (skeleton, index) = humanoid();
    let (spine, hand) = (index("Spine"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, spine, hand).expect("connected");
    let settings = BodySettings::default();
    let start = position(&skeleton, hand);
    let (a, b) = (start + Vec3::new(0.0, 0.1, 0.1), start + Vec3::new(0.0, 0.1, -0.2));
    for (wa, wb) in [(1.0f32, 1.0f32), (1.0, 3.0), (1.0, 10.0), (1.0, 100.0), (100.0, 1.0)] {
        let mut skeleton = skeleton.clone();
        let mut problem = problem.clone();
        problem.goals.push(Goal::position(hand, a).with_weight(wa));
        problem.goals.push(Goal::position(hand, b).with_weight(wb));
        let report = BodySolver::new().solve(&mut skeleton, &problem, &settings).expect("valid problem");
        let compromise = (a * wa * wa + b * wb * wb) / (wa * wa + wb * wb);
        let off = position(&skeleton, hand).distance(compromise);
        assert!(off < 0.01 * a.distance(b), "weights {wa}, {wb}: {off} from the weighted mean: {report:?}");
    }
    let turned = Quat::from_rotation_x(2.5) * rotation(&skeleton, hand);
    let target = start + Vec3::new(0.0, 0.1, 0.1);
    let mut last: Option<(f32, f32)> = None;
    for rotation_weight in [0.1, 1.0, 10.0] {
        let mut skeleton = skeleton.clone();
        let mut problem = problem.clone();
        problem.goals.push(Goal::position(hand, target).with_orientation(turned, rotation_weight));
        let report = BodySolver::new().solve(&mut skeleton, &problem, &settings).expect("valid problem");
        let (error, angle) = (report.goals[0].error, report.goals[0].angle_error);
        if let Some((last_error, last_angle)) = last {
            assert!(
                angle < 0.5 * last_angle && error > last_error,
                "rotation weight {rotation_weight}: {error} m, {angle} rad after {last_error} m, {last_angle} rad"
            );
        }
        last = Some((error, angle));
    }
}

#[test]
fn each_goal_keeps_its_own_error_history() {
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let movable = problem.movable.clone();
    random_pose(&mut skeleton, &movable, &mut Rng(3));
    let targets = [position(&skeleton, left), position(&skeleton, right)];
    rest_pose(&mut skeleton);
    let start =
        [position(&skeleton, left).distance(targets[0]), position(&skeleton, right).distance(targets[1])];
    problem.goals.push(Goal::position(left, targets[0]));
    problem.goals.push(Goal::position(right, targets[1]));
    let mut solver = BodySolver::new();
    let recording = BodySettings { record_errors: true, ..BodySettings::default() };
    let report = solver.solve(&mut skeleton, &problem, &recording).expect("valid");
    assert!(report.reached, "{report:?}");
    let histories: Vec<Vec<f32>> = (0..2).map(|g| report.goal_errors(g).collect()).collect();
    println!("worst {:?}\nleft {:?}\nright {:?}", report.errors, histories[0], histories[1]);
    assert_eq!(
        report.errors.len(),
        report.iterations as usize + 1,
        "before each iteration and after the last"
    );
    for (g, history) in histories.iter().enumerate() {
        assert_eq!(history.len(), report.errors.len(), "goal {g}: one value per entry of `errors`");
        assert_eq!(history[0], start[g], "goal {g} starts at its distance in the rest pose");
        assert_eq!(*history.last().expect("recorded"), report.goals[g].error, "goal {g} ends at its report");
    }
    for (i, &worst) in report.errors.iter().enumerate() {
        assert_eq!(worst, histories[0][i].max(histories[1][i]), "`errors` is the larger of the two at {i}");
    }
    assert_ne!(histories[0], histories[1], "the two hands have their own histories");
    assert_eq!(report.goal_errors(2).len(), 0, "a goal the problem does not have has none");

    rest_pose(&mut skeleton);
    let report = solver.solve(&mut skeleton, &problem, &BodySettings::default()).expect("valid");
    assert!(report.errors.is_empty() && report.goal_errors(0).len() == 0, "nothing is recorded unasked");
}

/// A 30-joint chain with a rest-pose pull, as a full-body problem, reaches every target (FK of
/// random angles in ±1 rad, cold start). Before, 22 of these 300 were missed: with the damping
/// at its largest the steps still grew the error (the undamped pull's second-order drift), so
/// the solve went back and forth until it ran out of iterations or stalled. Now a step the
/// largest damping cannot save cuts the pull (measured: 0 missed, median 37 iterations with
/// `settle_iterations` at 32, 67 without), and the pull still does its work: 296 of the 300
/// poses end closer to rest than without it.
#[test]
fn a_rest_pull_does_not_keep_a_long_chain_from_its_target() {
    let mut rng = Rng(5);
    let mut uniform = |lo: f32, hi: f32| lo + (hi - lo) * rng.next();
    let mut skeleton = Skeleton::new(Affine3A::IDENTITY);
    let mut end = None;
    for i in 0..31 {
        let dir = Vec3::new(uniform(-1.0, 1.0), 2.0, uniform(-1.0, 1.0)).normalize();
        let offset = if i == 0 { Vec3::ZERO } else { dir * 0.1 };
        let dof = if i == 30 { Dof::NONE } else { Dof::XYZ };
        end = Some(skeleton.add(end, Joint::new(offset, dof)).expect("a parent before its child"));
    }
    let end = end.expect("31 joints");
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, 0, end).expect("connected");
    let settings = BodySettings { rest_weight: 0.05, ..BodySettings::default() };
    let unpulled_settings = BodySettings { rest_weight: 0.0, ..settings };
    let norm = |s: &Skeleton| s.joints().iter().map(|j| j.angles.length_squared()).sum::<f32>();
    let mut solver = BodySolver::new();
    let (mut missed, mut iterations, mut closer) = (Vec::new(), Vec::new(), 0);
    for case in 0..300 {
        for joint in skeleton.joints_mut().iter_mut().filter(|j| !j.dof.is_none()) {
            joint.angles = Vec3::new(uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-1.0, 1.0));
        }
        let target = position(&skeleton, end);
        rest_pose(&mut skeleton);
        problem.goals.clear();
        problem.goals.push(Goal::position(end, target));
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid problem");
        assert!(within_limits(&skeleton), "case {case}: limits hold");
        iterations.push(report.iterations);
        if !report.reached {
            missed.push((case, report.goals[0].error / report.epsilon));
        }
        let pulled = norm(&skeleton);
        rest_pose(&mut skeleton);
        solver.solve(&mut skeleton, &problem, &unpulled_settings).expect("valid problem");
        closer += usize::from(pulled < norm(&skeleton));
    }
    iterations.sort_unstable();
    println!(
        "30 joints with a rest pull, full-body: {} of 300 missed, median {} iterations, {closer} of 300 \
         closer to rest than without the pull",
        missed.len(),
        iterations[150]
    );
    assert!(missed.is_empty(), "missed (case, error / epsilon): {missed:?}");
    assert!(closer >= 270, "only {closer} of 300 poses closer to rest than without the pull");
}

/// Both feet planted (primary position + orientation), the root free to move, the right hand
/// reaching a target it can only get to by bending the whole body.
fn planted_feet_case(priority: Priority) -> (f32, f32, bool) {
    let (mut skeleton, index) = humanoid();
    let (spine, hand) = (index("Spine"), index("RightHand"));
    let feet = [index("LeftFoot"), index("RightFoot")];
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, spine, hand).expect("connected");
    for (foot, thigh) in feet.iter().zip(["LeftThigh", "RightThigh"]) {
        problem.add_chain(&skeleton, index(thigh), *foot).expect("connected");
    }
    problem.floating_root = true;
    let planted: Vec<(Vec3, Quat)> =
        feet.iter().map(|&f| (position(&skeleton, f), rotation(&skeleton, f))).collect();
    for (&foot, &(p, q)) in feet.iter().zip(&planted) {
        problem.goals.push(Goal::position(foot, p).with_orientation(q, 1.0).with_priority(priority));
    }
    // Low and to the front right: the arm alone cannot get there, the feet are no help, the
    // spine and a lowered, turned pelvis are.
    let target = Vec3::new(-0.55, 0.65, 0.45);
    problem.goals.push(Goal::position(hand, target));
    let report = BodySolver::new().solve(&mut skeleton, &problem, &BodySettings::default()).expect("valid");
    let moved = feet
        .iter()
        .zip(&planted)
        .map(|(&f, &(p, _))| position(&skeleton, f).distance(p))
        .fold(0.0f32, f32::max);
    let turned = feet
        .iter()
        .zip(&planted)
        .map(|(&f, &(_, q))| rotation(&skeleton, f).angle_between(q))
        .fold(0.0f32, f32::max);
    let hand_error = position(&skeleton, hand).distance(target);
    assert!(within_limits(&skeleton), "limits hold");
    (moved, turned, report.goals[2].reached || hand_error <= report.epsilon)
}

#[test]
fn planted_feet_hold_while_a_hand_reaches() {
    let height = 1.75;
    let (moved, turned, hand_reached) = planted_feet_case(Priority::Primary);
    let (moved_secondary, _, _) = planted_feet_case(Priority::Secondary);
    println!(
        "planted feet (primary): moved {moved:.2e} m, turned {:.3}°, hand reached: {hand_reached}; \
         same goals as secondary: feet moved {moved_secondary:.2e} m",
        turned.to_degrees()
    );
    assert!(moved < 1e-4 * height, "a primary foot moved {moved} m");
    assert!(turned.to_degrees() < 0.5, "a primary foot turned {}°", turned.to_degrees());
    assert!(hand_reached, "the hand reaches by moving the body");
    // As secondary goals the feet give way to the hand (measured 2.25e-4 m, a hundred times as
    // far as primary ones).
    assert!(
        moved_secondary > 10.0 * moved.max(1e-7),
        "secondary feet move more: {moved_secondary} vs {moved}"
    );
}

#[test]
fn orientation_goals_converge() {
    let (mut skeleton, index) = humanoid();
    let (upper, hand) = (index("RightUpperArm"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, upper, hand).expect("connected");
    let movable = problem.movable.clone();
    let mut solver = BodySolver::new();
    let mut rng = Rng(11);
    let cases = 300;
    // Six rows on a seven-angle arm with tight wrist limits, from a cold rest pose, through a
    // shoulder whose range crosses the Euler singularity: it takes more restarts than a
    // position goal (with the defaults, 100 iterations and 4 restarts, 94% of these converge;
    // a warm start from the last frame's pose is the usual case in a game).
    let settings = BodySettings { max_iterations: 300, restarts: 8, ..BodySettings::default() };
    let (mut ok, mut worst) = (0, 0.0f32);
    for _ in 0..cases {
        random_pose(&mut skeleton, &movable, &mut rng);
        // The hand's palm point, so the orientation matters for the position too.
        let offset = Vec3::new(-0.08, 0.0, 0.0);
        let target = skeleton.world_transform(hand).transform_point3(offset);
        let q = rotation(&skeleton, hand);
        rest_pose(&mut skeleton);
        problem.goals.clear();
        problem.goals.push(Goal::position(hand, target).with_offset(offset).with_orientation(q, 1.0));
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        let angle = rotation(&skeleton, hand).angle_between(q).to_degrees();
        let distance = skeleton.world_transform(hand).transform_point3(offset).distance(target);
        if angle <= 0.5 && distance <= report.epsilon * 1.001 {
            ok += 1;
            worst = worst.max(angle);
        }
    }
    let rate = 100.0 * f64::from(ok) / f64::from(cases);
    println!(
        "hand position + orientation, {cases} FK cases: {rate:.1}% within 0.5° (worst of those {worst:.3}°)"
    );
    assert!(rate >= 97.0, "orientation goals reached in {rate:.1}% of cases");
}

#[test]
fn a_zero_tolerance_gets_as_close_as_it_can() {
    // Zero tolerances are valid: met by an exact hit only, else the solve keeps the closest pose
    // it finds (and the weighted error it steers by stays finite, so its trust region and stall
    // test still work).
    let (mut skeleton, index) = humanoid();
    let (upper, hand) = (index("RightUpperArm"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, upper, hand).expect("connected");
    let movable = problem.movable.clone();
    let settings =
        BodySettings { epsilon: Tolerance::Absolute(0.0), angle_epsilon: 0.0, ..BodySettings::default() };
    let mut solver = BodySolver::new();
    let mut rng = Rng(5);
    let mut worst = 0.0f32;
    for _ in 0..50 {
        random_pose(&mut skeleton, &movable, &mut rng);
        let target = position(&skeleton, hand);
        rest_pose(&mut skeleton);
        problem.goals.clear();
        problem.goals.push(Goal::position(hand, target));
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        let error = position(&skeleton, hand).distance(target);
        assert_eq!(report.reached, error == 0.0, "only an exact hit meets a zero tolerance");
        worst = worst.max(error);
    }
    println!("zero tolerance, 50 FK targets: worst final error {worst:.2e} m");
    // (Dividing by the zero tolerance, the worst was 1.5e-4 m.)
    assert!(worst < 5e-5, "worst final error {worst} m");
}

/// Angle between the elbow's offset from the shoulder–hand line and the pole's, degrees.
fn bend_angle(skeleton: &Skeleton, hand: usize, pole: Vec3) -> f32 {
    let elbow = skeleton.parent(hand).expect("hand has an elbow");
    let shoulder = skeleton.parent(elbow).expect("elbow has a shoulder");
    let (s, e, h) = (position(skeleton, shoulder), position(skeleton, elbow), position(skeleton, hand));
    let axis = (h - s).normalize();
    let off = |p: Vec3| (p - s) - axis * (p - s).dot(axis);
    off(e).angle_between(off(pole)).to_degrees()
}

#[test]
fn pole_hints_set_the_bend_plane() {
    let (mut skeleton, index) = humanoid();
    let (upper, hand) = (index("RightUpperArm"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, upper, hand).expect("connected");
    let mut solver = BodySolver::new();
    let shoulder = position(&skeleton, upper);
    let targets = [Vec3::new(-0.35, 1.15, 0.35), Vec3::new(-0.45, 1.3, 0.25), Vec3::new(-0.3, 1.05, 0.3)];
    // Elbow down and out, or elbow up and out (a "chicken wing").
    let poles = [shoulder + Vec3::new(-0.3, -0.6, -0.1), shoulder + Vec3::new(-0.5, 0.3, -0.2)];
    for target in targets {
        let mut bends = Vec::new();
        for pole in [None, Some(poles[0]), Some(poles[1])] {
            rest_pose(&mut skeleton);
            problem.goals.clear();
            problem.goals.push(Goal::position(hand, target));
            problem.poles.clear();
            problem.poles.extend(pole.map(|pole| PoleHint::new(hand, pole)));
            let report = solver.solve(&mut skeleton, &problem, &BodySettings::default()).expect("valid");
            assert!(report.reached, "target {target} reached with pole {pole:?}: {report:?}");
            assert!(within_limits(&skeleton), "limits hold");
            // The hand's own angles move neither its origin (the goal) nor the elbow (the pole):
            // nothing turns them. Before, the pole's rows gave them columns and twisted the wrist.
            let wrist = skeleton.joints()[hand].angles;
            assert!(wrist.abs().max_element() < 1e-6, "the wrist stays: {wrist} with pole {pole:?}");
            bends.push((
                pole,
                pole.map(|p| bend_angle(&skeleton, hand, p)),
                position(&skeleton, index("RightForearm")),
            ));
        }
        let (_, down, elbow_down) = bends[1];
        let (_, up, elbow_up) = bends[2];
        let (down, up) = (down.expect("pole"), up.expect("pole"));
        println!(
            "target {target}: elbow {down:.1}° from the low pole, {up:.1}° from the high pole; elbows {:.3} m apart",
            elbow_down.distance(elbow_up)
        );
        assert!(down < 1.0 && up < 1.0, "the elbow points at its pole ({down:.1}°, {up:.1}°)");
        assert!(elbow_down.distance(elbow_up) > 0.05, "different poles, different bend planes");
    }
}

#[test]
fn a_pinned_hand_stays_while_the_other_reaches() {
    let (mut skeleton, index) = humanoid();
    let (left, right) = (index("LeftHand"), index("RightHand"));
    let before = skeleton.world_transform(left);
    let mut problem = BodyProblem::new(&skeleton);
    let pinned = problem.add_chain(&skeleton, left, right).expect("connected");
    assert!(pinned && problem.floating_root, "left hand is not an ancestor of the right: pinned");
    let target = Vec3::new(-0.3, 1.0, 0.45);
    problem.goals.push(Goal::position(right, target));
    let report = BodySolver::new().solve(&mut skeleton, &problem, &BodySettings::default()).expect("valid");
    assert!(report.reached, "right hand reached: {report:?}");
    let after = skeleton.world_transform(left);
    let moved = after.translation.distance(before.translation);
    assert!(moved < 1e-5 * report.reach, "left hand moved {moved}");
    // A pin holds the orientation too (within the primary angle tolerance, a tenth of the
    // default quarter degree).
    let turned = rotation(&skeleton, left).angle_between(before.to_scale_rotation_translation().1);
    assert!(turned < 0.1 * BodySettings::DEFAULT_ANGLE_EPSILON, "left hand turned {turned} rad");
    assert!(skeleton.placement != Affine3A::IDENTITY, "the body moved about the pinned hand");
}

#[test]
fn bad_input_is_an_error_value() {
    let (mut skeleton, index) = humanoid();
    let hand = index("RightHand");
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, index("RightUpperArm"), hand).expect("connected");
    let untouched = skeleton.clone();
    assert_eq!(solver.solve(&mut skeleton, &problem, &settings).err(), Some(BodyError::NoGoals), "no goals");
    let mut p = problem.clone().with_goal(Goal::position(hand, Vec3::NAN));
    assert_eq!(
        solver.solve(&mut skeleton, &p, &settings).err(),
        Some(BodyError::NonFiniteTarget { goal: 0 }),
        "NaN"
    );
    p.goals[0] = Goal::position(999, Vec3::ONE);
    assert_eq!(
        solver.solve(&mut skeleton, &p, &settings).err(),
        Some(BodyError::UnknownJoint { joint: 999 }),
        "joint"
    );
    assert_eq!(Goal::pin(&skeleton, 999).err(), Some(PathError::UnknownJoint), "a pin on no joint");
    // Goals that are not targets' fault: a NaN offset, a negative weight, a zero look-at axis,
    // and a goal with nothing to solve (no position weight, no orientation).
    let goals = [
        Goal::position(hand, Vec3::ONE).with_offset(Vec3::NAN),
        Goal { weight: -1.0, ..Goal::position(hand, Vec3::ONE) },
        Goal::look_at(hand, Vec3::ZERO, Vec3::ONE),
        Goal { weight: 0.0, ..Goal::position(hand, Vec3::ONE) },
        // A zero orientation, and a look-at with no weight (its rows would be empty, and it
        // could never count as reached).
        Goal::position(hand, Vec3::ONE).with_orientation(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), 1.0),
        Goal { weight: 0.0, ..Goal::look_at(hand, Vec3::X, Vec3::ONE) }.with_orientation(Quat::IDENTITY, 1.0),
    ];
    for (k, goal) in goals.into_iter().enumerate() {
        p.goals[0] = goal;
        assert_eq!(
            solver.solve(&mut skeleton, &p, &settings).err(),
            Some(BodyError::InvalidGoal { goal: 0 }),
            "bad goal {k}"
        );
    }
    p.goals[0] = Goal::position(hand, Vec3::ONE);
    // Each bad skeleton below is left as it was, bit for bit.
    let check = |solver: &mut BodySolver, mut bad: Skeleton, expected: BodyError, what: &str| {
        let before = bad.clone();
        assert_eq!(solver.solve(&mut bad, &p, &settings).err(), Some(expected), "{what}");
        // (Compared as printed: a NaN placement is not equal to itself.)
        assert!(format!("{bad:?}") == format!("{before:?}"), "{what}: the skeleton changed");
    };
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].rest = Quat::from_rotation_y(0.3) * 1.01;
    check(&mut solver, bad, BodyError::NonUnitRotation { joint: hand - 1 }, "a non-unit rest");
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 2].frame = Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
    check(&mut solver, bad, BodyError::NonUnitRotation { joint: hand - 2 }, "a zero axis frame");
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].stiffness.y = 0.0;
    check(&mut solver, bad, BodyError::InvalidStiffness { joint: hand - 1, axis: 1 }, "zero stiffness");
    let mut bad = skeleton.clone();
    bad.placement.translation.x = f32::NAN;
    check(&mut solver, bad, BodyError::NonFinitePlacement, "a NaN placement");
    for (k, bad_settings) in [
        BodySettings { step: f32::NAN, ..settings },
        BodySettings { lambda: -1.0, ..settings },
        BodySettings { rest_weight: f32::INFINITY, ..settings },
        BodySettings { root_return: -0.5, ..settings },
    ]
    .into_iter()
    .enumerate()
    {
        let mut copy = skeleton.clone();
        assert!(
            matches!(solver.solve(&mut copy, &p, &bad_settings), Err(BodyError::InvalidSettings(_))),
            "bad settings {k}"
        );
        assert_eq!(copy, skeleton, "bad settings {k}: the skeleton changed");
    }
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].min.y = 1.0;
    bad.joints_mut()[hand - 1].max.y = -1.0;
    assert!(
        matches!(solver.solve(&mut bad, &p, &settings), Err(BodyError::InvalidLimits { .. })),
        "min > max"
    );
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].min.y = f32::INFINITY;
    bad.joints_mut()[hand - 1].max.y = f32::INFINITY;
    assert!(
        matches!(solver.solve(&mut bad, &p, &settings), Err(BodyError::InvalidLimits { .. })),
        "limits that leave no finite angle"
    );
    // Limits wholly beyond ±WOUND leave no angle f32 can step, as in the chain solver.
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].min.y = 2.0e7;
    bad.joints_mut()[hand - 1].max.y = 3.0e7;
    assert!(
        matches!(solver.solve(&mut bad, &p, &settings), Err(BodyError::InvalidLimits { .. })),
        "limits beyond WOUND"
    );
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand].translation.x = f32::INFINITY;
    assert!(matches!(solver.solve(&mut bad, &p, &settings), Err(BodyError::NonFiniteJoint { .. })), "inf");
    // A zero scale collapses the frames below it (and the placement's cannot be inverted).
    let mut bad = skeleton.clone();
    bad.joints_mut()[hand - 1].scale = Vec3::new(1.0, 0.0, 1.0);
    assert_eq!(
        solver.solve(&mut bad, &p, &settings).err(),
        Some(BodyError::SingularScale { joint: Some(hand - 1) }),
        "zero scale"
    );
    let mut bad = skeleton.clone();
    bad.placement = Affine3A::from_scale(Vec3::new(0.0, 1.0, 1.0));
    assert_eq!(
        solver.solve(&mut bad, &p, &settings).err(),
        Some(BodyError::SingularScale { joint: None }),
        "placement"
    );
    // A pole with a negative weight (counted after the goals).
    let negative = p.clone().with_pole(PoleHint::new(hand, Vec3::ONE).with_weight(-1.0));
    assert_eq!(
        solver.solve(&mut skeleton, &negative, &settings).err(),
        Some(BodyError::InvalidGoal { goal: 1 }),
        "pole weight"
    );
    let nothing = BodyProblem::new(&skeleton).with_goal(Goal::position(hand, Vec3::ONE));
    assert_eq!(
        solver.solve(&mut skeleton, &nothing, &settings).err(),
        Some(BodyError::NoFreeDof),
        "nothing moves"
    );
    let p = p.with_pole(PoleHint::new(0, Vec3::ONE).with_weight(2.0));
    // Only angles locked by an infinite stiffness: nothing can move either.
    let mut locked = Skeleton::new(Affine3A::IDENTITY);
    let a =
        locked.add(None, Joint::new(Vec3::ZERO, Dof::Z).with_stiffness(Vec3::INFINITY)).expect("a top joint");
    let b = locked.add(Some(a), Joint::fixed(Vec3::X)).expect("a child");
    locked.joints_mut()[a].angles.z = 0.3;
    let mut only_locked = BodyProblem::new(&locked);
    only_locked.add_chain(&locked, a, b).expect("connected");
    only_locked.goals.push(Goal::position(b, Vec3::Y));
    let before = locked.clone();
    assert_eq!(solver.solve(&mut locked, &only_locked, &settings).err(), Some(BodyError::NoFreeDof));
    assert_eq!(locked, before, "a locked angle is not moved");
    // Beside free angles, through restarts (a target within reach that the free angle cannot
    // turn to: it is off the plane the angle turns in, and the solve stalls): it keeps its value
    // (restarts used to give it a random one).
    let c = locked.add(Some(b), Joint::fixed(Vec3::X)).expect("a child");
    locked.joints_mut()[b] = Joint::new(Vec3::X, Dof::Z);
    let mut with_free = BodyProblem::new(&locked);
    with_free.add_chain(&locked, a, c).expect("connected");
    with_free.goals.push(Goal::position(c, Vec3::new(1.25, 0.6, 0.5)));
    let report = solver.solve(&mut locked, &with_free, &settings).expect("valid");
    assert!(!report.goals[0].reached && report.restarts > 0, "{report:?}");
    assert_eq!(locked.joints()[a].angles.z, 0.3, "the locked angle kept its value");
    assert!(locked.joints()[b].angles.z != 0.0, "the free one moved");
    assert!(
        matches!(solver.solve(&mut skeleton, &p, &settings), Err(BodyError::UnknownJoint { joint: 0 })),
        "pole"
    );
    assert_eq!(skeleton, untouched, "errors change nothing");
    // A goal deeper than the solver walks: an error before anything is clamped.
    let mut deep = Skeleton::new(Affine3A::IDENTITY);
    let mut parent = None;
    for _ in 0..MAX_DEPTH + 10 {
        let joint = Joint::new(Vec3::Y * 0.01, Dof::Z).with_limits(Vec3::splat(-0.1), Vec3::splat(0.1));
        parent = Some(deep.add(parent, joint.with_angles(Vec3::splat(1.0))).expect("parent first"));
    }
    let tip = parent.expect("joints");
    let mut deep_problem = BodyProblem::new(&deep);
    deep_problem.movable = vec![true; deep.len()];
    let deep_problem = deep_problem.with_goal(Goal::position(tip, Vec3::ONE));
    let before = deep.clone();
    assert_eq!(
        solver.solve(&mut deep, &deep_problem, &settings).err(),
        Some(BodyError::TooDeep { joint: tip }),
        "too deep"
    );
    assert_eq!(deep, before, "the out-of-limit angles are not clamped on an error");
    // A pole hint as deep: the error names the pole's joint (its rows act on the joint's parent).
    let mut deep_pole = BodyProblem::new(&deep);
    deep_pole.movable = vec![true; deep.len()];
    let deep_pole = deep_pole.with_goal(Goal::position(5, Vec3::ONE)).with_pole(PoleHint::new(tip, Vec3::X));
    assert_eq!(
        solver.solve(&mut deep, &deep_pole, &settings).err(),
        Some(BodyError::TooDeep { joint: tip }),
        "a pole too deep"
    );
    // Far out of reach: finite, within limits, as close as it gets.
    let far = problem.with_goal(Goal::position(hand, Vec3::new(-5.0, 1.0, 0.0)));
    let report = solver.solve(&mut skeleton, &far, &settings).expect("valid");
    assert!(!report.reached && report.goals[0].error.is_finite(), "unreachable reported: {report:?}");
    assert!(
        skeleton.joints().iter().all(|j| j.angles.is_finite()) && within_limits(&skeleton),
        "finite pose"
    );
    assert!(BodyError::NoGoals.to_string().contains("no goal"), "errors explain themselves");
}

#[test]
fn far_from_the_origin_solves_as_at_it() {
    // The two-hand problem 100 km from the world's origin, where f32 positions are 8 mm apart:
    // the solve works relative to the placement, so it reaches as often as at the origin (in
    // world coordinates no pose could come within the millimetre tolerance). With a floating
    // root going home, so that the home is moved along too.
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let movable = problem.movable.clone();
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let home = skeleton.placement;
    let mut rates = Vec::new();
    for offset in [Vec3::ZERO, Vec3::new(1.0e5, 0.0, -1.0e5)] {
        let placed = Affine3A::from_translation(offset) * home;
        problem.floating_root = true;
        problem.root_home = Some(placed);
        let mut rng = Rng(11);
        let mut reached = 0;
        let cases = 200;
        for _ in 0..cases {
            skeleton.placement = placed;
            random_pose(&mut skeleton, &movable, &mut rng);
            let targets = [position(&skeleton, left), position(&skeleton, right)];
            rest_pose(&mut skeleton);
            problem.goals.clear();
            problem.goals.push(Goal::position(left, targets[0]));
            problem.goals.push(Goal::position(right, targets[1]));
            let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid problem");
            reached += usize::from(report.reached);
            assert!(skeleton.placement.is_finite() && within_limits(&skeleton));
        }
        println!("{} m from the origin: {reached} of {cases} reached", offset.length());
        rates.push(reached);
    }
    assert!(rates[0] >= 190, "at the origin: {rates:?}");
    assert!(rates[1] + 4 >= rates[0], "far away as at the origin: {rates:?}");
}

#[test]
fn wound_start_angles_are_unwound() {
    // Every movable angle a million turns out (limits off, so nothing clamps them): the same
    // pose, but f32 angles there are half a radian apart and could not take a step. The solve
    // takes the turns off first and reaches as from the pose near zero.
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let movable = problem.movable.clone();
    let settings = BodySettings { use_limits: false, ..BodySettings::default() };
    let mut solver = BodySolver::new();
    let mut rng = Rng(5);
    let mut reached = 0;
    for _ in 0..50 {
        random_pose(&mut skeleton, &movable, &mut rng);
        let targets = [position(&skeleton, left), position(&skeleton, right)];
        rest_pose(&mut skeleton);
        let turns = 1.0e6 * core::f32::consts::TAU;
        for (joint, _) in skeleton.joints_mut().iter_mut().zip(&movable).filter(|(_, m)| **m) {
            for axis in (0..3).filter(|&a| joint.dof.has(a)) {
                joint.angles[axis] += turns;
            }
        }
        problem.goals.clear();
        problem.goals.push(Goal::position(left, targets[0]));
        problem.goals.push(Goal::position(right, targets[1]));
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid problem");
        reached += usize::from(report.reached);
        let largest = skeleton.joints().iter().map(|j| j.angles.abs().max_element()).fold(0.0, f32::max);
        assert!(largest < 100.0, "the turns are taken off: an angle of {largest}");
    }
    assert!(reached >= 48, "{reached} of 50 reached");
}

/// The humanoid with a floating root whose home is where it stands, and the spine-to-right-hand
/// chain (no goal yet): the skeleton, the problem and the hand.
fn floating_spine_to_hand() -> (Skeleton, BodyProblem, usize) {
    let (skeleton, index) = humanoid();
    let (spine, hand) = (index("Spine"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, spine, hand).expect("connected");
    problem.floating_root = true;
    problem.root_home = Some(skeleton.placement);
    (skeleton, problem, hand)
}

/// A goal on the floating root alone moves the skeleton at any scale: its reach is the
/// skeleton's size (it was one world unit, whatever the scale: at ×100, a step capped at 0.3
/// units did not move the root 50 in 100 iterations, and at ×0.01 the tolerance was a fifth of
/// the body).
#[test]
fn a_goal_on_the_root_alone_scales_with_the_skeleton() {
    for scale in [0.01f32, 1.0, 100.0] {
        let (mut skeleton, _) = humanoid();
        skeleton.placement = Affine3A::from_scale(Vec3::splat(scale));
        let mut problem = BodyProblem::new(&skeleton);
        problem.floating_root = true;
        let target = position(&skeleton, 0) + Vec3::new(0.5, 0.0, 0.2) * scale;
        problem.goals.push(Goal::position(0, target));
        let report =
            BodySolver::new().solve(&mut skeleton, &problem, &BodySettings::default()).expect("valid");
        assert!(report.reached, "scale {scale}: {report:?}");
        assert!(
            report.epsilon < 1e-2 * scale,
            "scale {scale}: the tolerance is the body's: {}",
            report.epsilon
        );
        assert!(
            position(&skeleton, 0).distance(target) <= report.epsilon,
            "scale {scale}: the root is there"
        );
    }
}

#[test]
fn a_floating_root_goes_home_in_the_freedom_the_goals_leave() {
    // The root starts 0.35 m and 0.3 rad away from its home with a hand goal that the arm
    // meets from home: the root's way home is a task below the goal, so over a few solves (a
    // few frames, `settle_iterations` each) the root gets home and the hand stays on its
    // target (measured: 5.6 mm after the first solve, 3.0 mm from the second on, where the way
    // left no longer keeps a solve going, 0.18° turn).
    // Before, the pull was a projected gradient, which the hand goal cancelled almost entirely:
    // the root stayed 73 mm away, turned 1.2°.
    let (mut skeleton, mut problem, hand) = floating_spine_to_hand();
    let home = skeleton.placement;
    let target = position(&skeleton, hand) + Vec3::new(0.05, 0.1, 0.1);
    problem.goals.push(Goal::position(hand, target));
    skeleton.placement =
        Affine3A::from_rotation_translation(Quat::from_rotation_y(0.3), Vec3::new(0.25, -0.1, 0.22)) * home;
    let mut solver = BodySolver::new();
    let settings = BodySettings::default();
    let mut offsets = Vec::new();
    for _ in 0..10 {
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        assert!(report.goals[0].reached, "the hand stays on its target: {report:?}");
        let off = skeleton.placement.translation.distance(home.translation);
        offsets.push(off);
    }
    let (_, turn, _) = (home.inverse() * skeleton.placement).to_scale_rotation_translation();
    println!(
        "floating root on its way home: offset per solve {offsets:?} m, turned {:.3}° at the end",
        turn.angle_between(Quat::IDENTITY).to_degrees()
    );
    assert!(offsets[0] < 0.02, "the first solve takes the root most of the way: {offsets:?}");
    assert!(*offsets.last().expect("ten") < 5e-3, "the root got home: {offsets:?}");
    assert!(turn.angle_between(Quat::IDENTITY) < 0.01, "and turned back");
    assert!(within_limits(&skeleton), "limits hold");
}

#[test]
fn gains_above_one_act_as_one() {
    // A floating root 0.35 m from home held by nothing but an orientation goal (rotation rows
    // leave its translation free), the way home at a gain of 3: a gain above 2 would swing the
    // root ever further from home (0.35·1.97³² ≈ 1e9 m after the settle iterations); taken as
    // 1 it goes home. A rest pull of 3 likewise brings the free angles back to rest.
    let (mut skeleton, mut problem, hand) = floating_spine_to_hand();
    let home = skeleton.placement;
    problem.goals.push(Goal::orientation(hand, rotation(&skeleton, hand)));
    skeleton.placement = Affine3A::from_translation(Vec3::new(0.25, 0.0, 0.245)) * home;
    let settings = BodySettings { root_return: 3.0, rest_weight: 3.0, ..BodySettings::default() };
    let mut solver = BodySolver::new();
    for joint in skeleton.joints_mut() {
        joint.angles = joint.angles.max(joint.min * 0.3).min(joint.max * 0.3);
    }
    for _ in 0..3 {
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        assert!(report.reached, "{report:?}");
    }
    let off = skeleton.placement.translation.distance(home.translation);
    assert!(off < 5e-3, "the root went home: {off} m away");
    let largest = skeleton.joints().iter().map(|j| j.angles.abs().max_element()).fold(0.0, f32::max);
    assert!(largest < 0.05, "the angles went back to rest: largest {largest} rad");
}

#[test]
fn a_floating_root_home_that_is_not_a_placement_is_an_error() {
    // A home with a zero scale or a NaN has no rotation to turn back to: its way home would be
    // NaN in every step (the steps dropped, the solve restarting from random poses). It is an
    // error value, and nothing changes.
    let (mut skeleton, index) = humanoid();
    let (spine, hand) = (index("Spine"), index("RightHand"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, spine, hand).expect("connected");
    problem.floating_root = true;
    problem.goals.push(Goal::position(hand, position(&skeleton, hand) + Vec3::new(0.05, 0.1, 0.1)));
    let mut solver = BodySolver::new();
    let settings = BodySettings::default();
    let before = skeleton.clone();
    for home in [
        Affine3A::from_scale(Vec3::ZERO),
        Affine3A::from_scale(Vec3::new(1.0, 0.0, 1.0)) * skeleton.placement,
        Affine3A::from_translation(Vec3::new(f32::NAN, 0.0, 0.0)),
        Affine3A::from_translation(Vec3::new(0.0, f32::INFINITY, 0.0)),
    ] {
        problem.root_home = Some(home);
        let error = solver.solve(&mut skeleton, &problem, &settings).expect_err("not a placement");
        assert_eq!(error, BodyError::InvalidRootHome, "{home:?}");
        assert!(!error.to_string().is_empty());
        assert_eq!(skeleton, before, "nothing changed");
    }
    // Without a floating root the home is not used, and not looked at.
    problem.floating_root = false;
    solver.solve(&mut skeleton, &problem, &settings).expect("the home is ignored");
}

#[test]
fn a_secondary_goal_does_not_lock_a_limited_angle_the_primary_needs() {
    // A hinge at its upper limit; the primary goal (the end's position) needs it to come down,
    // a secondary goal (the end's orientation, weighted strongly) pushes it further up. Which
    // angles sit a step out at a limit is asked of the first level that is not met: before,
    // the rows' summed push locked the hinge, no step could move, and the primary goal was
    // not reached.
    let mut skeleton = Skeleton::new(Affine3A::IDENTITY);
    let top = skeleton.add(None, Joint::new(Vec3::ZERO, Dof::NONE)).expect("top");
    let hinge = skeleton
        .add(
            Some(top),
            Joint::new(Vec3::ZERO, Dof::Z)
                .with_limits(Vec3::splat(-1.0), Vec3::splat(0.5))
                .with_angles(Vec3::new(0.0, 0.0, 0.5)),
        )
        .expect("hinge");
    let end = skeleton.add(Some(hinge), Joint::new(Vec3::X, Dof::NONE)).expect("end");
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, top, end).expect("connected");
    problem.goals.push(Goal::position(end, Vec3::X).with_priority(Priority::Primary));
    problem.goals.push(Goal::orientation(end, Quat::from_rotation_z(1.2)));
    let settings = BodySettings { restarts: 0, ..BodySettings::default() };
    // Measured: from weight 1 up the summed push locked the hinge (0 iterations, the primary
    // 0.49 off); now the primary is met (1.8e-6 at weight 1, 8.5e-6 at 5).
    for weight in [0.5f32, 1.0, 2.0, 5.0] {
        let mut skeleton = skeleton.clone();
        problem.goals[1].rotation_weight = weight;
        let report = BodySolver::new().solve(&mut skeleton, &problem, &settings).expect("valid");
        assert!(report.goals[0].reached, "weight {weight}: the primary goal is reached: {report:?}");
        let angle = skeleton.joints()[hinge].angles.z;
        assert!(angle.abs() < 1e-4, "weight {weight}: the hinge came down to 0: {angle}");
    }
}

#[test]
fn a_broken_skeleton_is_reported_before_the_goals_made_from_it() {
    // A pin below a zero scale has a NaN rotation: the error names the scale, not the pin.
    let (mut skeleton, index) = humanoid();
    let (forearm, left, right) = (index("LeftForearm"), index("LeftHand"), index("RightHand"));
    skeleton.joints_mut()[forearm].scale = Vec3::new(1.0, 0.0, 1.0);
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, index("Spine"), right).expect("connected");
    problem.goals.push(Goal::position(right, position(&skeleton, right) + Vec3::new(0.0, 0.1, 0.1)));
    problem.goals.push(Goal::pin(&skeleton, left).expect("a joint"));
    let before = skeleton.clone();
    let error =
        BodySolver::new().solve(&mut skeleton, &problem, &BodySettings::default()).expect_err("zero scale");
    assert_eq!(error, BodyError::SingularScale { joint: Some(forearm) });
    assert_eq!(skeleton, before, "nothing changed");
}

#[test]
fn a_floating_root_over_two_top_joints_solves_alike_in_a_fresh_and_a_reused_solver() {
    // Joint 0 is a prop at the top, the arm hangs from a second top joint: the floating root
    // turns about joint 0, whose frame no goal needs. It is computed all the same (before, the
    // pivot was what the solver's buffer held: the identity when fresh, an earlier skeleton's
    // joint when reused, and the two solves differed).
    let mut skeleton = Skeleton::new(Affine3A::from_translation(Vec3::new(0.0, 1.0, 0.0)));
    skeleton.add(None, Joint::new(Vec3::new(0.5, 0.2, 0.0), Dof::NONE)).expect("prop");
    let shoulder = skeleton.add(None, Joint::new(Vec3::ZERO, Dof::XYZ)).expect("shoulder");
    let elbow = skeleton.add(Some(shoulder), Joint::new(Vec3::X * 0.3, Dof::Y)).expect("elbow");
    let hand = skeleton.add(Some(elbow), Joint::new(Vec3::X * 0.3, Dof::NONE)).expect("hand");
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, shoulder, hand).expect("connected");
    problem.floating_root = true;
    problem.root_home = Some(skeleton.placement);
    problem.goals.push(Goal::position(hand, Vec3::new(0.2, 1.9, 0.3)));
    let settings = BodySettings::default();
    let mut fresh = skeleton.clone();
    let fresh_report = BodySolver::new().solve(&mut fresh, &problem, &settings).expect("valid");
    // A solver that solved another skeleton first, whose joint 0 stood elsewhere.
    let mut reused_solver = BodySolver::new();
    let mut other = Skeleton::new(Affine3A::IDENTITY);
    let top = other.add(None, Joint::new(Vec3::new(0.4, 0.5, 0.0), Dof::XYZ)).expect("top");
    let tip = other.add(Some(top), Joint::new(Vec3::X * 0.3, Dof::NONE)).expect("tip");
    let mut other_problem = BodyProblem::new(&other);
    other_problem.add_chain(&other, top, tip).expect("connected");
    other_problem.goals.push(Goal::position(tip, Vec3::new(0.5, 0.7, 0.1)));
    reused_solver.solve(&mut other, &other_problem, &settings).expect("valid");
    let mut reused = skeleton.clone();
    let reused_report = reused_solver.solve(&mut reused, &problem, &settings).expect("valid");
    assert_eq!(fresh, reused, "the same pose");
    assert_eq!(fresh_report, reused_report, "the same report");
    assert!(fresh_report.reached, "{fresh_report:?}");
}

#[test]
fn mirrored_and_non_uniformly_scaled_frames_solve() {
    // The skeleton placed through a mirroring frame (a glTF node with scale −1) and through a
    // non-uniform scale: the Euler axes turn the other way below a mirror, and a non-uniform
    // frame needs the general column L·(a × L⁻¹·(p − pivot)). FK targets: reachable.
    let mut rng = Rng(11);
    for (name, frame) in [
        ("mirrored", Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0))),
        ("non-uniform", Affine3A::from_scale(Vec3::new(1.3, 0.8, 1.1))),
        ("mirrored, ×0.01", Affine3A::from_scale(Vec3::new(0.01, 0.01, -0.01))),
    ] {
        let (mut skeleton, problem, [_, left, right]) = two_hands();
        skeleton.placement = frame * skeleton.placement;
        let mut solver = BodySolver::new();
        let movable = problem.movable.clone();
        let mut reached = 0;
        let cases = 50;
        for _ in 0..cases {
            random_pose(&mut skeleton, &movable, &mut rng);
            let goals = [left, right].map(|h| position(&skeleton, h));
            rest_pose(&mut skeleton);
            let mut p = problem.clone();
            for (&h, &g) in [left, right].iter().zip(&goals) {
                p.goals.push(Goal::position(h, g));
            }
            let report = solver.solve(&mut skeleton, &p, &BodySettings::default()).expect("valid");
            reached += usize::from(report.reached);
            assert!(within_limits(&skeleton), "{name}: limits hold");
        }
        println!("{name} frame: {reached} of {cases} two-hand FK targets reached");
        assert!(reached * 100 >= cases * 90, "{name}: only {reached} of {cases} reached");
    }
}

#[test]
fn pins_are_added_whole_or_not_at_all() {
    // A pin deeper than the solver walks is an error that changes nothing (before, the joints
    // above it were already marked movable); a primary orientation-only goal on the joint does
    // not count as its pin (it holds no position: the joint would drift).
    let mut deep = Skeleton::new(Affine3A::IDENTITY);
    let mut parent = None;
    for _ in 0..MAX_DEPTH + 10 {
        parent = Some(deep.add(parent, Joint::new(Vec3::Y * 0.01, Dof::Z)).expect("parent first"));
    }
    let tip = parent.expect("joints");
    let mut problem = BodyProblem::new(&deep);
    let before = problem.clone();
    assert_eq!(problem.add_pin(&deep, tip), Err(PathError::TooDeep));
    assert_eq!(problem, before, "an error changes nothing");

    let (skeleton, index) = humanoid();
    let hand = index("LeftHand");
    let mut problem = BodyProblem::new(&skeleton);
    problem.goals.push(Goal::orientation(hand, Quat::IDENTITY).with_priority(Priority::Primary));
    problem.add_pin(&skeleton, hand).expect("a pin");
    assert_eq!(problem.goals.len(), 2, "the pin is added beside the orientation-only goal");
    assert!(problem.goals[1].weight > 0.0, "and holds the position");
}

/// A look-at's axis is a direction whatever its length: one too long or too short for its
/// squared length to be a normal `f32` aims as the unit axis does (the long one was taken for
/// aimed at once, with a zero angle error), and the offset a look-at does not use leaves the
/// reach, and with it the tolerances, as they were.
#[test]
fn a_look_at_axis_of_any_length_aims_and_its_offset_is_not_counted() {
    let (skeleton, index) = humanoid();
    let (neck, head) = (index("Neck"), index("Head"));
    let mut problem = BodyProblem::new(&skeleton);
    problem.add_chain(&skeleton, neck, head).expect("connected");
    let target = position(&skeleton, head) + Vec3::new(0.6, 0.3, 1.0);
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    let solve = |solver: &mut BodySolver, goal: Goal| {
        let mut posed = skeleton.clone();
        let report = solver.solve(&mut posed, &problem.clone().with_goal(goal), &settings).expect("valid");
        (report, rotation(&posed, head), position(&posed, head))
    };
    // (By components: `angle_between` resolves no better than about 1e-3 rad in f32.)
    let same = |a: Quat, b: Quat| a.abs_diff_eq(b, 1e-6) || a.abs_diff_eq(-b, 1e-6);
    let (unit, turned, from) = solve(&mut solver, Goal::look_at(head, Vec3::Z, target));
    assert!(unit.reached && unit.iterations > 0, "the unit axis aims: {unit:?}");
    let aimed = (turned * Vec3::Z).angle_between(target - from);
    assert!(aimed < 1e-2, "the head looks at the target ({aimed} rad off)");
    for axis in [Vec3::Z * 1e20, Vec3::Z * 3e-23, Vec3::Z * 1e-40] {
        let (report, q, _) = solve(&mut solver, Goal::look_at(head, axis, target));
        assert!(report.reached && report.iterations == unit.iterations, "axis {axis}: {report:?}");
        assert!(same(q, turned), "axis {axis} aims as the unit axis does: {q} vs {turned}");
    }
    let (offset, q, _) = solve(&mut solver, Goal::look_at(head, Vec3::Z, target).with_offset(Vec3::X * 10.0));
    assert_eq!(offset.reach, unit.reach, "a look-at's offset is not part of the reach");
    assert_eq!(offset.epsilon, unit.epsilon, "nor of the tolerances");
    assert!(same(q, turned), "and the solve is the same: {q} vs {turned}");
    // A heavier look-at turns as fast (its step's aim was capped on its weighted error: each
    // iteration's turn shrank with the weight, and at 100 the turn was not made in 100
    // iterations).
    for weight in [10.0, 100.0, 1e4] {
        let (report, q, at) = solve(&mut solver, Goal::look_at(head, Vec3::Z, target).with_weight(weight));
        assert!(
            report.reached && report.iterations <= unit.iterations + 2,
            "weight {weight}: {report:?} ({unit:?})"
        );
        assert!((q * Vec3::Z).angle_between(target - at) < 1e-2, "weight {weight} aims too");
    }
}

/// Goals so far that their squared distance overflows f32: a hand reaching for a point 2e19
/// away and a head looking at one about 2e19 away (each alone) report finite errors (the
/// hand's is the distance) and turn towards them exactly as towards points at 1e19 in the same
/// directions (before: an infinite error whose step was zero, and a NaN error for the look-at).
/// A look-at is reached however far its target: 1e2 to 1e15 away (before, its rows' aim was
/// capped on the aimed point's error with a floored scale: a crawl past about 1e6, a stall at
/// 0.21 rad from 1e10).
#[test]
fn goals_whose_squared_distance_overflows_are_reported_and_turned_to() {
    let (skeleton, index) = humanoid();
    let (hand, head) = (index("RightHand"), index("Head"));
    let settings = BodySettings::default();
    let mut solver = BodySolver::new();
    for (start, end, look) in [(index("RightUpperArm"), hand, false), (index("Neck"), head, true)] {
        let goal = |far: f32| {
            if look {
                Goal::look_at(head, Vec3::Z, Vec3::new(0.3 * far, 0.0, far))
            } else {
                Goal::position(hand, Vec3::new(-far, 0.0, 0.0))
            }
        };
        let mut problem = BodyProblem::new(&skeleton);
        problem.add_chain(&skeleton, start, end).expect("connected");
        let mut solve = |far: f32| {
            let mut posed = skeleton.clone();
            let report =
                solver.solve(&mut posed, &problem.clone().with_goal(goal(far)), &settings).expect("valid");
            (report, posed)
        };
        if look {
            // Reached however far: the rows' aim is capped, not the aimed point's error.
            for d in [1e2f32, 1e6, 1e10, 1e15] {
                let (report, _) = solve(d);
                assert!(report.reached, "a look-at {d:e} away: {report:?}");
            }
        }
        let (near, near_pose) = solve(1e19);
        let (far, far_pose) = solve(2e19);
        for (report, distance) in [(&near, 1e19f32), (&far, 2e19)] {
            let g = report.goals[0];
            assert!(g.error.is_finite() && g.angle_error.is_finite(), "finite errors: {report:?}");
            if !look {
                assert!((g.error - distance).abs() <= 1e-5 * distance, "the distance: {report:?}");
            }
        }
        let (a, b) = (far.goals[0].angle_error, near.goals[0].angle_error);
        assert!((a - b).abs() <= 1e-6, "the same aim: {a} and {b}");
        assert!(far.iterations > 0, "a step was taken: {far:?}");
        let apart = far_pose
            .joints()
            .iter()
            .zip(near_pose.joints())
            .map(|(a, b)| (a.angles - b.angles).abs().max_element())
            .fold(0.0f32, f32::max);
        assert!(apart <= 1e-6, "2e19 as 1e19 (angles {apart} rad apart)");
        let moved =
            far_pose.joints().iter().zip(skeleton.joints()).filter(|(a, b)| a.angles != b.angles).count();
        assert!(moved >= 1, "the limb turned");
        if !look {
            // Beyond reach no restart can do better than stretching towards the goal.
            assert!(far.restarts == 0 && near.restarts == 0, "restarts beyond reach: {far:?}");
        }
    }
}

/// Follows a right-hand target moving on a circle about the right hand's rest position (much
/// of it behind the body, where the limits keep the arm from it; the left hand's target stays
/// put), frame by frame: from the last result, or from the rest pose each time. Returns the
/// frames that missed and the pops: frames whose pose jumped (some angle by more than 0.1 rad;
/// the target moves about 9 mm per frame) from that of a frame before that also missed.
fn follow_with_the_right_hand(warm: bool, restarts: u32) -> (u32, u32) {
    let (mut skeleton, mut problem, [_, left, right]) = two_hands();
    let centre = position(&skeleton, right);
    problem.goals.push(Goal::position(left, position(&skeleton, left) + Vec3::new(0.1, 0.15, 0.2)));
    problem.goals.push(Goal::position(right, centre));
    let settings = BodySettings { restarts, ..BodySettings::default() };
    let mut solver = BodySolver::new();
    let (mut missed, mut pops) = (0, 0);
    let mut before: Option<(Vec<Vec3>, bool)> = None;
    let frames = 300;
    for f in 0..frames {
        let t = f as f32 / frames as f32 * core::f32::consts::TAU;
        problem.goals[1].position = centre + 0.45 * Vec3::new(t.cos(), 0.2 * (3.0 * t).sin(), t.sin());
        if !warm {
            rest_pose(&mut skeleton);
        }
        let report = solver.solve(&mut skeleton, &problem, &settings).expect("valid");
        let angles: Vec<Vec3> = skeleton.joints().iter().map(|j| j.angles).collect();
        if let Some((last, last_reached)) = &before {
            let jump =
                angles.iter().zip(last).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max);
            pops += u32::from(jump > 0.1 && !report.reached && !last_reached);
        }
        missed += u32::from(!report.reached);
        before = Some((angles, report.reached));
    }
    (missed, pops)
}

#[test]
fn restarts_do_not_make_a_blocked_arm_jump() {
    // As for a single chain: a restart's pose replaces that of the attempts before it only when
    // it meets every goal or is clearly better (its goals 10% nearer their targets, in
    // cost terms). Before, the pose kept jumped between restarts' poses that missed about
    // as much as each other: 11 pops from the last result and 39 from the rest pose (now 3 and
    // 7, as without restarts).
    for warm in [true, false] {
        let (missed, pops) = follow_with_the_right_hand(warm, SolveSettings::DEFAULT_RESTARTS);
        let (missed_alone, pops_alone) = follow_with_the_right_hand(warm, 0);
        println!(
            "right hand on a circle, {}: missed {missed} of 300 frames (without restarts {missed_alone}), pops {pops} ({pops_alone})",
            if warm { "from the last result" } else { "from the rest pose" }
        );
        let bound = pops_alone + 3;
        assert!(pops <= bound, "{pops} pops, at most {bound}");
    }
}
