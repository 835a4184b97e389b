//! No window, no ECS: builds an arm as a solver `Chain`, solves for a target and prints the
//! report, the error at the start and after each iteration, and the angles found.
//!
//! Run with `cargo run --example headless`.

use bevy_jacobian_ik::solver::glam::{Affine3A, Vec3};
use bevy_jacobian_ik::solver::{Chain, Dof, Joint, SolveSettings, Solver};

fn main() {
    // Shoulder (ball joint with limits), elbow (hinge that only bends one way), wrist, hand.
    let mut chain = Chain::new(Affine3A::from_translation(Vec3::new(0.0, 1.4, 0.0)))
        .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ).with_limits(Vec3::splat(-1.6), Vec3::splat(1.6)))
        .with_joint(Joint::new(Vec3::X * 0.30, Dof::Y).with_limits(Vec3::ZERO, Vec3::splat(2.6)))
        .with_joint(Joint::new(Vec3::X * 0.26, Dof::XZ).with_limits(Vec3::splat(-0.8), Vec3::splat(0.8)))
        .with_effector(Vec3::X * 0.08);
    let target = Vec3::new(0.35, 1.7, -0.25);
    let settings = SolveSettings::default().with_recorded_errors(true);

    let mut solver = Solver::new();
    match solver.solve(&mut chain, target, &settings) {
        Ok(report) => {
            println!(
                "reached: {}, error {:.2e} m (epsilon {:.2e} m), {} iterations, reach {:.3} m",
                report.reached, report.error, report.epsilon, report.iterations, report.reach
            );
            for (i, e) in report.errors.iter().enumerate() {
                // (The first is the start pose's, before any iteration.)
                println!("  after {i:>2} iterations: error {e:.3e} m");
            }
            for (i, angles) in chain.angles().enumerate() {
                println!("  joint {i}: angles {angles:.3} rad");
            }
            println!("effector at {:.4}, target {target:.4}", chain.effector_position());
        }
        Err(error) => eprintln!("cannot solve: {error}"),
    }
}
