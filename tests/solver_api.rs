//! The solver's public API as an outside user sees it: a skeleton, a plain chain, a pinned
//! chain, and errors that explain themselves.

use bevy_jacobian_ik::solver::{
    Dof, Joint, Method, PathError, Skeleton, SolveError, SolveSettings, Solver, StopReason, Tolerance,
};
use glam::{Affine3A, Vec3};

/// Hips, spine, and two arms.
fn body() -> (Skeleton, usize, usize, usize) {
    let mut s = Skeleton::new(Affine3A::from_translation(Vec3::Y));
    let hips = s.add(None, Joint::new(Vec3::ZERO, Dof::XYZ)).expect("top joint");
    let spine =
        s.add(Some(hips), Joint::new(Vec3::Y * 0.4, Dof::XYZ).with_stiffness(Vec3::splat(4.0))).expect("ok");
    let mut hands = [0; 2];
    for (side, hand) in [-1.0f32, 1.0].into_iter().zip(&mut hands) {
        let shoulder = s.add(Some(spine), Joint::new(Vec3::new(0.2 * side, 0.1, 0.0), Dof::XYZ)).expect("ok");
        let elbow = s.add(Some(shoulder), Joint::new(Vec3::X * 0.3 * side, Dof::Y)).expect("ok");
        *hand = s.add(Some(elbow), Joint::new(Vec3::X * 0.28 * side, Dof::XYZ)).expect("ok");
    }
    (s, hips, hands[0], hands[1])
}

#[test]
fn skeleton_chain_reaches_and_writes_back() {
    let (mut skeleton, hips, _, right) = body();
    let mut chain = skeleton.chain(hips, right, Vec3::ZERO).expect("connected");
    let target = Vec3::new(0.5, 1.6, 0.3);
    let settings = SolveSettings::default().with_epsilon(Tolerance::Absolute(1e-4));
    let report = Solver::new().solve(&mut chain.chain, target, &settings).expect("valid");
    assert!(report.reached, "target within reach: {report:?}");
    assert_eq!(report.stop, StopReason::Reached, "stop reason");
    skeleton.apply(&chain);
    let hand = Vec3::from(skeleton.world_transforms()[right].translation);
    assert!(hand.distance(target) <= 1e-4 * 1.01, "the skeleton's hand is at the target: {hand}");
}

#[test]
fn pinned_chain_keeps_the_other_hand() {
    let (mut skeleton, _, left, right) = body();
    let before = skeleton.world_transforms()[left];
    let mut chain = skeleton.chain(left, right, Vec3::ZERO).expect("connected");
    assert!(chain.path.is_pinned(), "left hand is not an ancestor of the right");
    let target = Vec3::new(0.3, 1.2, 0.4);
    let report = Solver::new().solve(&mut chain.chain, target, &SolveSettings::default()).expect("valid");
    assert!(report.reached, "reachable: {report:?}");
    skeleton.apply(&chain);
    let after = skeleton.world_transforms();
    assert!(after[left].translation.distance(before.translation) < 1e-5, "left hand stayed");
    assert!(
        Vec3::from(after[right].translation).distance(target) <= report.epsilon * 1.01,
        "right hand reached"
    );
}

#[test]
fn errors_are_values_with_messages() {
    let (skeleton, hips, left, _) = body();
    assert_eq!(skeleton.chain(left, left, Vec3::ZERO).err(), Some(PathError::StartIsEnd), "start == end");
    let mut chain = skeleton.chain(hips, left, Vec3::ZERO).expect("connected");
    let err =
        Solver::new().solve(&mut chain.chain, Vec3::NAN, &SolveSettings::default()).expect_err("NaN target");
    assert_eq!(err, SolveError::NonFiniteTarget, "NaN target is reported");
    assert!(err.to_string().contains("NaN"), "message names the problem: {err}");
    let settings = SolveSettings::default().with_method(Method::DampedLeastSquares { lambda: -1.0 });
    assert!(
        matches!(
            Solver::new().solve(&mut chain.chain, Vec3::ONE, &settings),
            Err(SolveError::InvalidSettings(_))
        ),
        "negative damping is rejected"
    );
}

#[test]
fn a_chain_that_does_not_fit_the_skeleton_is_an_error_to_apply() {
    let (skeleton, _, left, right) = body();
    let mut chain = skeleton.chain(left, right, Vec3::ZERO).expect("connected");
    Solver::new()
        .solve(&mut chain.chain, Vec3::new(0.3, 1.2, 0.4), &SolveSettings::default())
        .expect("valid");
    // Applied to a skeleton with fewer joints (another one, or this one rebuilt smaller).
    let mut small = Skeleton::new(Affine3A::IDENTITY);
    let top = small.add(None, Joint::new(Vec3::ZERO, Dof::XYZ)).expect("top joint");
    small.add(Some(top), Joint::new(Vec3::X, Dof::Z)).expect("ok");
    let before = small.clone();
    assert_eq!(small.try_apply(&chain), Err(PathError::UnknownJoint));
    assert_eq!(small.world_transforms(), before.world_transforms(), "nothing written");
    // Edited by hand so that its links and joints no longer agree.
    let mut edited = chain.clone();
    edited.chain.links.pop();
    let mut whole = skeleton.clone();
    assert_eq!(whole.try_apply(&edited), Err(PathError::UnknownJoint));
    assert_eq!(whole.world_transforms(), skeleton.world_transforms(), "nothing written");
    // Another skeleton as large, whose parents differ along the path (a chain of joints one
    // under the other): the indices fit, the path does not.
    let mut other = Skeleton::new(Affine3A::IDENTITY);
    let mut parent = None;
    for _ in 0..skeleton.len() {
        parent = Some(other.add(parent, Joint::new(Vec3::X * 0.1, Dof::XYZ)).expect("ok"));
    }
    let line = other.clone();
    assert_eq!(other.try_apply(&chain), Err(PathError::UnknownJoint));
    assert_eq!(other.world_transforms(), line.world_transforms(), "nothing written");
    // The skeleton it was built on fits, and so does a copy placed elsewhere.
    let mut placed = skeleton.clone();
    placed.placement = Affine3A::from_translation(Vec3::new(5.0, 0.0, 0.0));
    assert_eq!(placed.try_apply(&chain), Ok(()));
    assert_eq!(whole.try_apply(&chain), Ok(()));
    // No joint is the ancestor of one that does not exist, nor is it itself.
    assert!(!skeleton.is_ancestor_or_self(99, 99));
    assert!(skeleton.is_ancestor_or_self(left, left));
}
