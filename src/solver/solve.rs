//! The iterative solve: settings, the least-squares step, limits, stopping, the report.

use core::fmt;

use glam::{DVec3, Vec3, Vec3A, Vec4};

use super::batch::V3x4;
use super::chain::{Chain, Kinematics, pivot_frame, same_joints, start_angles};
use super::joint::{Dof, Joint};
use super::linalg::{SdlsSplit, Sym3, solve_damped_f32};

/// How each iteration turns the error into joint-angle changes.
///
/// All of them work on the 3×3 matrix `A = J·W·Jᵀ` (`W` = inverse stiffness, one entry per free
/// angle), never on an N×N matrix: `Δθ = W·Jᵀ·y` with `y` from a 3×3 solve.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum Method {
    /// The classic pseudo-inverse `Δθ = J⁺·e` (weighted: `W·Jᵀ·(J·W·Jᵀ)⁺·e`) through the SVD of
    /// `J`; singular values below `threshold · σ_max` are dropped. Fast near the target, jumpy
    /// near singular poses.
    PseudoInverse {
        /// Relative cut-off for small singular values (dimensionless, e.g. `1e-3`), in
        /// `[0, 1)`. `J·W·Jᵀ` is summed in f32, so below about `1e-3` (σ² below about 10⁻⁶ of
        /// σ²max) the kept directions include ones that are only rounding at stretched poses,
        /// where the step can jump.
        threshold: f32,
    },
    /// Damped least squares `Δθ = W·Jᵀ·(J·W·Jᵀ + λ²·I)⁻¹·e`: stable near singular poses.
    #[doc(alias = "levenberg_marquardt")]
    DampedLeastSquares {
        /// The damping `λ` as a fraction of the chain's reach (dimensionless), so the same
        /// value behaves the same on a chain of any size. `0.1` damps strongly, `0.01` lightly.
        lambda: f32,
    },
    /// Selectively damped least squares (Buss & Kim 2005): each singular direction is damped by
    /// how far a unit of effector motion along it would turn the joints, and no angle changes
    /// by more than `gamma_max` per iteration.
    SelectivelyDamped {
        /// Largest joint-angle change per iteration, radians, before the damping per
        /// direction (`γᵢ = γ_max·min(1, 1/Mᵢ)`); the step's overall cap is also
        /// [`SolveSettings::max_angle_step`]. Buss & Kim use π/4; the default is π (see
        /// [`Method::DEFAULT_GAMMA_MAX`]).
        gamma_max: f32,
    },
    /// The Jacobian transpose `Δθ = α·W·Jᵀ·e` with the step `α` that minimises the linearised
    /// error. Cheap per iteration but needs many iterations. It has no null-space projector, so
    /// [`SolveSettings::rest_weight`] does not apply to it.
    Transpose,
}

impl Method {
    /// Default relative singular-value cut-off of [`Method::PseudoInverse`].
    pub const DEFAULT_THRESHOLD: f32 = 1e-3;
    /// Default relative damping of [`Method::DampedLeastSquares`].
    pub const DEFAULT_LAMBDA: f32 = 0.05;
    /// Default `gamma_max` of [`Method::SelectivelyDamped`], radians: π, not the paper's π/4,
    /// as measured on 1,000 random chains of 2–30 joints (reachable targets, cold start): the
    /// same solve rate (997 of the limited chains, all 1,000 ball-jointed ones) with a p95 of 10
    /// iterations instead of 13 (limited) and 8 instead of 9 (ball); on the benchmark's 7-DOF arm
    /// a median of 6 iterations instead of 9 (p95 8 instead of 18). The overall step stays
    /// within [`SolveSettings::max_angle_step`] (0.5 rad by default) either way.
    pub const DEFAULT_GAMMA_MAX: f32 = core::f32::consts::PI;

    /// The pseudo-inverse with its default threshold.
    #[must_use]
    pub const fn pseudo_inverse() -> Self {
        Self::PseudoInverse { threshold: Self::DEFAULT_THRESHOLD }
    }

    /// Damped least squares with its default damping.
    #[must_use]
    pub const fn damped_least_squares() -> Self {
        Self::DampedLeastSquares { lambda: Self::DEFAULT_LAMBDA }
    }

    /// Selectively damped least squares with its default `gamma_max`.
    #[must_use]
    pub const fn selectively_damped() -> Self {
        Self::SelectivelyDamped { gamma_max: Self::DEFAULT_GAMMA_MAX }
    }
}

impl Default for Method {
    fn default() -> Self {
        Self::damped_least_squares()
    }
}

/// A distance tolerance, either in world units or as a fraction of the chain's reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// World units.
    Absolute(f32),
    /// Fraction of the chain's reach: scale-invariant.
    Relative(f32),
}

impl Tolerance {
    /// The tolerance in world units for a chain of the given reach.
    #[must_use]
    pub fn resolve(self, reach: f32) -> f32 {
        match self {
            Self::Absolute(d) => d,
            Self::Relative(r) => r * reach,
        }
    }

    fn is_valid(self) -> bool {
        let v = match self {
            Self::Absolute(d) | Self::Relative(d) => d,
        };
        v.is_finite() && v >= 0.0
    }
}

impl Default for Tolerance {
    fn default() -> Self {
        Self::Relative(SolveSettings::DEFAULT_RELATIVE_EPSILON)
    }
}

/// Everything that tunes a solve. The defaults are scale-invariant: they work unchanged on a
/// chain a centimetre or a hundred metres long.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveSettings {
    /// The least-squares method.
    pub method: Method,
    /// Fraction of each computed `Δθ` that is applied (`θ += step·Δθ`). `1.0` is the full
    /// Newton-like step; smaller is slower but smoother; above about 2 it overshoots and diverges.
    pub step: f32,
    /// Stop when the effector is this close to the target.
    pub epsilon: Tolerance,
    /// Most iterations per solve.
    pub max_iterations: u32,
    /// Largest change of any one angle per iteration, radians (finite). The whole step is scaled
    /// down to respect it, so its direction is kept.
    pub max_angle_step: f32,
    /// Largest error the linearised step aims to remove per iteration, as a fraction of the
    /// reach: the error vector is shortened to this length first (Buss' target clamping). Keeps
    /// far targets from overshooting; `f32::INFINITY` disables it.
    pub max_error_step: f32,
    /// Gain of the null-space pull towards the rest pose (all angles zero), per iteration; `0`
    /// disables it. It never fights the target: it acts only in the null space of the Jacobian
    /// (with every method but [`Method::Transpose`], which has no null space projector).
    ///
    /// A reached solve goes on while the pull still turns some angle by more than 1e-3 rad per
    /// iteration, for at most [`settle_iterations`](Self::settle_iterations) iterations from
    /// the first pose within epsilon (and within `max_iterations`); the pull then goes on in the
    /// next solve from the result. With damped least squares each step within epsilon that
    /// leaves the error within a quarter of epsilon doubles the pull's gain, up to 1 (a step
    /// then takes the whole null-space projection of the way back to rest; a `rest_weight`
    /// above 1 acts as 1: a larger gain overshoots the rest pose, and beyond 2 swings ever
    /// further from it), and one that leaves it beyond half of epsilon halves it
    /// again (not below `rest_weight`): the pose the pull settles to does not depend on the
    /// gain, only the number of steps to it does (with a gain of 0.05, the plugin tests' arm
    /// settles in 9 iterations instead of 50). A step that leaves epsilon from a pose
    /// within it is undone and the pull cut to a quarter.
    ///
    /// Outside epsilon, where the pull's second-order drift can hold a long chain or a strong
    /// pull just short of it, the pull is weakened until the target is reached (a step that
    /// grows the error with the damping at its largest, or one that removes less than 5% of it
    /// near the target; without the trust region, the pseudo-inverse and SDLS, a step that
    /// grows the error), then given its full strength back (for a target out of reach it ends
    /// up weak; with damped least squares, a solve that has come within epsilon of the least
    /// error any pose can have stops at the first pulled step that makes the error grow). From
    /// a pose within epsilon where a step of the pull at its own gain turns no angle by more
    /// than 1e-3 rad, a solve takes 0 iterations and leaves the chain as it was.
    pub rest_weight: f32,
    /// Most iterations a solve goes on for the rest-pose pull once the target is reached,
    /// counted from the first pose within epsilon of the attempt. A scene that stands still
    /// settles over as many solves as it needs, each starting from the last result. Under
    /// animation every solve starts again from the animated pose and settles again: this bounds
    /// what that costs per frame (measured on the ASF sample's arm under playback with a pull of
    /// 0.05: 16 to 19 iterations per frame, 6 or 7 without the pull; before the gain doubled
    /// within epsilon it was 87, with 0.02 the cap of 100). `0` stops at the first pose within
    /// epsilon; `u32::MAX` leaves only `max_iterations`.
    pub settle_iterations: u32,
    /// Whether joint limits are enforced.
    pub use_limits: bool,
    /// Stop as stalled when the error has not improved by 0.1% over this many iterations.
    pub stall_iterations: u32,
    /// When a solve stalls away from the target (a local minimum, or limits in the way), start
    /// again from up to this many deterministic pseudo-random poses within the limits, sharing
    /// the `max_iterations` budget. The best pose over all attempts is kept, but a restart's
    /// pose replaces that of the attempts before it only when it reaches the target or its
    /// error is at most 90% of theirs: where limits keep the chain from a target that moves, restarts
    /// find poses that miss it by about as much as each other, and the pose kept would jump
    /// between them from one solve to the next. With a [`Chain::previous`](super::Chain::previous)
    /// pose (say last frame's result) the first restart starts there instead. `0` disables
    /// restarts.
    /// None are taken for a target beyond the reach sphere about the first free pivot: no pose
    /// does better than stretching towards it.
    pub restarts: u32,
    /// Whether to record the error before each iteration in [`SolveReport::errors`].
    pub record_errors: bool,
}

