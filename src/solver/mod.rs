//! The inverse-kinematics solver: plain Rust over glam, no ECS.
//!
//! Everything the Bevy plugin does rests on this module, and it can be used on its own (servers,
//! tools, tests): build a [`Chain`] (or a whole [`Skeleton`]), call [`Solver::solve`], read the
//! [`SolveReport`].
//!
//! ```
//! use bevy_jacobian_ik::solver::{Chain, Dof, Joint, SolveSettings, Solver};
//! use bevy_jacobian_ik::solver::glam::{Affine3A, Vec3};
//!
//! // A three-bone arm along +X: shoulder (ball joint), elbow (hinge about its Z axis), hand.
//! let mut chain = Chain::new(Affine3A::IDENTITY)
//!     .with_joint(Joint::new(Vec3::ZERO, Dof::XYZ))
//!     .with_joint(Joint::new(Vec3::X, Dof::Z).with_limits(Vec3::ZERO, Vec3::splat(2.5)))
//!     .with_joint(Joint::fixed(Vec3::X));
//! let target = Vec3::new(1.0, 1.0, 0.5);
//! let report = Solver::new().solve(&mut chain, target, &SolveSettings::default())?;
//! assert!(report.reached, "reachable target missed: {report:?}");
//! assert!((chain.effector_position() - target).length() <= report.epsilon);
//! # Ok::<(), bevy_jacobian_ik::solver::SolveError>(())
//! ```
//!
//! # Conventions
//! - Angles are radians, relative to each joint's rest rotation.
//! - A joint's local rotation is `rest · Quat::from_euler(euler, a.x, a.y, a.z)` (glam's
//!   convention; default [`EulerRot::XYZ`]): `a.x` is the *first* angle of the
//!   order, and [`Dof`] bit `i` frees angle `i`. With an axis frame `F`
//!   ([`Joint::frame`], default identity) it is `rest · F · from_euler(..) · F⁻¹`: the angles
//!   turn about `F`'s axes in the rest frame.
//! - Translations are in the parent's frame; every frame is a full affine transform, so scaled
//!   ancestors (a glTF armature at ×0.01) are handled.
//! - Distances (`error`, `epsilon`, reach) are world units. Defaults that need a length are
//!   relative to the chain's *reach* (see [`Chain::reach`]) so that a chain scaled ×0.01 or ×100
//!   converges in the same iterations.
//! - Bad input is an error value, never a panic: [`SolveError`], [`PathError`] and
//!   [`body::BodyError`] say what is wrong. One exception is outside this crate: with glam's
//!   `glam-assert` feature on (Bevy's `glam_assert`, which any crate in a build can turn on),
//!   glam itself asserts on some of that input (a zero scale, a rotation that is not unit
//!   length) before the solver can report it, so leave that debugging feature off in builds
//!   that must not panic on bad data.
//!
//! # Theory
//! **Forward kinematics.** Frame 0 is the chain's base; frame `i+1 = frame i · Xᵢ` where `Xᵢ` is
//! link `i`'s local transform (or its inverse for a reversed link). The effector `p` is a point
//! fixed in the last frame.
//!
//! **The Jacobian column** of Euler angle `k` of a joint is `∂p/∂θₖ`. With the local rotation
//! written as the product `rest · F₁(θ) · F₂(θ) · F₃(θ)`, the factor of angle `k` turns about the
//! unit axis `aₖ = (rest · F₁ ⋯ Fₖ₋₁) · eₖ`, the rest frame turned by the factors to its left,
//! so it depends on the Euler order; it is *not* `rotation · eₖ`. For a joint whose parent frame
//! maps to world by the linear map `L` and whose pivot-to-effector vector in that frame is `d`,
//!
//! `∂p/∂θₖ = L · (aₖ × d)`,
//!
//! which for a rotation-and-uniform-scale `L` is the textbook `a_world × (p − p_joint)`. A
//! reversed link (a joint between a pinned start and the common ancestor) contributes the same
//! column negated: turning it by `+θ` while its child is held still turns the rest of the body
//! by `−θ` about the same pivot. Columns are checked against central finite differences of
//! forward kinematics for all 24 glam Euler orders.
//!
//! **The step.** Let `J` be 3×N, `W = diag(1/stiffness)`, `e = target − p`, and `A = J·W·Jᵀ`
//! (3×3, symmetric). Every method computes a 3-vector `y` and sets `Δθ = W·Jᵀ·y`:
//! - damped least squares: `y = (A + λ²I)⁻¹·e` (Cholesky);
//! - pseudo-inverse: `y = A⁺·e` from the eigen-decomposition `A = U·Σ²·Uᵀ` (the SVD of
//!   `J·W^½`, in closed form: [`linalg::Sym3::eigen_closed_form`]), dropping
//!   `σᵢ < threshold·σ_max`; where a bound on `A` shows that none would be
//!   dropped (`det A / (tr A)³ > threshold²`, the usual case away from singular poses), by
//!   the adjugate instead, which is the same `A⁻¹·e` without the decomposition;
//! - selectively damped: per singular direction, clamped by how far it would turn the joints
//!   (Buss & Kim 2005); where a bound on `y = A⁻¹·e` shows that no direction is clamped, or
//!   none but the lowest, it needs no decomposition or only the lowest eigenpair
//!   ([`linalg::Sym3::sdls_split`]);
//! - transpose: `y = α·e`, `α = (e·Ae)/‖Ae‖²`.
//!
//! The cost is O(N) per iteration with no N×N matrix and no allocation.
//!
//! **Limits.** After `θ += step·Δθ` every free angle is clamped to `[min, max]`. An angle that
//! sits on a limit and that the gradient `cₖ·e` (or the previous step) pushes further out is
//! left out of the next solve (its weight is zero), so the other joints take over instead of
//! the chain stalling against the limit.
//!
//! **Natural pose.** With `rest_weight = β > 0` a pull `z = −β·θ` towards the rest pose is
//! added through the null-space projector: `Δθ = W·Jᵀ·M·e + z − W·Jᵀ·A⁺·J·z`, where `M` is the
//! method's 3×3 inverse and `A⁺` the undamped pseudo-inverse of `A` (singular values below
//! `threshold·σmax` dropped: the pseudo-inverse's own threshold, 10⁻³ for the other methods),
//! so that the pull's part is an exact projection whatever the damping.
//! To first order it does not move the effector; to second order it does, a
//! little, so the trust region keeps any step that stays within epsilon, and undoes one that
//! leaves it from a pose within it, cutting the pull to a quarter. Outside epsilon the drift
//! can hold the effector just short of it (on a 30-joint chain it is millimetres, and it used
//! to keep 15% of the cold solves of one test chain out; a strong pull of 0.5 missed 2.8% of
//! reachable targets): there the pull is weakened while steps fail (the error grows with the
//! damping at its largest, or a step near the target removes less than 5% of it; without the
//! trust region, the pseudo-inverse and SDLS, the error grows), and the first pose within
//! epsilon gives it its full strength back (for a target out of reach it ends up weak). A
//! reached solve goes on until the pull turns no angle by more than 1e-3 rad per iteration, for
//! at most `settle_iterations` (32) iterations from the first pose within epsilon (or the
//! iteration and stall limits end it, and the next solve goes on from there). Within epsilon
//! the pull's gain doubles after every step that keeps the error within a quarter of epsilon
//! (and halves, not below `β`, after one beyond half of it), up to `β·pull = 1` (the whole
//! projection of the way back to rest in one step; damped least squares only): the settled
//! pose, where the projection of `θ` onto the null space vanishes, does not depend on `β`, and
//! the pull gets there in a few steps instead of about `ln(β·|θ|/1e-3)/β` (on an animated arm
//! with `β = 0.05`, 16 to 19 iterations per frame where they were 87). From a pose within epsilon where a pull step at
//! the gain `β` would turn no angle by more than 1e-3 rad, a solve takes 0 iterations and
//! leaves the chain as it is. Per-angle stiffness scales `W`: a
//! stiff spine moves less than a supple arm.
//!
//! **Stopping.** When the error is below epsilon (with a pull: and the pull has settled, or
//! `settle_iterations` have gone by since the first pose within epsilon), for a target beyond
//! reach when the error is within epsilon of the least any pose can have (the distance from the
//! first free pivot to the target less the reach: `StopReason::OutOfReach`, with a pull on the
//! same terms), at `max_iterations`, or when the error has not dropped by 0.1% for
//! `stall_iterations`. The best pose seen is kept (a restart's only where it reaches or its error
//! is at most 90% of the earlier attempts' best).

mod batch;
pub mod body;
mod chain;
mod joint;
pub mod linalg;
mod skeleton;
mod solve;

pub use body::{
    BodyError, BodyProblem, BodyReport, BodySettings, BodySolver, Goal, GoalReport, PoleHint, Priority,
};
pub use chain::{Chain, Link, LinkDirection};
/// The glam the solver is written in: the version `bevy::math` re-exports, so its `Vec3`,
/// `Quat` and `Affine3A` are Bevy's (`bevy::math::Vec3` works as well in a Bevy project). Here
/// for tools and servers that use the solver without naming glam themselves.
pub use glam;
pub use glam::EulerRot;
pub(crate) use joint::AxisFault;
pub use joint::{
    ALL_EULER_ORDERS, Dof, EulerFactor, Joint, WOUND, euler_factors, fast_sin_cos, fast_sin_cos3,
    fast_sin_cos4, sin_cos_slices,
};
pub use skeleton::{JointPath, MAX_DEPTH, PathError, Skeleton, SkeletonChain, find_path, find_path_into};
pub(crate) use solve::ZERO_LENGTH;
pub use solve::{Method, SolveError, SolveReport, SolveSettings, Solver, StopReason, Tolerance, solve};

#[cfg(test)]
mod tests;