impl SolveSettings {
    /// Default [`epsilon`](Self::epsilon), relative to reach.
    pub const DEFAULT_RELATIVE_EPSILON: f32 = 1e-3;
    /// Default [`max_iterations`](Self::max_iterations).
    pub const DEFAULT_MAX_ITERATIONS: u32 = 100;
    /// Default [`max_angle_step`](Self::max_angle_step), radians.
    pub const DEFAULT_MAX_ANGLE_STEP: f32 = 0.5;
    /// Default [`max_error_step`](Self::max_error_step), fraction of reach.
    pub const DEFAULT_MAX_ERROR_STEP: f32 = 0.3;
    /// Default [`stall_iterations`](Self::stall_iterations).
    pub const DEFAULT_STALL_ITERATIONS: u32 = 12;
    /// Default [`settle_iterations`](Self::settle_iterations).
    pub const DEFAULT_SETTLE_ITERATIONS: u32 = 32;
    /// Default [`restarts`](Self::restarts).
    pub const DEFAULT_RESTARTS: u32 = 4;

    /// Sets the method.
    #[must_use]
    pub const fn with_method(mut self, method: Method) -> Self {
        self.method = method;
        self
    }

    /// Sets the step.
    #[must_use]
    pub const fn with_step(mut self, step: f32) -> Self {
        self.step = step;
        self
    }

    /// Sets the tolerance.
    #[must_use]
    pub const fn with_epsilon(mut self, epsilon: Tolerance) -> Self {
        self.epsilon = epsilon;
        self
    }

    /// Sets the iteration cap.
    #[must_use]
    pub const fn with_max_iterations(mut self, max_iterations: u32) -> Self {
        self.max_iterations = max_iterations;
        self
    }

    /// Sets the rest-pose weight.
    #[must_use]
    pub const fn with_rest_weight(mut self, rest_weight: f32) -> Self {
        self.rest_weight = rest_weight;
        self
    }

    /// Sets the most iterations the rest-pose pull may go on within epsilon.
    #[must_use]
    pub const fn with_settle_iterations(mut self, settle_iterations: u32) -> Self {
        self.settle_iterations = settle_iterations;
        self
    }

    /// Enables or disables limits.
    #[must_use]
    pub const fn with_limits(mut self, use_limits: bool) -> Self {
        self.use_limits = use_limits;
        self
    }

    /// Sets the number of restarts.
    #[must_use]
    pub const fn with_restarts(mut self, restarts: u32) -> Self {
        self.restarts = restarts;
        self
    }

    /// Records the error of each iteration.
    #[must_use]
    pub const fn with_recorded_errors(mut self, record: bool) -> Self {
        self.record_errors = record;
        self
    }

    /// Sets the largest angle change per iteration (radians).
    #[must_use]
    pub const fn with_max_angle_step(mut self, max_angle_step: f32) -> Self {
        self.max_angle_step = max_angle_step;
        self
    }

    /// Sets the largest error one step aims to remove, as a fraction of the reach.
    #[must_use]
    pub const fn with_max_error_step(mut self, max_error_step: f32) -> Self {
        self.max_error_step = max_error_step;
        self
    }

    /// Sets the number of iterations without progress after which a solve stalls.
    #[must_use]
    pub const fn with_stall_iterations(mut self, stall_iterations: u32) -> Self {
        self.stall_iterations = stall_iterations;
        self
    }

    /// Checks the settings as [`Solver::solve`] does before it touches a chain.
    ///
    /// # Errors
    /// [`SolveError::InvalidSettings`] naming the first setting out of range.
    pub fn validate(&self) -> Result<(), SolveError> {
        let bad = |what: &'static str| Err(SolveError::InvalidSettings(what));
        if !(self.step.is_finite() && self.step > 0.0) {
            return bad("step must be finite and positive");
        }
        if !self.epsilon.is_valid() {
            return bad("epsilon must be finite and not negative");
        }
        if !(self.max_angle_step.is_finite() && self.max_angle_step > 0.0) {
            return bad("max_angle_step must be finite and positive");
        }
        if !(self.max_error_step > 0.0) {
            return bad("max_error_step must be positive");
        }
        if !(self.rest_weight.is_finite() && self.rest_weight >= 0.0) {
            return bad("rest_weight must be finite and not negative");
        }
        match self.method {
            Method::PseudoInverse { threshold } if !(0.0..1.0).contains(&threshold) => {
                // (At 1 or more every singular value is dropped: the chain would never move.)
                bad("pseudo-inverse threshold must be at least 0 and below 1")
            }
            Method::DampedLeastSquares { lambda } if !(lambda.is_finite() && lambda >= 0.0) => {
                bad("lambda must be finite and not negative")
            }
            Method::SelectivelyDamped { gamma_max } if !(gamma_max.is_finite() && gamma_max > 0.0) => {
                bad("gamma_max must be finite and positive")
            }
            _ => Ok(()),
        }
    }
}

impl Default for SolveSettings {
    fn default() -> Self {
        Self {
            method: Method::default(),
            step: 1.0,
            epsilon: Tolerance::default(),
            max_iterations: Self::DEFAULT_MAX_ITERATIONS,
            max_angle_step: Self::DEFAULT_MAX_ANGLE_STEP,
            max_error_step: Self::DEFAULT_MAX_ERROR_STEP,
            rest_weight: 0.0,
            settle_iterations: Self::DEFAULT_SETTLE_ITERATIONS,
            use_limits: true,
            stall_iterations: Self::DEFAULT_STALL_ITERATIONS,
            restarts: Self::DEFAULT_RESTARTS,
            record_errors: false,
        }
    }
}

/// Why a solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StopReason {
    /// The error fell below epsilon.
    Reached,
    /// `max_iterations` ran out.
    MaxIterations,
    /// The error stopped improving (typically: the target is out of reach or blocked by limits).
    Stalled,
    /// The target is beyond the chain's reach and the effector is within epsilon of the nearest
    /// any pose can come: the distance from the first free joint's pivot to the target less the
    /// reach. No step could gain more than epsilon (a reached solve's margin too), so the solve
    /// ends there rather than on the slow last stretch to a straight, singular pose.
    OutOfReach,
}

/// The outcome of a solve that ran.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct SolveReport {
    /// Whether the final error is within epsilon.
    pub reached: bool,
    /// Final distance between effector and target, world units.
    pub error: f32,
    /// The tolerance that was applied, world units.
    pub epsilon: f32,
    /// Iterations performed, over all attempts: each evaluates a pose and usually takes a
    /// step (the iterations that undo a step, or start a restart from its new pose, count too).
    pub iterations: u32,
    /// Restarts used (see [`SolveSettings::restarts`]).
    pub restarts: u32,
    /// Why it stopped.
    pub stop: StopReason,
    /// The chain's reach, world units.
    pub reach: f32,
    /// The error before each iteration and after the last (`iterations + 1` values) when
    /// [`SolveSettings::record_errors`] is set, else empty. The last value is the error of the
    /// pose returned, [`error`](Self::error) (when the solve ends on a step it does not keep,
    /// the pose it returns is an earlier one).
    pub errors: Vec<f32>,
}

/// Why a solve could not run. The chain's angles are left exactly as they were.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum SolveError {
    /// The chain has no links.
    EmptyChain,
    /// The target has a NaN or infinite coordinate.
    NonFiniteTarget,
    /// The base transform or the effector offset has a NaN or infinite value.
    NonFiniteBase,
    /// A joint's translation, rest rotation, axis frame, scale or angles are not finite.
    NonFiniteJoint {
        /// Index of the link.
        link: usize,
    },
    /// A reversed link has a zero scale (or one so small, below about 3e-39, that its
    /// reciprocal overflows), so its inverse does not exist in f32.
    SingularScale {
        /// Index of the link.
        link: usize,
    },
    /// A joint's rest rotation or axis frame is not a unit quaternion (its squared length off
    /// 1 by more than 1e-4): the solve and [`Chain::effector_position`](super::Chain::effector_position)
    /// would measure different poses. Normalise it.
    NonUnitRotation {
        /// Index of the link.
        link: usize,
    },
    /// A free angle has `min > max`, a NaN limit, or limits that leave no angle within
    /// ±[`WOUND`](super::WOUND) radians (`min = +∞` or `max = −∞`: no angle at all).
    InvalidLimits {
        /// Index of the link.
        link: usize,
        /// Which angle (0, 1, 2).
        axis: usize,
    },
    /// A free angle has a stiffness that is NaN, zero, negative, or so small (below about
    /// 3e-39) that its weight, the reciprocal, overflows.
    InvalidStiffness {
        /// Index of the link.
        link: usize,
        /// Which angle (0, 1, 2).
        axis: usize,
    },
    /// No joint on the chain has a free angle.
    NoFreeDof,
    /// [`Chain::previous`](super::Chain::previous) is not empty and does not have one finite
    /// set of angles per link.
    InvalidPrevious,
    /// A joint with free angles coincides with the effector (every bone between them has zero
    /// length), so turning it cannot move the effector.
    ZeroLengthBone {
        /// Index of the link.
        link: usize,
    },
    /// A setting is out of range.
    InvalidSettings(&'static str),
}

impl fmt::Display for SolveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyChain => write!(f, "the chain has no joints"),
            Self::NonFiniteTarget => write!(f, "the target position is NaN or infinite"),
            Self::NonFiniteBase => {
                write!(f, "the chain's base transform or effector offset is NaN or infinite")
            }
            Self::NonFiniteJoint { link } => {
                write!(f, "joint {link} has a NaN or infinite translation, rotation, scale or angle")
            }
            Self::SingularScale { link } => {
                write!(
                    f,
                    "joint {link} has a zero scale (or one whose reciprocal overflows) and is walked in reverse, so it cannot be inverted"
                )
            }
            Self::NonUnitRotation { link } => {
                write!(f, "joint {link} has a rest or frame quaternion that is not of unit length")
            }
            Self::InvalidLimits { link, axis } => {
                write!(
                    f,
                    "joint {link} angle {axis}: limits are NaN, min > max, or leave no angle within ±1e4 rad"
                )
            }
            Self::InvalidStiffness { link, axis } => {
                write!(
                    f,
                    "joint {link} angle {axis}: stiffness must be positive, at least 3e-39 (infinity locks the angle)"
                )
            }
            Self::NoFreeDof => write!(f, "no joint on the chain has a free angle: give at least one a Dof"),
            Self::InvalidPrevious => {
                write!(f, "the chain's previous pose must be empty or one finite set of angles per link")
            }
            Self::ZeroLengthBone { link } => write!(
                f,
                "joint {link} sits on the effector (zero-length bones), so it cannot move it; \
                 end the chain further out or set an effector offset"
            ),
            Self::InvalidSettings(what) => write!(f, "invalid solver settings: {what}"),
        }
    }
}

impl core::error::Error for SolveError {}

/// A free angle (an unknown of the solve, in the same order as the kinematics' `theta`): its
/// weight (inverse stiffness) and its limits.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct FreeDof {
    pub weight: f32,
    /// The angle's limits (copied from the joint: read in every step's inner loops).
    pub min: f32,
    pub max: f32,
}

/// Reusable solver state. Keep one per thread and call [`Solver::solve`] as often as needed:
/// after the first solve of a given chain size it allocates nothing (except, with
/// [`SolveSettings::record_errors`], the report's error history). A chain with the same
/// joints as the last one it prepared (the same rig: any start angles, any base of the same
/// kind, the same `use_limits`) skips the validation and set-up of the joints, which on short
/// chains is a good part of a solve; the results are bit for bit those of a fresh solver.
#[derive(Clone, Debug, Default)]
pub struct Solver {
    pub(super) kin: Kinematics,
    pub(super) dofs: Vec<FreeDof>,
    /// What the step keeps per free angle, four angles at a time: chunk `j` holds angles
    /// `4j..4j + 4` in its lanes (`theta`'s padding: zeros past the last angle).
    chunks: Vec<DofChunk>,
    /// The unknowns of the best pose so far.
    best: Vec<f32>,
    /// The pose to keep while the current one is tried: the last accepted pose of the damped
    /// least-squares trust region, or the best pose so far for the other methods.
    saved: Vec<f32>,
    below: Vec<f32>,
    /// The chain last prepared without error, to recognise the same joints again.
    prepared: Prepared,
    /// The lanes of [`Solver::solve_batch`].
    pub(super) batch: super::batch::Batch,
    /// The base translation of the chain prepared last: the kinematics work relative to it.
    pub(super) origin: Vec3A,
    /// The first restart's pose, from [`Chain::previous`](super::Chain::previous), laid out as
    /// `theta`; empty when there is none or it is the start pose.
    previous: Vec<f32>,
}

/// The chain a [`Solver`] last prepared without error. A chain with the same joints (any start
/// angles, any base of the same kind; see [`same_joints`]) and the same `use_limits` reuses
/// that preparation: only the start pose and the base are copied in.
#[derive(Clone, Debug, Default)]
struct Prepared {
    valid: bool,
    chain: Chain,
    /// Per link, the bitmask of its unknowns.
    unknown: Vec<u8>,
    use_limits: bool,
}

/// Four free angles as the step sees them, one per lane (see [`Solver::chunks`]). In the lanes
/// past the last angle every field is zero but the limits, which are infinite.
#[derive(Clone, Copy, Debug, Default)]
struct DofChunk {
    /// Weight (inverse stiffness) and limits, from the joints.
    weight: Vec4,
    min: Vec4,
    max: Vec4,
    /// +1 where the last update clamped the angle at max, −1 at min, else 0.
    clamped: Vec4,
    /// Jacobian columns of the current iteration.
    col: V3x4,
    /// Weight applied this iteration (0 for an angle left out at a limit).
    active: Vec4,
    /// Angle changes of the current iteration.
    delta: Vec4,
}

/// What one iteration of a solve does next, decided by [`Control::decide`].
#[derive(Clone, Copy, Debug)]
pub(crate) enum Decision {
    /// Take a least-squares step towards the error vector times `scale` (1, or less to cap the
    /// step's aim at `max_error_step · reach`) with damping `lambda`; with `keep_current` the
    /// current pose is to be kept (moved to the saved buffer).
    /// `pull` scales the rest-pose pull (1; less after steps that left epsilon, more after
    /// steps that stayed within it).
    Step { scale: f32, lambda: f64, keep_current: bool, pull: f32 },
    /// Progress stalled: no step (the caller goes on to [`Control::after_step`] with `None`).
    Skip,
    /// Stop the solve.
    Stop(StopReason),
}

/// The pose buffers of one solve, as the control needs them: the current pose, the saved pose
/// (see [`Solver::saved`]) and the best pose of earlier attempts.
pub(crate) trait Poses {
    /// Exchanges the current and the saved pose.
    fn swap_saved(&mut self);
    /// Copies the current pose (or, without `from_current`, the saved one) to the best pose.
    fn save_best(&mut self, from_current: bool);
    /// Copies the best pose to the current one.
    fn restore_best(&mut self);
    /// Sets the current pose to restart number `seed`'s pseudo-random pose.
    fn randomize(&mut self, seed: u32);
}

/// Everything of one solve except its arithmetic: the stopping rules, the trust region of the
/// damped least squares, stall detection, restarts and the choice of the pose to keep. One per
/// solve, shared by [`Solver::solve`] and each lane of [`Solver::solve_batch`], so both take the
/// same decisions from the same errors.
#[derive(Clone, Debug, Default)]
pub(crate) struct Control {
    epsilon: f32,
    /// Largest error vector a step aims at (`max_error_step · reach`).
    max_error: f32,
    /// Base damping (damped least squares), 0 otherwise.
    lambda: f64,
    /// Whether the trust region runs (damped least squares).
    adaptive: bool,
    max_boost: f64,
    /// Levenberg-Marquardt style trust region for damped least squares: a step that makes
    /// the error grow is undone and the damping raised, up to `max_boost`; accepted steps lower
    /// it again, never below `lambda`. A step that grows the error with the damping already at
    /// its largest is kept (without a rest-pose pull: with one, it is undone and the pull cut),
    /// and stall detection ends a solve that goes on like that. Keeps small damping fast near
    /// the target and stable near singular (stretched-out) poses.
    boost: f64,
    accepted_error: f32,
    restarts_allowed: u32,
    /// The iteration of the first pose within epsilon of the least error any pose can have, for
    /// a target beyond reach (see [`Floor`]; `u32::MAX` until there is one).
    near_floor_since: u32,
    /// Whether the accepted pose of the trust region is within epsilon of that floor.
    accepted_at_floor: bool,
    /// Whether a pulled step from a pose at the floor made the error grow (see
    /// [`undo_step`](Self::undo_step)): the solve stops at that pose.
    floor_settled: bool,
    /// Iterations (angle updates) so far.
    iterations: u32,
    restarts: u32,
    best_error: f32,
    /// The error a pose must be below to replace the best pose (one within epsilon always
    /// does): the best error within the attempt that found it, and a margin below it
    /// ([`RESTART_MARGIN`]) for a later attempt.
    best_bar: f32,
    /// Largest null-space angle change of the last step (infinite until a step is taken).
    null_motion: f32,
    /// The factor of the rest-pose pull (see [`undo_step`](Self::undo_step) and
    /// [`adjust_pull`](Self::adjust_pull)).
    pull: f32,
    /// The error of the previous pose (read without the trust region).
    last_error: f32,
    /// Whether this attempt has seen a pose within epsilon.
    inside: bool,
    /// The iteration of this attempt's first pose within epsilon (with a pull).
    inside_since: u32,
    settle_iterations: u32,
    /// Whether the solve has a rest-pose pull.
    pulling: bool,
    /// Largest [`pull`](Self::pull): `1 / rest_weight` (at least 1, finite), where the pull's
    /// gain is 1.
    max_pull: f32,
    /// Whether the last step was undone and the pull cut.
    pull_undone: bool,
    stall_reference: f32,
    stall_since: u32,
    /// Whether the current pose is the one to keep (the accepted pose of the trust region, or
    /// the best pose without one). A step then writes the new pose into the spare buffer and
    /// swaps, so the kept pose moves to `saved` without a copy; otherwise it stays in `saved`.
    current_is_saved: bool,
    errors: Vec<f32>,
    max_iterations: u32,
    stall_iterations: u32,
    record_errors: bool,
}

impl Control {
    /// The control of a solve of a chain with the given reach, whose first free pivot is
    /// `pivot_distance` from the target.
    pub fn new(settings: &SolveSettings, reach: f32, pivot_distance: f32) -> Self {
        let mut control = Self::default();
        control.reset(settings, reach, pivot_distance);
        control
    }

    /// [`new`](Self::new) in place.
    pub fn reset(&mut self, settings: &SolveSettings, reach: f32, pivot_distance: f32) {
        let (lambda, adaptive) = match settings.method {
            Method::DampedLeastSquares { lambda } => (f64::from(lambda * reach), true),
            _ => (0.0, false),
        };
        self.errors.clear();
        if settings.record_errors {
            // Most solves stop early: a huge `max_iterations` must not reserve gigabytes.
            self.errors.reserve(settings.max_iterations.min(256) as usize + 1);
        }
        self.epsilon = settings.epsilon.resolve(reach);
        self.max_error = settings.max_error_step * reach;
        self.lambda = lambda;
        self.adaptive = adaptive;
        self.max_boost = if lambda > 0.0 { f64::from(reach) * 2.0 / lambda } else { 1.0 };
        self.boost = 1.0;
        self.accepted_error = f32::INFINITY;
        self.allow_restarts(settings, reach, pivot_distance);
        self.near_floor_since = u32::MAX;
        self.accepted_at_floor = false;
        self.floor_settled = false;
        self.iterations = 0;
        self.restarts = 0;
        self.best_error = f32::INFINITY;
        self.best_bar = f32::INFINITY;
        self.pulling = settings.rest_weight > 0.0;
        self.null_motion = if self.pulling { f32::INFINITY } else { 0.0 };
        self.pull = 1.0;
        self.max_pull = if self.pulling { settings.rest_weight.recip().clamp(1.0, f32::MAX) } else { 1.0 };
        self.pull_undone = false;
        self.last_error = f32::INFINITY;
        self.inside = false;
        self.inside_since = 0;
        self.settle_iterations = settings.settle_iterations;
        self.stall_reference = f32::INFINITY;
        self.stall_since = 0;
        self.current_is_saved = false;
        self.max_iterations = settings.max_iterations;
        self.stall_iterations = settings.stall_iterations;
        self.record_errors = settings.record_errors;
    }

    /// Sets whether restarts may be used, from the distance between the first free pivot and
    /// the target (as [`new`](Self::new) does).
    pub fn allow_restarts(&mut self, settings: &SolveSettings, reach: f32, pivot_distance: f32) {
        // Beyond the reach sphere no pose does better than stretching out: restarts cannot help.
        self.restarts_allowed = if pivot_distance > reach { 0 } else { settings.restarts };
    }

    /// Trust region: whether the last step made the error grow and is to be undone. The caller
    /// then swaps the saved pose back in and re-runs the forward pass.
    ///
    /// A pose within epsilon is never undone: there the task is met, and what moves the angles
    /// is the rest-pose pull, whose null-space step grows the error a little (second order,
    /// e.g. from 2e-7 to 4e-7 m against an epsilon of 6e-4 m). Undoing it would freeze a
    /// reached pose wherever the approach left it, and cost every warm-started solve a
    /// series of rejected steps. A step that leaves epsilon from a pose within it is undone,
    /// and the pull cut to a quarter (steps well within epsilon double it again, see
    /// [`adjust_pull`](Self::adjust_pull); a restart resets it; see [`MIN_PULL`]).
    ///
    /// Outside epsilon the pull is cut so as to get there: a step that grows the error with
    /// the damping already at its largest is undone and the pull cut to a quarter, and an
    /// accepted step near the target that removes less than 5% of the error (however damped)
    /// halves it (see [`SLOW_PROGRESS`]). The first pose within epsilon gives the pull its full
    /// strength back (see [`adjust_pull`](Self::adjust_pull)). A target out of reach is never
    /// within epsilon: there the pull ends up weak. Once the accepted pose is at the floor of a
    /// target beyond reach (within epsilon of the least error any pose can have, see
    /// [`Floor`]), a pulled step that makes the error grow is undone and the solve stops at that
    /// pose: there the growth is the pull's second-order drift, which the task cannot take back
    /// (it already does the best it can) and which damping does not shrink. A solve from its own
    /// result then takes one iteration, where cutting the pull step by step took eight.
    #[inline]
    pub fn undo_step(&mut self, error: f32) -> bool {
        if self.adaptive && self.iterations > 0 {
            // (Written so that a NaN error, from a forward pass that overflowed, counts as worse.)
            let worse = !(error <= self.accepted_error) && !(error <= self.epsilon);
            // (`null_motion` is 0 after a step that did not pull, or once the pull is cut off.)
            let pulled = self.pulling && self.pull > MIN_PULL && self.null_motion > 0.0;
            if worse {
                // At the floor beyond reach: back to the accepted pose, and stop there.
                if pulled && self.accepted_at_floor {
                    self.current_is_saved = true;
                    self.floor_settled = true;
                    return true;
                }
                // The pull is cut, not the damping raised, when the step left epsilon from a
                // pose within it (there it is the pull that took the effector out: the task
                // part aims at the target, though an angle clamped at a limit can also break
                // the projection), and when even the largest damping leaves the step worse
                // (what is left of it is mostly the pull's second-order drift: on a long
                // chain, millimetres; a 30-joint chain used to go back and forth between 2e-3
                // and 4e-3 m against an epsilon of 1e-3 until it stalled). Damping would not
                // shrink the pull, which goes through the undamped pseudo-inverse.
                if pulled && (self.accepted_error <= self.epsilon || self.boost >= self.max_boost) {
                    self.current_is_saved = true;
                    self.pull *= 0.25;
                    self.pull_undone = true;
                    return true;
                }
                if self.boost < self.max_boost {
                    self.current_is_saved = true;
                    self.boost = (self.boost * 4.0).min(self.max_boost);
                    self.pull_undone = true;
                    return true;
                }
            } else if pulled
                && !(error <= self.epsilon)
                && error < self.max_error
                && error > SLOW_PROGRESS * self.accepted_error
            {
                // Near the target (the step aims at the whole error) a step that removes less
                // than 5% of it: the task and the pull's drift have come to a standstill short
                // of epsilon (with a strong pull, 0.5, it used to leave 2.8% of reachable
                // targets missed at `max_iterations`). The pull is halved, also when it is the
                // damping boost that slows the task: the drift then holds it off all the more.
                // (Requiring no boost measured 98.9% reached with a pull of 0.2, as before.)
                self.pull *= 0.5;
            }
            self.boost = (self.boost * 0.5).max(1.0);
        }
        false
    }

    /// The rest-pose pull's factor, from the current pose's error (see
    /// [`undo_step`](Self::undo_step)).
    fn adjust_pull(&mut self, error: f32) {
        if error <= self.epsilon {
            if !self.inside {
                // The cuts outside epsilon were to get here: from the first pose within it the
                // pull settles the pose at full strength (and is cut again only by a step that
                // leaves epsilon). The motion of a weakened pull says nothing about whether
                // the full one has settled.
                self.inside = true;
                self.inside_since = self.iterations;
                if self.pull < 1.0 {
                    self.pull = 1.0;
                    self.null_motion = f32::INFINITY;
                }
            } else if self.adaptive && !self.pull_undone {
                // A step within epsilon that stayed there: the pull may go faster. Its fixed
                // point (the pose nearest rest among those that reach) does not depend on the
                // gain, only the number of steps to it does; at `rest_weight · pull = 1` a step
                // is the whole null-space projection of the way back to rest. Faster only while
                // the pull's drift leaves the error within a quarter of epsilon, slower (not
                // below its own gain) beyond half of it, so that it does not end the solve at
                // the edge of epsilon. (Doubling anywhere within epsilon, tighter bands, and a
                // cap after a failed step all measured worse; see the commit history.)
                if error <= 0.25 * self.epsilon {
                    self.pull = (self.pull * 2.0).min(self.max_pull);
                } else if error > 0.5 * self.epsilon && self.pull > 1.0 {
                    self.pull = (self.pull * 0.5).max(1.0);
                }
            }
        } else if !self.adaptive && error > self.last_error && self.null_motion > 0.0 && self.pull > MIN_PULL
        {
            // Without a trust region no step is undone, but one that grew the error outside
            // epsilon cuts the pull, as `undo_step` does: its second-order drift can otherwise
            // keep a long chain from ever getting within epsilon.
            self.pull *= 0.25;
        }
        self.last_error = error;
        self.pull_undone = false;
    }

    /// What to do with the current pose, whose error (distance to the target) is `error`, that
    /// error less the least any pose can have being `excess` (see [`Floor::excess`]).
    ///
    /// Always inlined: called, it returned its `Decision` through the stack, and the step read
    /// it back at once with wider loads than the stores that wrote it (a store-forwarding
    /// stall: 8% of the samples in `Solver::solve` on the 7-DOF arm under `perf record`).
    #[inline(always)]
    pub fn decide(&mut self, error: f32, excess: f32) -> Decision {
        // The trust region accepts a pose that lowers the error, and any pose within epsilon
        // (see `undo_step`): a later step leaving epsilon goes back to the latest such pose.
        if self.adaptive && (error <= self.accepted_error || error <= self.epsilon) {
            self.accepted_error = error;
            self.accepted_at_floor = excess <= self.epsilon;
            self.current_is_saved = true;
        }
        if self.record_errors {
            self.errors.push(error);
        }
        // The best pose is the one with least error (after a restart, only one below the bar,
        // see `best_bar`), or the latest one within epsilon (with a rest-pose pull, later
        // poses within epsilon are more natural). With the trust
        // region the accepted pose is the best of this attempt and is saved only when an
        // attempt ends (a restart), not every iteration.
        if !self.adaptive && (error < self.best_bar || error <= self.epsilon) {
            self.best_error = error;
            self.best_bar = error;
            self.current_is_saved = true;
        }
        if self.pulling {
            self.adjust_pull(error);
        }
        // (With a pull, a pose within epsilon has set `inside_since` in `adjust_pull`; without
        // one `null_motion` is 0.)
        if error <= self.epsilon
            && (self.null_motion <= NULL_SPACE_SETTLED
                || self.iterations >= self.max_iterations
                || self.iterations - self.inside_since >= self.settle_iterations)
        {
            return Decision::Stop(StopReason::Reached);
        }
        // Beyond reach, within epsilon of the least error any pose can have: no step can gain
        // more than epsilon. With a pull, as within epsilon, once it has settled or had its
        // `settle_iterations`. (No restart can come after: beyond reach none is allowed.)
        if excess <= self.epsilon {
            self.near_floor_since = self.near_floor_since.min(self.iterations);
            if self.null_motion <= NULL_SPACE_SETTLED
                || self.floor_settled
                || self.iterations >= self.max_iterations
                || self.iterations - self.near_floor_since >= self.settle_iterations
            {
                return Decision::Stop(StopReason::OutOfReach);
            }
        }
        if self.iterations >= self.max_iterations {
            return Decision::Stop(StopReason::MaxIterations);
        }
        if error < self.stall_reference * STALL_FACTOR {
            self.stall_reference = error;
            self.stall_since = self.iterations;
        } else if self.iterations - self.stall_since >= self.stall_iterations {
            return Decision::Skip;
        }
        // (Times 1 changes no bit: the step aims at the error vector itself.)
        let scale = if error > self.max_error { self.max_error / error } else { 1.0 };
        Decision::Step {
            scale,
            lambda: self.lambda * self.boost,
            keep_current: self.current_is_saved,
            pull: self.pull,
        }
    }

    /// After the step (`None`: no step could be taken, else the largest null-space angle
    /// change): stops, restarts from a new pose, or goes on. On `None` the caller runs the
    /// forward pass for the next iteration.
    #[inline]
    pub fn after_step(
        &mut self,
        step: Option<f32>,
        error: f32,
        poses: &mut impl Poses,
    ) -> Option<StopReason> {
        if let Some(mut null) = step {
            if self.pulling && self.pull > 1.0 {
                // The motion at the pull's own gain (the step's null-space part is linear in
                // it): whether the next solve, which starts at that gain, has anything to do.
                null /= self.pull;
            }
            if error <= self.epsilon && null <= NULL_SPACE_SETTLED && self.current_is_saved {
                // The pose the step started from is within epsilon, and the rest-pose pull has
                // settled: keep that pose (in `saved`, since the step wrote its own in place of
                // the current one), so that a solve started at its own result changes nothing.
                poses.swap_saved();
                return Some(StopReason::Reached);
            }
            self.null_motion = null;
            self.current_is_saved = false;
        } else if error <= self.epsilon {
            return Some(StopReason::Reached);
        } else {
            if self.restarts >= self.restarts_allowed {
                return Some(StopReason::Stalled);
            }
            self.restarts += 1;
            if self.adaptive && (self.accepted_error < self.best_bar || self.accepted_error <= self.epsilon) {
                self.best_error = self.accepted_error;
                poses.save_best(self.current_is_saved);
            }
            self.best_bar = self.best_error * (1.0 - RESTART_MARGIN);
            if self.current_is_saved {
                // Keep the saved pose (the best so far without the trust region).
                poses.swap_saved();
                self.current_is_saved = false;
            }
            poses.randomize(self.restarts);
            self.accepted_error = f32::INFINITY;
            self.boost = 1.0;
            self.pull = 1.0;
            self.last_error = f32::INFINITY;
            self.inside = false;
            self.stall_reference = f32::INFINITY;
            self.stall_since = self.iterations;
        }
        self.iterations += 1;
        None
    }

    /// Ends the solve, whose current pose has error `error`: puts the pose to keep in the
    /// current buffer (the best pose seen, a later attempt's only where it cleared
    /// [`RESTART_MARGIN`]: a diverging step never leaves the chain worse than it started; a
    /// final pose within epsilon is kept as it is, being the most natural one) and reports.
    pub fn finish(
        &mut self,
        mut error: f32,
        stop: StopReason,
        reach: f32,
        poses: &mut impl Poses,
    ) -> SolveReport {
        let epsilon = self.epsilon;
        // (When the current pose is the saved one its error is the saved error, so the saved
        // buffer is only read when it holds the saved pose.)
        // (A NaN error is worse than any other.)
        if self.adaptive
            && self.accepted_error.is_finite()
            && !(error <= self.accepted_error)
            && !(error <= epsilon)
        {
            poses.swap_saved();
            error = self.accepted_error;
        }
        if self.best_error.is_finite() && !(error <= self.best_bar) && !(error <= epsilon) {
            if self.adaptive {
                poses.restore_best();
            } else {
                poses.swap_saved();
            }
            error = self.best_error;
        }
        // The history ends at the pose returned.
        if let Some(last) = self.errors.last_mut() {
            *last = error;
        }
        let reached = error <= epsilon;
        SolveReport {
            reached,
            error,
            epsilon,
            iterations: self.iterations,
            restarts: self.restarts,
            stop: if reached { StopReason::Reached } else { stop },
            reach,
            errors: core::mem::take(&mut self.errors),
        }
    }
}

/// The least error any pose can have, for a target beyond the reach sphere about the first free
/// pivot: the effector is never farther from that pivot than the reach (the sum of the link
/// lengths below it; the joints above it do not move), so never nearer the target than the
/// pivot's distance to it less the reach.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Floor {
    /// The target less the pivot (`b`); zero for a target within reach.
    to_target: Vec3A,
    /// `‖b‖`.
    distance: f32,
    pivot: Vec3A,
    reach: f32,
    beyond: bool,
}

impl Floor {
    /// The floor of a target relative to the first free pivot (both relative to the same origin).
    pub fn new(target: Vec3A, pivot: Vec3A, reach: f32) -> Self {
        let to_target = target - pivot;
        let distance = error_length(to_target);
        // (Not beyond for a NaN distance: no floor.)
        Self { to_target, distance, pivot, reach, beyond: distance > reach }
    }

    /// How far the error `error` (of the error vector `e`, with the effector at `effector`) is
    /// above the floor; +∞ for a target within reach. Computed from the identity
    /// `‖b‖ − ‖a‖ = (b − a)·(a + b) / (‖a‖ + ‖b‖)` with `a = e` and `b − a` the effector less the
    /// pivot, not as the difference of two distances: at a distance where f32 cannot tell the
    /// reach from rounding (a target 10⁷ reaches out) that difference would be noise (0 at once,
    /// ending the solve before the chain turned towards the target); this is accurate to about
    /// 10⁻⁷ of the reach. (In halves, and normalized before the lever multiplies it: nothing
    /// overflows.)
    #[inline]
    pub fn excess(&self, e: Vec3A, error: f32, effector: Vec3A) -> f32 {
        if !self.beyond {
            return f32::INFINITY;
        }
        // (a + b) / (‖a‖ + ‖b‖) is at most 1 long: its product with the effector's lever cannot
        // overflow.
        let toward = (e * 0.5 + self.to_target * 0.5) / (error * 0.5 + self.distance * 0.5);
        self.reach - (effector - self.pivot).dot(toward)
    }
}

impl Poses for Solver {
    fn swap_saved(&mut self) {
        core::mem::swap(&mut self.kin.theta, &mut self.saved);
    }

    fn save_best(&mut self, from_current: bool) {
        let from = if from_current { &self.kin.theta } else { &self.saved };
        self.best.copy_from_slice(from);
    }

    fn restore_best(&mut self) {
        self.kin.theta.copy_from_slice(&self.best);
    }

    fn randomize(&mut self, seed: u32) {
        if seed == 1 && !self.previous.is_empty() {
            self.kin.theta[..self.previous.len()].copy_from_slice(&self.previous);
        } else {
            random_pose(&self.dofs, seed, |k, angle| self.kin.theta[k] = angle);
        }
        for chunk in &mut self.chunks {
            chunk.clamped = Vec4::ZERO;
        }
    }
}

/// An error that does not fall below this fraction of the best so far is no progress.
const STALL_FACTOR: f32 = 0.999;

/// How much nearer the target (relative to its error) a restart's pose must come than the best
/// pose of the attempts before it to replace it, unless it reaches.
pub(crate) const RESTART_MARGIN: f32 = 0.1;
/// With a rest-pose pull, a reached solve goes on while the pull still turns some angle by more
/// than this many radians per iteration.
const NULL_SPACE_SETTLED: f32 = 1e-3;
/// Once failed steps have cut the rest-pose pull's factor to this or below (about 1e-3 after
/// five cuts in a row, with no step within epsilon doubling it in between), the trust region
/// no longer cuts it: within epsilon it raises the damping instead, and with the damping at
/// its largest it keeps the step.
const MIN_PULL: f32 = 1e-3;
/// Outside epsilon, near the target, an accepted step that leaves more than this fraction of
/// the error halves the rest-pose pull.
const SLOW_PROGRESS: f32 = 0.95;
/// Angles within this distance of a limit count as sitting on it, radians.
pub(crate) const LIMIT_TOLERANCE: f32 = 1e-6;
/// A joint whose pivot is closer to the effector than this fraction of the chain's length is
/// on the effector.
pub(crate) const ZERO_LENGTH: f32 = 1e-6;

impl Solver {
    /// A solver with empty buffers.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the chain's free angles so that its effector reaches `target` (world space).
    ///
    /// On `Err` nothing was changed. On `Ok` the angles are the best pose found (a restart's
    /// only where it reaches or is clearly better, see [`SolveSettings::restarts`]), always within
    /// limits when [`SolveSettings::use_limits`] is set: its error is never above that of the
    /// starting pose (clamped into the limits), except that with a rest-pose pull a pose within
    /// epsilon nearer the rest pose is kept over a closer one.
    pub fn solve(
        &mut self,
        chain: &mut Chain,
        target: Vec3,
        settings: &SolveSettings,
    ) -> Result<SolveReport, SolveError> {
        settings.validate()?;
        self.prepare(chain, target, settings)?;
        // Relative to the base's origin, as the kinematics are.
        let target = Vec3A::from(target) - self.origin;
        let (reach, pivot) = self.prepare_reach(chain)?;
        let mut control = Control::new(settings, reach, pivot.distance(target));
        let floor = Floor::new(target, pivot, reach);
        let stop = loop {
            let mut e = target - self.kin.effector;
            let mut error = error_length(e);
            if control.undo_step(error) {
                // Back to the accepted pose, kept in `saved` since the step.
                self.swap_saved();
                self.kin.forward();
                e = target - self.kin.effector;
                error = error_length(e);
            }
            let step = match control.decide(error, floor.excess(e, error, self.kin.effector)) {
                Decision::Stop(reason) => break reason,
                Decision::Skip => None,
                Decision::Step { scale, lambda, keep_current, pull } => self.step(
                    e * scale,
                    lambda,
                    settings,
                    keep_current,
                    (settings.rest_weight * pull).min(1.0),
                ),
            };
            if let Some(reason) = control.after_step(step, error, self) {
                break reason;
            }
            self.kin.forward();
        };
        let report = control.finish(error_length(target - self.kin.effector), stop, reach, self);
        // The only write to the chain: the result, and a locked angle that started out of its
        // limits clamped into them.
        self.kin.write_angles(self.kin.theta.iter().copied(), chain, settings.use_limits);
        Ok(report)
    }

    /// Validates the input, lists the free angles and copies the chain (its start pose clamped
    /// into the limits) into the kinematics, relative to the base's origin (kept in `origin`).
    /// The chain itself is not changed.
    pub(super) fn prepare(
        &mut self,
        chain: &Chain,
        target: Vec3,
        settings: &SolveSettings,
    ) -> Result<(), SolveError> {
        if chain.links.is_empty() {
            return Err(SolveError::EmptyChain);
        }
        if !target.is_finite() {
            return Err(SolveError::NonFiniteTarget);
        }
        if !(chain.base.is_finite() && chain.effector.is_finite()) {
            return Err(SolveError::NonFiniteBase);
        }
        if !valid_previous(chain) {
            return Err(SolveError::InvalidPrevious);
        }
        let prepared = &self.prepared;
        if prepared.valid
            && prepared.use_limits == settings.use_limits
            && same_joints(chain, &prepared.chain, &prepared.unknown)
            && self.kin.rebase(&chain.base)
        {
            // The joints were validated and listed when they were prepared: only the start
            // pose changes (and the base, which `rebase` took).
            self.kin.restart(chain, &prepared.unknown, settings.use_limits);
            self.clear_poses();
            self.take_previous(chain, settings.use_limits);
            self.origin = self.kin.recenter();
            return Ok(());
        }
        self.prepared.valid = false;
        self.prepared.unknown.clear();
        self.prepared.unknown.resize(chain.links.len(), 0);
        let unknowns = &mut self.prepared.unknown;
        // One pass: each joint is validated, its free angles listed in `dofs` and copied into
        // the kinematics as unknowns, in the same order (link, then angle).
        // Sized for the most free angles there can be and written by index; cut to length below.
        self.dofs.resize(3 * chain.links.len(), FreeDof::default());
        let dofs = &mut self.dofs;
        let mut count = 0;
        self.kin.prepare(chain, settings.use_limits, |i, link| {
            let j = &link.joint;
            if !j.is_finite() {
                return Err(SolveError::NonFiniteJoint { link: i });
            }
            let unit = |q: glam::Quat| (q.length_squared() - 1.0).abs() <= 1e-4;
            if !(unit(j.rest) && unit(j.frame)) {
                return Err(SolveError::NonUnitRotation { link: i });
            }
            // A reversed link divides by its scale: one whose reciprocal overflows (zero or
            // subnormal) cannot be undone.
            if link.direction == super::LinkDirection::Reversed && !j.scale.recip().is_finite() {
                return Err(SolveError::SingularScale { link: i });
            }
            let free = u32::from(j.dof.bits());
            if free == 0 {
                return Ok(Dof::NONE);
            }
            // All three axes at once; the first axis with a problem is reported, limits first.
            // `min <= max` is false for NaN limits too; `min = +∞` or `max = −∞` leaves no angle.
            let (min, max) = (Vec3A::from(j.min), Vec3A::from(j.max));
            let stiffness = Vec3A::from(j.stiffness);
            // Limits wholly beyond ±WOUND would hold the angle where f32 has lost most of its
            // fraction of a turn and the inner loop's sine is not accurate: not an angle either.
            let wound = Vec3A::splat(super::joint::WOUND);
            let some_angle = min.cmple(max) & min.cmple(wound) & max.cmpge(-wound);
            let bad_limits = free & !some_angle.bitmask();
            // A stiffness so small that its reciprocal (the angle's weight) overflows is as bad
            // as zero; an infinite one locks the angle (weight 0).
            let bad_stiffness =
                free & !(stiffness.cmpgt(Vec3A::ZERO) & stiffness.recip().cmplt(Vec3A::INFINITY)).bitmask();
            if bad_limits | bad_stiffness != 0 {
                let axis = (bad_limits | bad_stiffness).trailing_zeros() as usize;
                return Err(if bad_limits & 1 << axis != 0 {
                    SolveError::InvalidLimits { link: i, axis }
                } else {
                    SolveError::InvalidStiffness { link: i, axis }
                });
            }
            // An infinite stiffness locks the angle.
            let weight = stiffness.recip();
            let unknown = free & weight.cmpgt(Vec3A::ZERO).bitmask();
            for axis in 0..3 {
                if unknown & 1 << axis != 0 {
                    dofs[count] = FreeDof { weight: weight[axis], min: min[axis], max: max[axis] };
                    count += 1;
                }
            }
            unknowns[i] = unknown as u8;
            Ok(Dof::from_bits(unknown as u8))
        })?;
        self.dofs.truncate(count);
        if self.dofs.is_empty() {
            return Err(SolveError::NoFreeDof);
        }
        // Poses are stored as `theta`, padded like it.
        let padded = self.kin.theta.len();
        self.chunks.resize(padded / 4, DofChunk::default());
        for (chunk, dofs) in self.chunks.iter_mut().zip(self.dofs.chunks(4)) {
            // Built in registers: a vector load of floats just stored one by one would wait.
            // Past the last angle: weight 0, and no limits (so the limit test is not set off).
            let lanes = |f: fn(&FreeDof) -> f32, none: f32| {
                let lane = |l: usize| dofs.get(l).map_or(none, f);
                Vec4::new(lane(0), lane(1), lane(2), lane(3))
            };
            chunk.weight = lanes(|d| d.weight, 0.0);
            chunk.min = lanes(|d| d.min, f32::NEG_INFINITY);
            chunk.max = lanes(|d| d.max, f32::INFINITY);
        }
        self.best.resize(padded, 0.0);
        self.saved.resize(padded, 0.0);
        self.clear_poses();
        self.prepared.chain.clone_from(chain);
        self.prepared.use_limits = settings.use_limits;
        self.prepared.valid = true;
        self.take_previous(chain, settings.use_limits);
        self.origin = self.kin.recenter();
        Ok(())
    }

    /// Lays out the chain's previous pose (validated) as `theta`, into `previous`; empty when
    /// there is none or it is the start pose (a restart from there would repeat the first
    /// attempt).
    fn take_previous(&mut self, chain: &Chain, clamp: bool) {
        self.previous.clear();
        if chain.previous.is_empty() {
            return;
        }
        previous_pose(chain, &self.prepared.unknown, clamp, |_, angle| self.previous.push(angle));
        let start = &self.kin.theta[..self.previous.len()];
        if self.previous.iter().zip(start).all(|(a, b)| a.to_bits() == b.to_bits()) {
            self.previous.clear();
        }
    }

    /// The state a solve starts from, besides the start pose: no saved or best pose, no clamped
    /// angle.
    fn clear_poses(&mut self) {
        for chunk in &mut self.chunks {
            chunk.clamped = Vec4::ZERO;
        }
        self.best.fill(0.0);
        self.saved.fill(0.0);
    }

    /// The previous pose of the chain prepared last, laid out as `theta`, if it has one that
    /// is not its start pose.
    pub(super) fn previous_theta(&self) -> Option<&[f32]> {
        (!self.previous.is_empty()).then_some(&self.previous[..])
    }

    /// The bitmask of each link's unknowns in the chain prepared last.
    pub(super) fn prepared_unknowns(&self) -> &Vec<u8> {
        &self.prepared.unknown
    }

    /// First forward pass, the zero-length check, the reach and the first free pivot (world).
    pub(super) fn prepare_reach(&mut self, chain: &Chain) -> Result<(f32, Vec3A), SolveError> {
        self.kin.forward();
        // The effector in the world, too: a finite but huge base can put it beyond f32.
        if !(self.kin.effector.is_finite() && (self.origin + self.kin.effector).is_finite()) {
            return Err(SolveError::NonFiniteBase);
        }
        let (reach, first) = self.kin.reach(chain, &mut self.below);
        let total = self.below[0];
        let last = chain.links.len() - 1;
        let mut any_useful = false;
        // Link by link (the free angles are listed in link order): each link with a free angle.
        for (i, (link, &unknown)) in chain.links.iter().zip(&self.prepared.unknown).enumerate() {
            if unknown == 0 {
                continue;
            }
            let frame = pivot_frame(link, i);
            let length = self.below[frame];
            if length > ZERO_LENGTH * total && length > 0.0 {
                any_useful = true;
            } else if !(i == last && frame == last + 1) {
                // The end bone's own angles cannot move a point at its origin: that is normal.
                // Any other free joint on the effector is a modelling error.
                return Err(SolveError::ZeroLengthBone { link: i });
            }
        }
        if !any_useful {
            // Only the end bone is free, and its angles cannot move its own origin.
            return Err(SolveError::NoFreeDof);
        }
        let pivot = first.map_or(self.kin.effector, |i| self.kin.pivot(i));
        Ok((reach, pivot))
    }

    /// One least-squares step, with the rest-pose pull `beta`. Returns `None` when no angle can
    /// move, else the largest angle change due to the rest-pose pull alone (0 without one).
    ///
    /// With `keep_current` the current pose is moved to `saved` and the new one written in its
    /// place; otherwise the angles are updated in place.
    fn step(
        &mut self,
        e: Vec3A,
        lambda: f64,
        settings: &SolveSettings,
        keep_current: bool,
        beta: f32,
    ) -> Option<f32> {
        let use_limits = settings.use_limits;
        self.kin.columns_by_four(self.chunks.iter_mut().map(|chunk| &mut chunk.col));
        // A = J·W·Jᵀ, accumulated column by column in SIMD f32; solved in f32 when damping keeps
        // it well conditioned, else in f64.
        let (mut diag, mut off) = (Vec3A::ZERO, Vec3A::ZERO);
        let mut jz = Vec3A::ZERO;
        let mut any = 0;
        let e4 = V3x4::splat(e);
        for (chunk, theta) in self.chunks.iter_mut().zip(self.kin.theta.as_chunks::<4>().0) {
            let (c, theta, clamped) = (&chunk.col, Vec4::from_array(*theta), chunk.clamped);
            let mut w = chunk.weight;
            if use_limits {
                let at_max = theta.cmpge(chunk.max - Vec4::splat(LIMIT_TOLERANCE));
                let at_min = theta.cmple(chunk.min + Vec4::splat(LIMIT_TOLERANCE));
                // Only an angle on a limit needs the gradient test.
                if (at_max | at_min).any() {
                    let g = c.dot(e4);
                    let out_max = at_max & (clamped.cmpgt(Vec4::ZERO) | g.cmpgt(Vec4::ZERO));
                    let out_min = at_min & (clamped.cmplt(Vec4::ZERO) | g.cmplt(Vec4::ZERO));
                    w = Vec4::select(out_max | out_min, Vec4::ZERO, w);
                }
            }
            chunk.active = w;
            // Branch-free: an angle left out has w = 0 and adds nothing.
            any |= w.cmpgt(Vec4::ZERO).bitmask();
            // The six entries of w·c·cᵀ as two vectors, the diagonal and (xy, yz, zx), added
            // angle by angle in order.
            let wc = c.scale(w);
            let (d, o) = (wc.mul(*c).to_lanes(), wc.mul(c.yzx()).to_lanes());
            for (d, o) in d.into_iter().zip(o) {
                diag += d;
                off += o;
            }
            if beta > 0.0 {
                // J·z with z = −β·θ over the angles that take part.
                for ((c, w), theta) in c.to_lanes().into_iter().zip(w.to_array()).zip(theta.to_array()) {
                    if w > 0.0 {
                        jz += c * (-beta * theta);
                    }
                }
            }
        }
        if any == 0 {
            return None;
        }
        let [ax, ay, az] = sym_columns(diag, off);
        let a = Sym3::from_cols_f32(ax, ay, az);
        let e64 = DVec3::from(Vec3::from(e));
        let null_space = beta > 0.0 && settings.method != Method::Transpose;
        let mut cap = settings.max_angle_step;
        let to_f32 = |v: DVec3| Vec3A::from(v.as_vec3());
        // A's eigen-decomposition, computed at most once per step, where it is needed.
        let mut eigen = None;
        let mut eigen = || *eigen.get_or_insert_with(|| a.eigen_closed_form());
        // Task part: Δθ_task = W·Jᵀ·y.
        let y = match settings.method {
            Method::DampedLeastSquares { .. } => damped_solve(diag, off, lambda, e)?,
            Method::PseudoInverse { threshold } => {
                // With no singular value below the threshold (as a bound on `A` shows, the
                // usual case away from singular poses) the pseudo-inverse is the inverse: no
                // eigen-decomposition.
                let cut = f64::from(threshold) * f64::from(threshold);
                let direct = a.solve_if_conditioned(cut, e64);
                to_f32(direct.unwrap_or_else(|| pseudo_inverse(eigen(), threshold, e64)))
            }
            Method::SelectivelyDamped { gamma_max } => {
                cap = cap.min(gamma_max);
                // Where a bound on `A` shows that no direction would be clamped (near the
                // target, at a pose away from singular ones), SDLS is the inverse; where it
                // shows that none but the lowest would be (the usual case on the way there),
                // it needs that direction's eigenpair alone. The full eigen-decomposition is
                // left to the other steps (and to a null-space part that needs it).
                let direct = match a.sdls_split(e64, f64::from(gamma_max)) {
                    SdlsSplit::Unclamped(y) => Some(y),
                    SdlsSplit::Lowest { rest, u, lambda, along } => {
                        let ([sum], [max]) = self.clamp_sums([u]);
                        Some(rest + u * sdls_clamped(along, lambda, sum, max, f64::from(gamma_max)))
                    }
                    SdlsSplit::Unknown => None,
                };
                to_f32(direct.unwrap_or_else(|| self.sdls(eigen(), e64, gamma_max)))
            }
            Method::Transpose => {
                let ae = a.mul_vec(e64);
                let den = ae.length_squared();
                if !(den > 0.0) {
                    return None;
                }
                to_f32(e64 * (e64.dot(ae) / den))
            }
        };
        // Null-space part: Δθ_null = z − W·Jᵀ·A⁺·J·z, z = −β·θ.
        let y_null = if null_space {
            let threshold = match settings.method {
                Method::PseudoInverse { threshold } => threshold,
                _ => Method::DEFAULT_THRESHOLD,
            };
            null_space_solve(&a, threshold, jz, &mut eigen)
        } else {
            Vec3A::ZERO
        };
        if !(y.is_finite() && y_null.is_finite()) {
            return None;
        }
        let mut largest = Vec4::ZERO;
        let mut null_largest = Vec4::ZERO;
        let (y, y_null) = (V3x4::splat(y), V3x4::splat(y_null));
        if null_space {
            for (chunk, theta) in self.chunks.iter_mut().zip(self.kin.theta.as_chunks::<4>().0) {
                let (w, c) = (chunk.active, &chunk.col);
                let mut delta = w * c.dot(y);
                let moving = w.cmpgt(Vec4::ZERO);
                let null = -beta * Vec4::from_array(*theta) - w * c.dot(y_null);
                let null_size = Vec4::select(moving, null.abs(), Vec4::ZERO);
                null_largest = Vec4::select(null_size.cmpgt(null_largest), null_size, null_largest);
                delta = Vec4::select(moving, delta + null, delta);
                chunk.delta = delta;
                let size = delta.abs();
                largest = Vec4::select(size.cmpgt(largest), size, largest);
            }
        } else {
            for chunk in &mut self.chunks {
                let delta = chunk.active * chunk.col.dot(y);
                chunk.delta = delta;
                // A NaN is never larger: `largest` stays finite (y is checked above).
                let size = delta.abs();
                largest = Vec4::select(size.cmpgt(largest), size, largest);
            }
        }
        let (largest, null_largest) = (largest.max_element(), null_largest.max_element());
        if !(largest > 0.0) {
            return None;
        }
        let scale = if largest * settings.step > cap { cap / largest } else { settings.step };
        let update = |chunk: &mut DofChunk, old: &[f32; 4]| -> [f32; 4] {
            let new = Vec4::from_array(*old) + scale * chunk.delta;
            if !use_limits {
                chunk.clamped = Vec4::ZERO;
                return new.into();
            }
            let above = new.cmpgt(chunk.max);
            let below = !above & new.cmplt(chunk.min);
            chunk.clamped = Vec4::select(above, Vec4::ONE, Vec4::select(below, Vec4::NEG_ONE, Vec4::ZERO));
            Vec4::select(above, chunk.max, Vec4::select(below, chunk.min, new)).into()
        };
        if keep_current {
            core::mem::swap(&mut self.kin.theta, &mut self.saved);
            let poses = self.kin.theta.as_chunks_mut::<4>().0.iter_mut().zip(self.saved.as_chunks::<4>().0);
            for (chunk, (new, old)) in self.chunks.iter_mut().zip(poses) {
                *new = update(chunk, old);
            }
        } else {
            for (chunk, angles) in self.chunks.iter_mut().zip(self.kin.theta.as_chunks_mut::<4>().0) {
                *angles = update(chunk, angles);
            }
        }
        Some(null_largest * scale)
    }

    /// Selectively damped least squares (Buss & Kim 2005) in the form `Δθ = W·Jᵀ·y`.
    ///
    /// With `Ĵ = J·W^½ = U·Σ·Vᵀ`, each singular direction `i` contributes `φᵢ = (αᵢ/σᵢ)·vᵢ` with
    /// `αᵢ = uᵢ·e`, clamped (max-abs) to `γᵢ = min(1, 1/Mᵢ)·γ_max` where
    /// `Mᵢ = Σₖ |vₖᵢ|·‖ĉₖ‖ / σᵢ` is how far the joints turn per unit of effector motion along `uᵢ`.
    /// Since `vᵢ = Ĵᵀ·uᵢ/σᵢ`, the sum is `Ĵᵀ·Σ sᵢ·uᵢ`: one 3-vector `y`, no N×3 matrix.
    fn sdls(&self, (vals, vecs): ([f64; 3], [DVec3; 3]), e: DVec3, gamma_max: f32) -> DVec3 {
        if !(vals[0] > 0.0) {
            return DVec3::ZERO;
        }
        let (sum, max) = self.clamp_sums(vecs);
        let mut y = DVec3::ZERO;
        for i in 0..3 {
            let s2 = vals[i];
            if !(s2 > vals[0] * 1e-12) {
                continue;
            }
            y += vecs[i] * sdls_clamped(vecs[i].dot(e) / s2, s2, sum[i], max[i], f64::from(gamma_max));
        }
        y
    }

    /// Per direction `uᵢ`: `Σₖ |ĉₖ·uᵢ|·‖ĉₖ‖` and `maxₖ |ĉₖ·uᵢ|`, with `ĉₖ = cₖ·√wₖ`, four angles
    /// at a time in f32 lanes (these only size SDLS's clamp; an angle left out has w = 0 and
    /// adds nothing, as do the zero columns past the last angle).
    fn clamp_sums<const N: usize>(&self, u: [DVec3; N]) -> ([f64; N], [f64; N]) {
        let u = u.map(|u| V3x4::splat(Vec3A::from(u.as_vec3())));
        let (mut sums, mut maxes) = ([Vec4::ZERO; N], [Vec4::ZERO; N]);
        for chunk in &self.chunks {
            let (c, w) = (chunk.col, chunk.active);
            // (Masked, not only weighted: an angle left out adds nothing even where its column
            // is so large that its square overflows, and ∞·0 would be NaN.)
            let active = w.cmpgt(Vec4::ZERO);
            let norm_w = c.dot(c).sqrt() * w;
            let root_w = w.sqrt();
            for i in 0..N {
                let p = Vec4::select(active, c.dot(u[i]).abs(), Vec4::ZERO);
                sums[i] += Vec4::select(active, p * norm_w, Vec4::ZERO);
                // (`select`, not `max`: a NaN never wins.)
                let scaled = p * root_w;
                maxes[i] = Vec4::select(scaled.cmpgt(maxes[i]), scaled, maxes[i]);
            }
        }
        (sums.map(|s| f64::from(s.element_sum())), maxes.map(|m| f64::from(m.max_element())))
    }
}

/// SDLS's clamp of one direction: the step `s = αᵢ/σᵢ²` along it (eigenvalue `s2 = σᵢ²`), cut
/// so that no angle turns by more than `γᵢ = γ_max·min(1, 1/Mᵢ)`, `Mᵢ = sum/σᵢ²`; `sum` and
/// `max` as [`Solver::clamp_sums`] gives them.
fn sdls_clamped(s: f64, s2: f64, sum: f64, max: f64, gamma_max: f64) -> f64 {
    let m = sum / s2;
    let gamma = if m > 1.0 { gamma_max / m } else { gamma_max };
    let largest = (s * max).abs();
    if largest > gamma { s * (gamma / largest) } else { s }
}

/// The null-space part of a step, `A⁺·(J·z)` (`Δθ_null = z − W·Jᵀ·A⁺·J·z`, `z = −β·θ`), from
/// `A = J·W·Jᵀ` and its eigen-decomposition (asked for only when it is needed). It goes through
/// the undamped pseudo-inverse (singular values below `threshold · σ_max` dropped), so that it
/// is an exact projection and never drags the effector off; as for the pseudo-inverse's task
/// part, that is the inverse where a bound on `A` shows that no singular value is to be dropped.
pub(crate) fn null_space_solve(
    a: &Sym3,
    threshold: f32,
    jz: Vec3A,
    eigen: impl FnOnce() -> ([f64; 3], [DVec3; 3]),
) -> Vec3A {
    let jz = DVec3::from(Vec3::from(jz));
    let cut = f64::from(threshold) * f64::from(threshold);
    let direct = a.solve_if_conditioned(cut, jz);
    Vec3A::from(direct.unwrap_or_else(|| pseudo_inverse(eigen(), threshold, jz)).as_vec3())
}

/// `A⁺·r` from the eigen-decomposition of `A`, dropping singular values below
/// `threshold · σ_max` (eigenvalues below `threshold² · λ_max`).
fn pseudo_inverse((vals, vecs): ([f64; 3], [DVec3; 3]), threshold: f32, r: DVec3) -> DVec3 {
    let cut = vals[0] * f64::from(threshold) * f64::from(threshold);
    let mut y = DVec3::ZERO;
    for (s2, u) in vals.into_iter().zip(vecs) {
        if s2 > cut && s2 > 0.0 {
            y += u * (u.dot(r) / s2);
        }
    }
    y
}

/// `‖e‖`, also where its square overflows f32 (a target about 1.8e19 or more from the base): the
/// error is then the distance, not infinity, and a far target is stretched for like a nearer
/// one (its step aims at `max_error_step` of the way, as any far target's does).
#[inline]
pub(crate) fn error_length(e: Vec3A) -> f32 {
    let d = e.length();
    if d.is_finite() { d } else { scaled_length(e) }
}

/// `‖e‖` computed from `e` over its largest component: infinite only where the length itself is
/// beyond `f32::MAX`, NaN for a NaN `e`.
#[cold]
fn scaled_length(e: Vec3A) -> f32 {
    by_largest(e).map_or_else(|| e.length(), |(scaled, largest)| scaled.length() * largest)
}

/// `v` over the magnitude of its largest component, and that magnitude: a vector of any finite
/// length brought to where its length and direction are computed without overflow or underflow.
/// `None` for a zero or non-finite `v`.
pub(crate) fn by_largest(v: Vec3A) -> Option<(Vec3A, f32)> {
    let largest = v.abs().max_element();
    (largest > 0.0 && largest.is_finite()).then(|| (v / largest, largest))
}

/// The damped least-squares solve of one step: `y` with `(A + λ²·I)·y = e`, `A = J·W·Jᵀ` given
/// by its diagonal and its (xy, yz, zx) entries. In f32 when the damping keeps `A` well
/// conditioned (the usual case with the default damping), else in f64. `None` when singular.
#[inline]
pub(crate) fn damped_solve(diag: Vec3A, off: Vec3A, lambda: f64, e: Vec3A) -> Option<Vec3A> {
    let [ax, ay, az] = sym_columns(diag, off);
    let a = Sym3::from_cols_f32(ax, ay, az);
    if let Some(damping) = f32_damping(a.trace(), lambda) {
        solve_damped_f32([ax, ay, az], damping, e)
    } else {
        // A tiny floor keeps an undamped (lambda = 0) solve defined at singular poses.
        let damping = (lambda * lambda).max(a.trace() * 1e-12);
        let y = a.solve_damped_adjugate(damping, DVec3::from(Vec3::from(e)))?;
        Some(Vec3A::from(y.as_vec3()))
    }
}

/// The columns of the symmetric `A` given by its diagonal and its (xy, yz, zx) entries.
#[inline]
pub(crate) fn sym_columns(diag: Vec3A, off: Vec3A) -> [Vec3A; 3] {
    [Vec3A::new(diag.x, off.x, off.z), Vec3A::new(off.x, diag.y, off.y), Vec3A::new(off.z, off.y, diag.z)]
}

/// The damping `λ²` (floored at `trace·1e-12`, which keeps an undamped solve defined at singular
/// poses) when it keeps `A` (of the given trace) well conditioned enough for an f32 solve, the
/// usual case with the default damping; `None` when the solve needs f64. The f32 solve also
/// needs its determinant (about `(trace + 3·damping)³ / 27`, at least `damping³`) to be a normal
/// f32: between 1e-8 and 1e12 for the trace plus the damping (a chain's reach of about 1e-4 to
/// 1e6 units, where `A` is about the reach squared), else f64 too.
#[inline]
pub(crate) fn f32_damping(trace: f64, lambda: f64) -> Option<f32> {
    let damping = (lambda * lambda).max(trace * 1e-12);
    let size = trace + damping;
    (damping >= 1e-4 * trace && (1e-8..=1e12).contains(&size)).then_some(damping as f32)
}

/// A deterministic pseudo-random value for every free angle (`set(index, angle)`), within its
/// limits and within ±π, for restart number `seed`.
pub(crate) fn random_pose(dofs: &[FreeDof], seed: u32, mut set: impl FnMut(usize, f32)) {
    let mut state = 0x9E37_79B9_7F4A_7C15_u64 ^ (u64::from(seed) << 32 | dofs.len() as u64);
    for (k, d) in dofs.iter().enumerate() {
        // splitmix64
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let u = (z >> 40) as f32 / (1u64 << 24) as f32;
        set(k, random_angle(d.min, d.max, u));
    }
}

/// Whether [`Chain::previous`](super::Chain::previous) is empty or one finite set of angles per
/// link.
pub(crate) fn valid_previous(chain: &Chain) -> bool {
    chain.previous.is_empty()
        || (chain.previous.len() == chain.links.len() && chain.previous.iter().all(|a| a.is_finite()))
}

/// The chain's previous pose (validated, not empty), unknown by unknown in `theta`'s order
/// (`unknown`: each link's bitmask), taken as a start pose is ([`start_angles`]: clamped into
/// the limits with `clamp`, whole turns off an angle wound beyond ±`WOUND`), into
/// `set(k, angle)`.
pub(crate) fn previous_pose(chain: &Chain, unknown: &[u8], clamp: bool, mut set: impl FnMut(usize, f32)) {
    let mut k = 0;
    for ((angles, &unknown), link) in chain.previous.iter().zip(unknown).zip(&chain.links) {
        if unknown == 0 {
            continue;
        }
        let a = start_angles(&Joint { angles: *angles, ..link.joint }, clamp);
        for axis in (0..3).filter(|&axis| unknown & 1 << axis != 0) {
            set(k, a[axis]);
            k += 1;
        }
    }
}

/// The angle at `t` ∈ [0, 1) of the limits `[min, max]` cut to ±π; for limits wholly outside
/// ±π (one end may be infinite), their end nearest to it. Always finite and within the limits
/// (as validated: `min <= max`, `min < +∞`, `max > −∞`).
pub(crate) fn random_angle(min: f32, max: f32, t: f32) -> f32 {
    let lo = min.max(-core::f32::consts::PI);
    let hi = max.min(core::f32::consts::PI);
    (lo + (hi - lo) * t).clamp(min, max)
}

/// Solves with a temporary [`Solver`]. Prefer keeping a `Solver` to reuse its buffers.
pub fn solve(chain: &mut Chain, target: Vec3, settings: &SolveSettings) -> Result<SolveReport, SolveError> {
    Solver::new().solve(chain, target, settings)
}
