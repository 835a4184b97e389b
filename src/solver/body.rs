//! Full-body IK: several goals on one [`Skeleton`] solved as one problem.
//!
//! Solving two hands one after the other makes them fight over the spine they share: the second
//! solve bends the spine and pulls the first hand off its target. Here every goal's rows are
//! stacked into one Jacobian and each iteration takes one step for all of them.
//!
//! # The problem
//! - **Movable joints**: the union of the chains' paths ([`BodyProblem::add_chain`]). Every goal
//!   sees every movable joint above its end bone: when the spine turns for the left hand, the
//!   right hand's rows know it.
//! - **Goals** ([`Goal`]): a point of a bone reaching a position (3 rows), the bone's world
//!   orientation (3 rows, scaled by a rotation weight), or an axis of the bone aiming at a point
//!   (3 rows on a point along that axis at the target's distance).
//! - **Priorities** ([`Priority`]): primary goals (planted feet, pins) are solved first;
//!   secondary goals only in what the primary ones leave free (their null space); pole hints
//!   ([`PoleHint`]) and the rest-pose pull only in what both leave free.
//! - **Pins**: any bone can hold its world pose ([`Goal::pin`]), a primary position and
//!   orientation goal. With a *floating root* ([`BodyProblem::floating_root`]) the skeleton's
//!   placement gets six more unknowns (translation, rotation), so the body moves about its pins:
//!   this is how a chain whose start is not an ancestor of its end is solved here.
//!
//! # The step
//! With the rows of priority level `l` stacked in `Jₗ` (`rₗ` rows, N columns, N the free angles),
//! `W` the inverse stiffnesses and `J₍<ₗ₎` the rows of all higher levels,
//!
//! - `Ĵₗ = Jₗ·P₍<ₗ₎` with the weighted null-space projector `P = I − W·Jᵀ·(J·W·Jᵀ)⁻¹·J` of the
//!   higher levels, computed as `Jₗ − (Jₗ·W·J₍<ₗ₎ᵀ)·(J₍<ₗ₎·W·J₍<ₗ₎ᵀ)⁻¹·J₍<ₗ₎`: only products of
//!   rows, never an N×N matrix;
//! - `Δθ += W·Ĵₗᵀ·(Ĵₗ·W·Ĵₗᵀ + λ²·I)⁻¹·(eₗ − Jₗ·Δθ)`: damped least squares on the small
//!   `(rₗ×rₗ)` system, correcting for what the higher levels' step already does to level `l`.
//!
//! Each level's system is at most `r×r` for the `r` rows of its goals (3 per position goal, 6
//! for a goal with an orientation: at most `6m×6m` for `m` goals), solved by Cholesky. Everything runs in row space on the Gram matrix `K = J·W·Jᵀ`, factored
//! once per step: the factor's leading block serves the levels above, its rows below a level
//! give that level's projected system. Each goal's rows depend only on the unknowns above its
//! joint, so they are stored and multiplied over that support alone (what two goals share, the
//! root and their common ancestors, is a common prefix of both). The cost per iteration is at
//! most O(N·R²) for R rows in all, less as the goals share fewer joints; the buffers are kept
//! in the [`BodySolver`], so after the first solve of a problem size nothing is allocated per
//! iteration (each solve allocates its report: the goals' reports, and with
//! [`BodySettings::record_errors`] the error histories).
//! Limits work as in the single-chain solver: angles are clamped, and an angle on a limit that
//! the error pushes further out is left out of the next step.

use core::fmt;

use glam::{Affine3A, Mat3A, Quat, Vec3, Vec3A};

use super::chain::{is_similarity, uniform_scale};
use super::joint::AxisFault;
use super::linalg::{
    cholesky_columns, cholesky_in_place, cholesky_solve, dot, solve_lower_6, solve_lower_transposed,
};
use super::skeleton::{PathError, Skeleton, find_path};
use super::solve::{
    RESTART_MARGIN, SolveSettings, StopReason, Tolerance, by_largest, error_length, random_angle,
};

/// Which goals win when not all can be met.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Priority {
    /// Solved first; secondary goals cannot pull it away (planted feet, pins).
    Primary,
    /// Solved in what the primary goals leave free (reaching hands, a look-at).
    #[default]
    Secondary,
}

/// One goal of a [`BodyProblem`]: what a bone should do, in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Goal {
    /// The skeleton joint (bone) the goal is about.
    pub joint: usize,
    /// The effector: a point in the bone's frame (its origin by default).
    pub offset: Vec3,
    /// Where the effector should be (world), or, with [`aim`](Self::aim), the point to look at.
    pub position: Vec3,
    /// Weight of the position rows (0: no position goal, for an orientation-only goal). Weights
    /// trade goals off where they conflict; goals the body can meet together are met whatever
    /// their ratio, though beyond about 30 the lighter goal can take more iterations (the
    /// heavier one's steps are barely damped). For strict precedence use [`Priority`].
    pub weight: f32,
    /// The world rotation the bone should have, if any.
    pub orientation: Option<Quat>,
    /// Weight of the orientation rows: one radian of orientation error counts like
    /// `rotation_weight × reach` of position error at position weight 1.
    pub rotation_weight: f32,
    /// Look-at: this axis of the bone (its own frame) should point at
    /// [`position`](Self::position). Replaces the position goal; `offset` is not used.
    pub aim: Option<Vec3>,
    /// Primary or secondary.
    pub priority: Priority,
}

impl Goal {
    /// The effector at `joint`'s origin should reach `position`.
    #[must_use]
    pub const fn position(joint: usize, position: Vec3) -> Self {
        Self {
            joint,
            offset: Vec3::ZERO,
            position,
            weight: 1.0,
            orientation: None,
            rotation_weight: 1.0,
            aim: None,
            priority: Priority::Secondary,
        }
    }

    /// `joint`'s world rotation should be `orientation` (no position goal: its `weight` is 0;
    /// weigh it with [`rotation_weight`](Self::rotation_weight), not
    /// [`with_weight`](Self::with_weight), which would add a position goal at the origin).
    #[must_use]
    pub const fn orientation(joint: usize, orientation: Quat) -> Self {
        let mut goal = Self::position(joint, Vec3::ZERO);
        goal.weight = 0.0;
        goal.orientation = Some(orientation);
        goal
    }

    /// `axis` of `joint` (in its own frame) should point at `point` (world).
    #[must_use]
    pub const fn look_at(joint: usize, axis: Vec3, point: Vec3) -> Self {
        let mut goal = Self::position(joint, point);
        goal.aim = Some(axis);
        goal
    }

    /// Holds `joint` at its current world position and orientation: a primary goal.
    ///
    /// # Errors
    /// [`PathError::UnknownJoint`] when `joint` is not a joint of `skeleton`.
    pub fn pin(skeleton: &Skeleton, joint: usize) -> Result<Self, PathError> {
        if joint >= skeleton.len() {
            return Err(PathError::UnknownJoint);
        }
        let world = skeleton.world_transform(joint);
        let (_, rotation, translation) = world.to_scale_rotation_translation();
        Ok(Self::position(joint, translation)
            .with_orientation(rotation, 1.0)
            .with_priority(Priority::Primary))
    }

    /// Sets the effector offset (bone frame).
    #[must_use]
    pub const fn with_offset(mut self, offset: Vec3) -> Self {
        self.offset = offset;
        self
    }

    /// Adds an orientation goal with the given rotation weight.
    #[must_use]
    pub const fn with_orientation(mut self, orientation: Quat, rotation_weight: f32) -> Self {
        self.orientation = Some(orientation);
        self.rotation_weight = rotation_weight;
        self
    }

    /// Sets the position weight (of the look-at, on a look-at goal). On a goal made by
    /// [`orientation`](Self::orientation) a positive weight adds a position goal at
    /// [`position`](Self::position), the world origin unless set: use
    /// [`with_orientation`](Self::with_orientation) to weigh the rotation.
    #[must_use]
    pub const fn with_weight(mut self, weight: f32) -> Self {
        self.weight = weight;
        self
    }

    /// Sets the priority.
    #[must_use]
    pub const fn with_priority(mut self, priority: Priority) -> Self {
        self.priority = priority;
        self
    }

    fn has_orientation(&self) -> bool {
        self.orientation.is_some() && self.rotation_weight > 0.0
    }
}

/// A pole hint: the bend plane of a limb, applied below every goal.
///
/// For the limb end `joint` (a hand), its parent (the elbow) and grandparent (the shoulder):
/// the elbow swings about the shoulder–hand line towards `pole`. Reaching the goals comes
/// first; the hint only uses the freedom they leave (the elbow's swivel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoleHint {
    /// The limb's end joint; its parent is the bending joint.
    pub joint: usize,
    /// World position the bending joint should point towards.
    pub pole: Vec3,
    /// Weight of the hint's rows.
    pub weight: f32,
}

impl PoleHint {
    /// The limb ending at `joint` bends towards `pole` (world), with weight 1.
    #[must_use]
    pub const fn new(joint: usize, pole: Vec3) -> Self {
        Self { joint, pole, weight: 1.0 }
    }

    /// Sets the weight of the hint's rows.
    #[must_use]
    pub const fn with_weight(mut self, weight: f32) -> Self {
        self.weight = weight;
        self
    }
}

/// Everything one full-body solve is about.
#[derive(Debug, Default, PartialEq)]
pub struct BodyProblem {
    /// Which skeleton joints may turn (indexed like the skeleton's joints).
    pub movable: Vec<bool>,
    /// The goals.
    pub goals: Vec<Goal>,
    /// Pole hints.
    pub poles: Vec<PoleHint>,
    /// Whether the skeleton's placement (its root) may move and turn too: needed for pins to
    /// move the body.
    pub floating_root: bool,
    /// Where a floating root would rather be (a placement): with
    /// [`BodySettings::root_return`] the placement goes back towards it in the freedom every
    /// goal leaves (a task of its own below them), so the hips do not wander off when the
    /// goals leave them free.
    pub root_home: Option<Affine3A>,
}

impl Clone for BodyProblem {
    fn clone(&self) -> Self {
        let mut copy = Self::default();
        copy.clone_from(self);
        copy
    }

    /// Field by field, keeping the buffers (every solve copies its problem: see
    /// `BodySolver::recenter`).
    fn clone_from(&mut self, source: &Self) {
        self.movable.clone_from(&source.movable);
        self.goals.clone_from(&source.goals);
        self.poles.clone_from(&source.poles);
        self.floating_root = source.floating_root;
        self.root_home = source.root_home;
    }
}

impl BodyProblem {
    /// A problem with nothing movable and no goals.
    #[must_use]
    pub fn new(skeleton: &Skeleton) -> Self {
        Self { movable: vec![false; skeleton.len()], ..Self::default() }
    }

    /// Clears it for `skeleton`, keeping the buffers.
    pub fn clear(&mut self, skeleton: &Skeleton) {
        self.movable.clear();
        self.movable.resize(skeleton.len(), false);
        self.goals.clear();
        self.poles.clear();
        self.floating_root = false;
        self.root_home = None;
    }

    /// Makes the joints of the chain from `start` to `end` movable, as
    /// [`Skeleton::chain`] would. When `start` is not an ancestor of `end` it is pinned
    /// ([`Goal::pin`], once per bone) and the root floats, so the body pivots about it.
    /// Returns whether the chain is pinned.
    pub fn add_chain(&mut self, skeleton: &Skeleton, start: usize, end: usize) -> Result<bool, PathError> {
        if start >= skeleton.len() || end >= skeleton.len() {
            return Err(PathError::UnknownJoint);
        }
        self.movable.resize(skeleton.len(), false);
        let path = find_path(start, end, |i| skeleton.parent(i))?;
        for (joint, _) in path.links() {
            self.movable[joint] = true;
        }
        let pinned = path.is_pinned();
        if pinned {
            self.floating_root = true;
            if !self.goals.iter().any(|g| {
                g.joint == start && g.priority == Priority::Primary && g.has_orientation() && g.weight > 0.0
            }) {
                self.goals.push(Goal::pin(skeleton, start)?);
            }
        }
        Ok(pinned)
    }

    /// Pins `joint` at its current world pose ([`Goal::pin`]) and floats the root. The joints
    /// from the pin up to the first already movable joint (or to the top) become movable, so
    /// the body can move about the pin: a hand pinned on a wall bends its arm while the other
    /// hand's chain turns the spine. Add the chains first.
    pub fn add_pin(&mut self, skeleton: &Skeleton, joint: usize) -> Result<(), PathError> {
        if joint >= skeleton.len() {
            return Err(PathError::UnknownJoint);
        }
        self.movable.resize(skeleton.len(), false);
        // The joints to make movable, listed first, so that an error changes nothing.
        let mut newly = Vec::new();
        let mut node = Some(joint);
        while let Some(j) = node {
            if self.movable[j] && j != joint {
                break;
            }
            newly.push(j);
            if newly.len() > super::MAX_DEPTH {
                return Err(PathError::TooDeep);
            }
            node = skeleton.parent(j);
        }
        for j in newly {
            self.movable[j] = true;
        }
        self.floating_root = true;
        if !self.goals.iter().any(|g| {
            g.joint == joint && g.priority == Priority::Primary && g.has_orientation() && g.weight > 0.0
        }) {
            self.goals.push(Goal::pin(skeleton, joint)?);
        }
        Ok(())
    }

    /// Adds a goal.
    #[must_use]
    pub fn with_goal(mut self, goal: Goal) -> Self {
        self.goals.push(goal);
        self
    }

    /// Adds a pole hint.
    #[must_use]
    pub fn with_pole(mut self, pole: PoleHint) -> Self {
        self.poles.push(pole);
        self
    }
}

/// Settings of a full-body solve. Lengths are relative to the problem's reach (the longest
/// goal chain), so the defaults work at any scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodySettings {
    /// Damping `λ` as a fraction of the reach, for goals of weight 1: it is scaled by the
    /// lightest goal weight (position, look-at and rotation weights), so that only the ratios
    /// of the weights matter (a lone goal of weight 100 solves as one of weight 1 does).
    pub lambda: f32,
    /// Fraction of each step applied.
    pub step: f32,
    /// Position tolerance. Zero is allowed: only an exact hit meets it, and otherwise the solve
    /// returns the closest pose it finds.
    pub epsilon: Tolerance,
    /// Orientation and aim tolerance, radians (zero as for `epsilon`).
    pub angle_epsilon: f32,
    /// Position tolerance of primary goals (pins, planted feet): tighter, since nothing may
    /// pull them away. Their angle tolerance is a tenth of [`angle_epsilon`](Self::angle_epsilon).
    pub primary_epsilon: Tolerance,
    /// Most iterations.
    pub max_iterations: u32,
    /// Largest change of one angle per iteration, radians (finite).
    pub max_angle_step: f32,
    /// Largest position error one iteration aims to remove, fraction of the reach.
    pub max_error_step: f32,
    /// Gain of the pull towards the rest pose, in the null space of everything else. A step
    /// taken while a secondary goal is unmet that grows the error with the damping at its
    /// largest (a merit, the sum of the goals' squared errors over their tolerances, primary
    /// goals ×10, above
    /// 1.01 × the accepted one plus half a tolerance squared, not every goal met) is undone and
    /// this pull (and the root's way home) cut to a quarter, until a restart. Above 1 it acts
    /// as 1 (each step then aims at the whole way back to rest; a larger gain would overshoot
    /// it).
    pub rest_weight: f32,
    /// Most iterations the null-space pulls (rest pose, poles, the root's way home) go on once
    /// every goal is met, counted from the first such pose of an attempt (as
    /// [`SolveSettings::settle_iterations`](super::SolveSettings::settle_iterations)).
    pub settle_iterations: u32,
    /// Mobility of the floating root relative to a joint (its inverse stiffness).
    pub root_weight: f32,
    /// Gain of the pull of a floating root back to [`BodyProblem::root_home`]: each iteration
    /// the root aims to close this fraction of its way home, as a task below every goal (the
    /// joints move to keep the goals while the root goes). Settled when its motion over the
    /// gain is below 3e-3 of the reach (it then no longer keeps a solve going), near home or
    /// where the goals hold it. Above 1 it acts as 1 (the whole way home in one step; a larger
    /// gain would overshoot home and, beyond 2, swing ever further from it).
    pub root_return: f32,
    /// Whether joint limits are enforced.
    pub use_limits: bool,
    /// Stop as stalled when the weighted error has not improved by 0.1% over this many
    /// iterations.
    pub stall_iterations: u32,
    /// When a solve stalls away from the goals (a local minimum, or limits in the way), start
    /// again from up to this many deterministic pseudo-random poses within the limits, sharing
    /// the `max_iterations` budget; the best pose over all attempts is kept, but a restart's
    /// pose replaces that of the attempts before it only when it meets every goal or its cost
    /// is at most 0.81 of theirs (the cost is quadratic in the errors: 90% of the distances),
    /// so that the pose does not jump between restarts' poses that miss a moving goal about as
    /// much. None are taken
    /// when a position goal is beyond the reach of its chain (farther from its top movable
    /// joint than the chain is long, the root fixed): no pose does better for it than
    /// stretching towards it.
    pub restarts: u32,
    /// Record the largest position error of the goals (world units) before each iteration.
    pub record_errors: bool,
}

impl BodySettings {
    /// Default [`angle_epsilon`](Self::angle_epsilon): a quarter of a degree.
    pub const DEFAULT_ANGLE_EPSILON: f32 = 0.25 * core::f32::consts::PI / 180.0;
    /// Default [`lambda`](Self::lambda).
    pub const DEFAULT_LAMBDA: f32 = 0.03;
}

impl Default for BodySettings {
    fn default() -> Self {
        Self {
            lambda: Self::DEFAULT_LAMBDA,
            step: 1.0,
            epsilon: Tolerance::default(),
            angle_epsilon: Self::DEFAULT_ANGLE_EPSILON,
            primary_epsilon: Tolerance::Relative(2e-5),
            max_iterations: SolveSettings::DEFAULT_MAX_ITERATIONS,
            max_angle_step: SolveSettings::DEFAULT_MAX_ANGLE_STEP,
            max_error_step: SolveSettings::DEFAULT_MAX_ERROR_STEP,
            rest_weight: 0.0,
            settle_iterations: SolveSettings::DEFAULT_SETTLE_ITERATIONS,
            root_weight: 1.0,
            root_return: 0.1,
            use_limits: true,
            stall_iterations: SolveSettings::DEFAULT_STALL_ITERATIONS,
            restarts: SolveSettings::DEFAULT_RESTARTS,
            record_errors: false,
        }
    }
}

/// How one goal ended.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GoalReport {
    /// Position (and, where asked, orientation or aim) within tolerance.
    pub reached: bool,
    /// Distance of the effector from its target, world units (0 for an orientation-only goal;
    /// for a look-at, the distance of the aimed ray's point at the target's range).
    pub error: f32,
    /// Orientation or aim error, radians (a look-at with an orientation: the larger of the
    /// two; 0 when the goal has neither).
    pub angle_error: f32,
}

/// The outcome of a full-body solve.
#[derive(Clone, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct BodyReport {
    /// Whether every goal is within tolerance.
    pub reached: bool,
    /// Iterations performed.
    pub iterations: u32,
    /// Why it stopped.
    pub stop: Option<StopReason>,
    /// Position tolerance applied to secondary goals, world units.
    pub epsilon: f32,
    /// Position tolerance applied to primary goals, world units.
    pub primary_epsilon: f32,
    /// Restarts used (see [`BodySettings::restarts`]).
    pub restarts: u32,
    /// The reach the relative settings were scaled by, world units.
    pub reach: f32,
    /// One report per goal, in the problem's order.
    pub goals: Vec<GoalReport>,
    /// With [`BodySettings::record_errors`]: the largest position error of the position and
    /// look-at goals (world units) before each iteration and after the last.
    pub errors: Vec<f32>,
    /// With [`BodySettings::record_errors`]: each goal's [`GoalReport::error`] at the same
    /// points as `errors`, one value per goal at each (read through
    /// [`goal_errors`](Self::goal_errors)).
    goal_errors: Vec<f32>,
}

impl BodyReport {
    /// With [`BodySettings::record_errors`]: goal number `goal`'s [`GoalReport::error`] (world
    /// units) before each iteration and after the last, one value for each of
    /// [`errors`](Self::errors), which is their largest over the position and look-at goals.
    /// Empty without `record_errors` or for a goal the problem does not have.
    pub fn goal_errors(&self, goal: usize) -> impl ExactSizeIterator<Item = f32> + '_ {
        let goals = self.goals.len();
        let recorded = if goal < goals { self.goal_errors.len() / goals } else { 0 };
        (0..recorded).map(move |i| self.goal_errors[i * goals + goal])
    }
}

/// Why a full-body solve could not run. The skeleton is left exactly as it was.
///
/// The errors about one joint's transform (not finite, a zero scale, a non-unit rotation)
/// concern the joints the solve reads: those of the goals and poles, the movable ones, and
/// their ancestors; a broken joint elsewhere in the skeleton does not stop it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum BodyError {
    /// The problem has no goal.
    NoGoals,
    /// A goal or pole names a joint the skeleton does not have (or a pole's joint has no
    /// parent and grandparent).
    UnknownJoint {
        /// The joint index.
        joint: usize,
    },
    /// A goal's or pole's target is NaN or infinite.
    NonFiniteTarget {
        /// Index of the goal (poles count after the goals).
        goal: usize,
    },
    /// A goal has a non-finite offset, a negative or non-finite weight, a zero or non-finite
    /// look-at axis (or a look-at with weight 0, whose rows would be empty), a zero
    /// orientation quaternion, or nothing to solve (no positive position weight and no weighted
    /// orientation); or a pole hint has a negative or non-finite weight (poles count after the
    /// goals).
    InvalidGoal {
        /// Index of the goal.
        goal: usize,
    },
    /// A goal's or a pole hint's joint is more than [`MAX_DEPTH`](super::MAX_DEPTH) joints
    /// below the top (or the skeleton's parents form a cycle).
    TooDeep {
        /// The goal's or the pole hint's joint.
        joint: usize,
    },
    /// A joint's transform or angles are not finite.
    NonFiniteJoint {
        /// The joint index.
        joint: usize,
    },
    /// A joint's rest rotation or axis frame is not a unit quaternion (its squared length off
    /// 1 by more than 1e-4): normalise it first.
    NonUnitRotation {
        /// The joint index.
        joint: usize,
    },
    /// The skeleton's placement is not finite.
    NonFinitePlacement,
    /// A joint's scale (or the placement's, `None`) has a zero (a joint's: or a component so
    /// small, below about 3e-39, that its reciprocal overflows): the frames below it collapse
    /// and cannot be inverted.
    SingularScale {
        /// The joint index, `None` for the placement.
        joint: Option<usize>,
    },
    /// A free angle of a movable joint has `min > max`, a NaN limit, or limits that leave no
    /// angle within ±[`WOUND`](super::WOUND) radians (`min = +∞` or `max = −∞`: none at all).
    InvalidLimits {
        /// The joint index.
        joint: usize,
        /// The angle.
        axis: usize,
    },
    /// A free angle of a movable joint has a non-positive or NaN stiffness.
    InvalidStiffness {
        /// The joint index.
        joint: usize,
        /// The angle.
        axis: usize,
    },
    /// No movable joint has a free angle not locked by an infinite stiffness, and the root
    /// does not float (or floats with a [`root_weight`](BodySettings::root_weight) of 0, which
    /// adds no unknowns either).
    NoFreeDof,
    /// The [`root_home`](BodyProblem::root_home) of a floating root is not finite or has a zero
    /// scale (its rotation, the way home, would be NaN).
    InvalidRootHome,
    /// A setting is out of range.
    InvalidSettings(&'static str),
}

impl fmt::Display for BodyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NoGoals => write!(f, "the full-body problem has no goal"),
            Self::UnknownJoint { joint } => write!(f, "joint {joint} does not exist (or has no parent limb)"),
            Self::NonFiniteTarget { goal } => write!(f, "the target of goal {goal} is NaN or infinite"),
            Self::InvalidGoal { goal } => write!(
                f,
                "goal {goal} has a non-finite offset, a negative or non-finite weight, a zero look-at axis or one with no weight, a zero orientation, or nothing to solve (poles count after the goals)"
            ),
            Self::TooDeep { joint } => {
                write!(f, "joint {joint} is too deep in the hierarchy (or in a cycle)")
            }
            Self::NonFiniteJoint { joint } => write!(f, "joint {joint} has a NaN or infinite transform"),
            Self::NonUnitRotation { joint } => {
                write!(f, "joint {joint} has a rest rotation or axis frame that is not a unit quaternion")
            }
            Self::NonFinitePlacement => write!(f, "the skeleton's placement is NaN or infinite"),
            Self::SingularScale { joint: Some(joint) } => write!(f, "joint {joint} has a zero scale"),
            Self::SingularScale { joint: None } => write!(f, "the skeleton's placement has a zero scale"),
            Self::InvalidLimits { joint, axis } => {
                write!(
                    f,
                    "joint {joint} angle {axis} has min > max, NaN limits, or limits that leave no finite angle (or none within ±1e4 rad)"
                )
            }
            Self::InvalidStiffness { joint, axis } => {
                write!(f, "joint {joint} angle {axis} has a non-positive or NaN stiffness")
            }
            Self::NoFreeDof => {
                write!(f, "no movable joint has a free angle (one not locked by an infinite stiffness)")
            }
            Self::InvalidRootHome => {
                write!(f, "the floating root's home is NaN, infinite or has a zero scale")
            }
            Self::InvalidSettings(what) => write!(f, "invalid settings: {what}"),
        }
    }
}

impl core::error::Error for BodyError {}

/// An unknown of the solve: an Euler angle of a joint, or one of the floating root's six.
#[derive(Clone, Copy, Debug, Default)]
struct Unknown {
    joint: u32,
    /// 0..3: angle of `joint`; 3..6: root translation along world X, Y, Z (in units of the
    /// reach); 6..9: root rotation about world X, Y, Z.
    axis: u8,
    clamped: i8,
    weight: f64,
}

/// What a block of rows is.
#[derive(Clone, Copy, Debug)]
enum BlockKind {
    Position(usize),
    Aim(usize),
    Orientation(usize),
    Pole(usize),
}

#[derive(Clone, Copy, Debug)]
struct Block {
    kind: BlockKind,
    /// The joint whose ancestors act on the rows.
    joint: usize,
    level: u8,
    /// First row.
    row: usize,
}

/// Reusable full-body solver state; keep one per thread.
#[derive(Clone, Debug, Default)]
pub struct BodySolver {
    unknowns: Vec<Unknown>,
    blocks: Vec<Block>,
    /// `ancestors[b * len + j]`: joint `j` is block `b`'s joint or one of its ancestors.
    ancestors: Vec<bool>,
    /// The unknowns that can move block `b`'s rows (its Jacobian's nonzero columns, and the
    /// root's translation, which is zero in rotational rows):
    /// `support[support_of[b].0..support_of[b].1]`, the root's six first (with a floating
    /// root), then the angles of the joint's movable ancestors from the top down. The other
    /// columns stay zero.
    support: Vec<u32>,
    support_of: Vec<(u32, u32)>,
    /// What two blocks' supports share, for block pairs `(a, b)`, `b <= a`, at
    /// `a·(a + 1)/2 + b`: the length of their common prefix (the root and the common
    /// ancestors, since joints come parents first). The Gram matrix's entries between their
    /// rows sum over it alone.
    shared_of: Vec<u32>,
    /// The Jacobian and `J·W` compressed to each block's support: block `b`'s three rows,
    /// `support` long each, one after the other.
    cjac: Vec<f64>,
    cwjac: Vec<f64>,
    /// Joints whose world transform is needed, parents first (and, per joint, whether it is).
    relevant: Vec<usize>,
    needed: Vec<bool>,
    world: Vec<Affine3A>,
    /// World Euler axes of each relevant joint (the angular velocity of a unit rate).
    axes: Vec<[Vec3A; 3]>,
    /// The frame of each relevant joint whose axes live in a frame that is not a similarity
    /// (non-uniform scale above it): position columns then take the general form.
    general: Vec<Option<GeneralFrame>>,
    /// Row-major Jacobian, rows × unknowns.
    jac: Vec<f64>,
    err: Vec<f64>,
    /// Active weight of each unknown this iteration.
    active: Vec<f64>,
    delta: Vec<f64>,
    /// A level's damped system and its factor (scratch).
    gram: Vec<f64>,
    /// The Cholesky factor of the regularised `K`, for the whole of a step
    /// ([`factor_gram`](Self::factor_gram)).
    prev: Vec<f64>,
    /// Scratch, one entry per unknown: a null-space task's motion; `Jᵀ·y`.
    tmp: Vec<f64>,
    jt: Vec<f64>,
    /// `z` before the pole level, then the pole level's share of it.
    before: Vec<f64>,
    /// Row-space step coefficients (Δθ = W·Jᵀ·z) and the Gram matrix K = J·W·Jᵀ.
    z: Vec<f64>,
    k: Vec<f64>,
    /// Scratch: `V = L⁻¹·B` of the way home (rows × 6), a column of one entry per row, and a
    /// level's right-hand side.
    x: Vec<f64>,
    col: Vec<f64>,
    rhs: Vec<f64>,
    /// The joints that have an angle among the unknowns, each once, in order: the only ones a
    /// solve changes, so the poses it keeps (`best_angles`, `accepted_angles`: their angles, in
    /// this order) cost nothing for the rest of a large hierarchy.
    moved: Vec<u32>,
    best_angles: Vec<Vec3>,
    accepted_angles: Vec<Vec3>,
    goal_reports: Vec<GoalReport>,
    /// Whether some position goal's target is beyond the reach of its chain (set by `reach`,
    /// see [`a_goal_beyond_reach`](Self::a_goal_beyond_reach)).
    beyond_reach: bool,
    /// The last step's way home: the root's motion over the gain (0 without one).
    home_motion: f64,
    /// Whether every primary and every secondary goal was met at the last evaluation (the
    /// pole level is never met): the active set asks the first level that is not.
    levels_met: [bool; 3],
    /// Whether the placement and every relevant joint's scale make every frame a rotation
    /// times a positive uniform scale (the forward pass then skips the general frames).
    similar: bool,
    /// The problem being solved, relative to the placement's origin.
    local: BodyProblem,
}

/// What [`BodySolver::jacobian_for_test`] returns: each unknown as `(joint, axis)` (axis as in
/// [`Unknown::axis`]), each block as `(goal or pole index, kind)` (0 position, 1 aim,
/// 2 orientation, 3 pole), the rows (three per block, one entry per unknown, row scales
/// included) and the reach.
#[cfg(test)]
pub(crate) type TestJacobian = (Vec<(usize, u8)>, Vec<(usize, u8)>, Vec<f64>, f32);

#[cfg(test)]
impl BodySolver {
    /// The Jacobian a solve's first iteration builds for `problem` at the skeleton's pose
    /// (which must lie within the limits: `prepare` would clamp it). The placement's
    /// translation must be zero (the solve works relative to it).
    pub(crate) fn jacobian_for_test(
        &mut self,
        skeleton: &mut Skeleton,
        problem: &BodyProblem,
        settings: &BodySettings,
    ) -> Result<TestJacobian, BodyError> {
        assert_eq!(skeleton.placement.translation, Vec3A::ZERO, "a placement at the origin");
        validate(settings)?;
        self.prepare(skeleton, problem, settings)?;
        let reach = self.reach(skeleton, problem);
        let tolerances = Tolerances::new(settings, reach);
        self.rows(skeleton, problem, reach, &tolerances, settings);
        let unknowns = self.unknowns.iter().map(|u| (u.joint as usize, u.axis)).collect();
        let blocks = self
            .blocks
            .iter()
            .map(|b| match b.kind {
                BlockKind::Position(g) => (g, 0),
                BlockKind::Aim(g) => (g, 1),
                BlockKind::Orientation(g) => (g, 2),
                BlockKind::Pole(i) => (i, 3),
            })
            .collect();
        Ok((unknowns, blocks, self.jac[..3 * self.blocks.len() * self.unknowns.len()].to_vec(), reach))
    }
}

/// The linear map of a joint's axis frame (its parent's world frame) when it is not a
/// similarity, its inverse, and the joint's Euler axes in it.
#[derive(Clone, Copy, Debug)]
struct GeneralFrame {
    lin: Mat3A,
    inverse: Mat3A,
    axes: [Vec3A; 3],
}

const LIMIT_TOLERANCE: f32 = 1e-6;
const STALL_FACTOR: f64 = 0.999;
/// Largest angle change of the null-space levels (poles, rest pull) below which they count
/// as settled, radians.
const NULL_SETTLED: f64 = 1e-3;
/// The root's way home (its motion over the gain, reach units and radians: about the offset
/// left times the share the goals let it go) below which it no longer keeps a solve going.
const HOME_SETTLED: f64 = 3e-3;

/// Damping of the root's way home, relative to the root's mobility: a direction the goals
/// leave the root only at a large cost in joint motion (near straight legs, say) gets a
/// bounded share of it rather than a large swing of the joints.
const HOME_DAMPING: f64 = 0.01;
/// Failed steps cut the rest-pose and root-home pulls' factor down to about this (five cuts).
const MIN_PULL: f64 = 1e-3;
/// Largest orientation error one iteration aims to remove, radians.
const MAX_ANGLE_ERROR_STEP: f32 = 0.5;

impl BodySolver {
    /// A solver with empty buffers.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// The goals' errors at the skeleton's pose now, measured as [`solve`](Self::solve) measures
    /// them (the same tolerances): for a pose that is not the solve's own, such as the solve's
    /// blended with an animation. Only after a successful `solve` of the same `problem`.
    pub(crate) fn measure(
        &mut self,
        skeleton: &mut Skeleton,
        problem: &BodyProblem,
        settings: &BodySettings,
    ) -> &[GoalReport] {
        let placed = skeleton.placement.translation;
        self.recenter(skeleton, problem);
        let local = core::mem::take(&mut self.local);
        // (`reach` runs the forward pass the rows read.)
        self.similar = self.frames_similar(skeleton);
        if self.similar {
            // The similarity pass writes no general frames: none is left from the solve.
            self.general.iter_mut().for_each(|g| *g = None);
        }
        let reach = self.reach(skeleton, &local);
        let tolerances = Tolerances::new(settings, reach);
        self.rows(skeleton, &local, reach, &tolerances, settings);
        self.local = local;
        skeleton.placement.translation = placed;
        &self.goal_reports
    }

    /// Moves the placement's translation out of the skeleton, and copies `problem` into
    /// `local` relative to it: the solve then works near the origin, where f32 keeps its
    /// precision however far the character stands from the world's origin (10 km away, f32
    /// positions are a millimetre apart). Returns the translation, to be added back (zero, and
    /// nothing moved, for a placement that is not finite).
    fn recenter(&mut self, skeleton: &mut Skeleton, problem: &BodyProblem) -> Vec3A {
        self.local.clone_from(problem);
        let origin = skeleton.placement.translation;
        if !origin.is_finite() {
            // (Left as it is, for the validation to report.)
            return Vec3A::ZERO;
        }
        let shift = Vec3::from(origin);
        for goal in &mut self.local.goals {
            goal.position -= shift;
        }
        for pole in &mut self.local.poles {
            pole.pole -= shift;
        }
        if let Some(home) = &mut self.local.root_home {
            home.translation -= origin;
        }
        skeleton.placement.translation = Vec3A::ZERO;
        origin
    }

    /// Moves the problem's movable joints (and the placement, with a floating root) so that
    /// the goals are met, primary ones first.
    ///
    /// On `Err` nothing was changed. On `Ok` the pose is the latest that meets every goal, else
    /// the one of least weighted error (a primary goal beyond its tolerance weighs 10⁴ times its
    /// squared excess, a secondary one its squared error relative to its tolerance: a slipping
    /// foot outweighs a hand a hundred tolerances off), within limits when
    /// [`BodySettings::use_limits`] is set.
    pub fn solve(
        &mut self,
        skeleton: &mut Skeleton,
        problem: &BodyProblem,
        settings: &BodySettings,
    ) -> Result<BodyReport, BodyError> {
        let placed = skeleton.placement.translation;
        let origin = self.recenter(skeleton, problem);
        let local = core::mem::take(&mut self.local);
        let result = self.solve_local(skeleton, &local, settings);
        self.local = local;
        // Back in the world: bit for bit as it was on an error (or a placement that stays).
        skeleton.placement.translation = if result.is_ok() && skeleton.placement.translation != Vec3A::ZERO {
            skeleton.placement.translation + origin
        } else {
            placed
        };
        result
    }

    /// [`solve`](Self::solve) of a problem relative to the placement's origin.
    fn solve_local(
        &mut self,
        skeleton: &mut Skeleton,
        problem: &BodyProblem,
        settings: &BodySettings,
    ) -> Result<BodyReport, BodyError> {
        validate(settings)?;
        self.prepare(skeleton, problem, settings)?;
        let reach = self.reach(skeleton, problem);
        let tolerances = Tolerances::new(settings, reach);
        // Beyond reach no restart can do better than stretching out (as for a chain).
        let restarts_allowed = if self.beyond_reach { 0 } else { settings.restarts };
        // Scaled by the lightest weight: every weight times c is the same problem.
        let lightest = problem
            .goals
            .iter()
            .flat_map(|g| {
                [(g.weight > 0.0).then_some(g.weight), g.has_orientation().then_some(g.rotation_weight)]
            })
            .flatten()
            .fold(f32::INFINITY, f32::min);
        let lightest = if lightest.is_finite() { f64::from(lightest) } else { 1.0 };
        let lambda = f64::from(settings.lambda) * f64::from(reach) * lightest;
        // Levenberg-Marquardt trust region as in the single-chain solver: a step that makes the
        // weighted error grow is undone and the damping raised.
        let max_boost = if lambda > 0.0 { f64::from(reach) * lightest * 2.0 / lambda } else { 1.0 };
        let mut boost = 1.0f64;
        let initial_placement = skeleton.placement;
        let mut accepted_merit = f64::INFINITY;
        let mut accepted_plain = f64::INFINITY;
        let mut accepted_placement = skeleton.placement;
        let mut errors = Vec::new();
        let mut goal_errors = Vec::new();
        let mut iterations = 0;
        let mut restarts = 0;
        let mut best_cost = f64::INFINITY;
        // The cost a pose must be below to replace the best pose (as for a chain, see
        // `RESTART_MARGIN`): the best cost within the attempt that found it, a margin below it
        // for a later attempt.
        let mut best_bar = f64::INFINITY;
        let mut best_all = false;
        let mut best_placement = skeleton.placement;
        let mut stall_reference = f64::INFINITY;
        let mut plain_reference = f64::INFINITY;
        let mut stall_since = 0;
        let home = problem.root_home.filter(|_| problem.floating_root && settings.root_return > 0.0);
        let has_null = !problem.poles.is_empty() || settings.rest_weight > 0.0 || home.is_some();
        let mut null_motion = if has_null { f64::INFINITY } else { 0.0 };
        // The iteration of this attempt's first pose that meets every goal.
        let mut all_since = None;
        // The factor of the rest-pose and root-home pulls: cut when a step the largest damping
        // cannot save grows the error (see below).
        let mut pull = 1.0f64;
        let has_pull = settings.rest_weight > 0.0 || home.is_some();
        // Whether the last step pulled while a secondary goal was unmet.
        let mut pulled_unmet = false;
        let mut last;
        // `reach` ran the forward pass of the start pose.
        let mut fresh = true;
        let stop = loop {
            if !core::mem::take(&mut fresh) {
                self.forward(skeleton);
            }
            let mut eval = self.rows(skeleton, problem, reach, &tolerances, settings);
            if iterations > 0 && lambda > 0.0 {
                // A step is undone only when it clearly made things worse: the null-space pulls
                // may cost a fraction of a tolerance, which the next step gives back.
                // (By the weighted merit and the plain one both: a step that brings a light goal
                // much closer while a heavy one slips by a few tolerances, which the next step
                // puts back, is kept.)
                let grew = |merit: f64, accepted: f64| merit > accepted * 1.01 + 0.5;
                let worse = !eval.all && grew(eval.merit, accepted_merit) && grew(eval.plain, accepted_plain);
                // A step that pulled while a secondary goal was unmet and still makes things
                // worse with the damping at its largest: what is left of it is mostly the
                // undamped pulls' second-order drift, so they are cut. (A step from a pose that
                // met every secondary goal is kept: the next step, without the pulls while only
                // primary goals are off, puts those back.)
                let cut_pull = pulled_unmet && boost >= max_boost && pull > MIN_PULL && null_motion > 0.0;
                if worse && (boost < max_boost || cut_pull) {
                    skeleton.placement = accepted_placement;
                    let joints = skeleton.joints_mut();
                    for (&j, a) in self.moved.iter().zip(&self.accepted_angles) {
                        joints[j as usize].angles = *a;
                    }
                    self.forward(skeleton);
                    eval = self.rows(skeleton, problem, reach, &tolerances, settings);
                    if cut_pull {
                        pull *= 0.25;
                    } else {
                        boost = (boost * 4.0).min(max_boost);
                    }
                } else {
                    boost = (boost * 0.5).max(1.0);
                }
            }
            let Evaluation { cost, merit, plain, worst, all, secondary_met } = eval;
            last = (cost, all);
            if merit <= accepted_merit || plain <= accepted_plain || all {
                accepted_merit = merit;
                accepted_plain = plain;
                accepted_placement = skeleton.placement;
                let joints = skeleton.joints();
                for (a, &j) in self.accepted_angles.iter_mut().zip(&self.moved) {
                    *a = joints[j as usize].angles;
                }
            }
            if settings.record_errors {
                errors.push(worst as f32);
                goal_errors.extend(self.goal_reports.iter().map(|g| g.error));
            }
            // The latest pose that meets every goal is the best (with null-space tasks it is the
            // most settled); otherwise the one of least weighted error.
            if all || (!best_all && cost < best_bar) {
                best_all = all;
                best_cost = cost;
                best_bar = cost;
                best_placement = skeleton.placement;
                let joints = skeleton.joints();
                for (b, &j) in self.best_angles.iter_mut().zip(&self.moved) {
                    *b = joints[j as usize].angles;
                }
            }
            if all && all_since.is_none() {
                all_since = Some(iterations);
            }
            let settle_spent = all_since.is_some_and(|i| iterations - i >= settings.settle_iterations);
            if all && (null_motion <= NULL_SETTLED || settle_spent) {
                break StopReason::Reached;
            }
            if iterations >= settings.max_iterations {
                break StopReason::MaxIterations;
            }
            let (weighted_progress, plain_progress) =
                (merit < stall_reference * STALL_FACTOR, plain < plain_reference * STALL_FACTOR);
            if weighted_progress {
                stall_reference = merit;
            }
            if plain_progress {
                plain_reference = plain;
            }
            let stalled = if weighted_progress || plain_progress {
                stall_since = iterations;
                false
            } else {
                iterations - stall_since >= settings.stall_iterations
            };
            // The null-space pulls (poles, rest pose, root home) move the goals only to second
            // order, but a primary goal's tolerance is tight: when only primary goals are off,
            // the next step is the goals' alone, which puts them back.
            let pulls = has_null && (all || !secondary_met);
            pulled_unmet = pulls && has_pull && !secondary_met;
            let step = if stalled {
                None
            } else {
                self.step(skeleton, lambda * boost, settings, home, reach, pulls.then_some(pull))
            };
            match step {
                // Every goal met and the pulls settled: the pose the step started from is kept,
                // so that a problem solved again from its own result changes nothing (0
                // iterations; the plugin then writes no transform).
                Some(null) => {
                    // The way home rides along with every step that pulls, and keeps a solve going
                    // while it has more than `HOME_SETTLED` to go: near home, or where the goals
                    // hold the root, it is not worth iterating for.
                    let home = if self.home_motion > HOME_SETTLED { self.home_motion } else { 0.0 };
                    let null = null.max(home);
                    if all && pulls && null <= NULL_SETTLED {
                        break StopReason::Reached;
                    }
                    if pulls {
                        null_motion = null;
                    }
                    self.apply(skeleton, f64::from(reach), settings);
                }
                None if all => break StopReason::Reached,
                None => {
                    if restarts >= restarts_allowed {
                        break StopReason::Stalled;
                    }
                    restarts += 1;
                    // (The cost is quadratic in the errors: the margin squared.)
                    best_bar = best_cost * f64::from((1.0 - RESTART_MARGIN) * (1.0 - RESTART_MARGIN));
                    self.random_pose(skeleton, restarts);
                    skeleton.placement = initial_placement;
                    accepted_merit = f64::INFINITY;
                    accepted_plain = f64::INFINITY;
                    boost = 1.0;
                    stall_reference = f64::INFINITY;
                    plain_reference = f64::INFINITY;
                    stall_since = iterations;
                    null_motion = if has_null { f64::INFINITY } else { 0.0 };
                    all_since = None;
                    pull = 1.0;
                }
            }
            iterations += 1;
        };
        // Keep the best pose seen (the goal reports are those of the current pose: every exit
        // of the loop comes right after `rows`).
        let (cost, all) = last;
        // (A pose of a later attempt that did not clear the bar is not the best, though its cost
        // may be below `best_cost`.)
        if !all && (best_all || best_cost.is_finite() && !(cost <= best_bar)) {
            skeleton.placement = best_placement;
            let joints = skeleton.joints_mut();
            for (&j, b) in self.moved.iter().zip(&self.best_angles) {
                joints[j as usize].angles = *b;
            }
            self.forward(skeleton);
            let restored = self.rows(skeleton, problem, reach, &tolerances, settings);
            if settings.record_errors {
                // The history ends at the errors of the pose returned.
                if let Some(last) = errors.last_mut() {
                    *last = restored.worst as f32;
                }
                let goals = self.goal_reports.len();
                let from = goal_errors.len().saturating_sub(goals);
                for (e, g) in goal_errors[from..].iter_mut().zip(&self.goal_reports) {
                    *e = g.error;
                }
            }
        }
        let reached = self.goal_reports.iter().all(|g| g.reached);
        Ok(BodyReport {
            reached,
            iterations,
            stop: Some(if reached { StopReason::Reached } else { stop }),
            epsilon: tolerances.epsilon,
            primary_epsilon: tolerances.primary,
            restarts,
            reach,
            goals: self.goal_reports.clone(),
            errors,
            goal_errors,
        })
    }

    /// Every free angle of a movable joint to a deterministic pseudo-random value within its
    /// limits (and ±π), for restart number `seed`.
    fn random_pose(&mut self, skeleton: &mut Skeleton, seed: u32) {
        let mut state = 0x9E37_79B9_7F4A_7C15_u64 ^ (u64::from(seed) << 32 | self.unknowns.len() as u64);
        let joints = skeleton.joints_mut();
        for u in &mut self.unknowns {
            u.clamped = 0;
            if u.axis >= 3 {
                continue;
            }
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            let t = (z >> 40) as f32 / (1u64 << 24) as f32;
            let j = &mut joints[u.joint as usize];
            let axis = u.axis as usize;
            j.angles[axis] = random_angle(j.min[axis], j.max[axis], t);
        }
    }

    /// Validates the input, lists unknowns and row blocks, clamps the start pose.
    fn prepare(
        &mut self,
        skeleton: &mut Skeleton,
        problem: &BodyProblem,
        settings: &BodySettings,
    ) -> Result<(), BodyError> {
        let len = skeleton.len();
        if problem.goals.is_empty() {
            return Err(BodyError::NoGoals);
        }
        if !skeleton.placement.is_finite() {
            return Err(BodyError::NonFinitePlacement);
        }
        // The skeleton first: a goal made from a broken skeleton (a pin below a zero scale) has
        // a NaN target, and the skeleton is what to fix.
        if skeleton.placement.matrix3.determinant() == 0.0 {
            return Err(BodyError::SingularScale { joint: None });
        }
        if problem.floating_root
            && let Some(home) = problem.root_home
            && !(home.is_finite() && home.matrix3.determinant() != 0.0)
        {
            return Err(BodyError::InvalidRootHome);
        }
        // The joints the solve reads: those of the goals and poles, the movable ones, and their
        // ancestors. A broken joint elsewhere (a limb no goal uses) is not this solve's concern.
        let mut read = core::mem::take(&mut self.needed);
        read.clear();
        read.resize(len, false);
        let goal_joints = problem.goals.iter().map(|g| g.joint).chain(problem.poles.iter().map(|p| p.joint));
        let movable = problem.movable.iter().enumerate().filter(|(_, m)| **m).map(|(i, _)| i);
        for joint in goal_joints.chain(movable) {
            let mut at = Some(joint);
            for _ in 0..len {
                match at {
                    // (Ancestors of a joint already marked are marked.)
                    Some(i) if i < len && !read[i] => {
                        read[i] = true;
                        at = skeleton.parent(i);
                    }
                    _ => break,
                }
            }
        }
        // A floating root turns about joint 0's pivot.
        if problem.floating_root && len > 0 {
            read[0] = true;
        }
        let reads = |i: &usize| read[*i];
        for (i, j) in skeleton.joints().iter().enumerate().filter(|(i, _)| reads(i)) {
            if !j.is_finite() {
                return Err(BodyError::NonFiniteJoint { joint: i });
            }
            // Zero, or so small that its reciprocal overflows: the frames below could not be
            // undone in f32.
            if !j.scale.recip().is_finite() {
                return Err(BodyError::SingularScale { joint: Some(i) });
            }
            // As the chain solver asks: a zero rest would hold the joint still whatever its
            // angles, a scaled one shear the frames below.
            let unit = |q: Quat| (q.length_squared() - 1.0).abs() <= 1e-4;
            if !(unit(j.rest) && unit(j.frame)) {
                return Err(BodyError::NonUnitRotation { joint: i });
            }
        }
        self.needed = read;
        for (i, g) in problem.goals.iter().enumerate() {
            if g.joint >= len {
                return Err(BodyError::UnknownJoint { joint: g.joint });
            }
            if !(g.position.is_finite() && g.orientation.is_none_or(Quat::is_finite)) {
                return Err(BodyError::NonFiniteTarget { goal: i });
            }
            // Weights finite and not negative, and some row with a positive weight to solve (a
            // look-at's rows are weighted by `weight`); an orientation that is a rotation.
            let valid = g.offset.is_finite()
                && (0.0..f32::INFINITY).contains(&g.weight)
                && (0.0..f32::INFINITY).contains(&g.rotation_weight)
                && g.aim.is_none_or(|a| unit_direction(a) != Vec3A::ZERO && g.weight > 0.0)
                && g.orientation.is_none_or(|q| q.length_squared() > 1e-12)
                && (g.weight > 0.0 || g.has_orientation());
            if !valid {
                return Err(BodyError::InvalidGoal { goal: i });
            }
        }
        for (i, p) in problem.poles.iter().enumerate() {
            let limb =
                (p.joint < len).then(|| skeleton.parent(p.joint).and_then(|m| skeleton.parent(m))).flatten();
            if limb.is_none() {
                return Err(BodyError::UnknownJoint { joint: p.joint });
            }
            if !p.pole.is_finite() {
                return Err(BodyError::NonFiniteTarget { goal: problem.goals.len() + i });
            }
            if !(p.weight.is_finite() && p.weight >= 0.0) {
                return Err(BodyError::InvalidGoal { goal: problem.goals.len() + i });
            }
        }
        self.unknowns.clear();
        for (i, joint) in skeleton.joints().iter().enumerate() {
            if !problem.movable.get(i).copied().unwrap_or(false) {
                continue;
            }
            for axis in 0..3 {
                if !joint.dof.has(axis) {
                    continue;
                }
                // (As in the chain solver.)
                match joint.axis_fault(axis) {
                    Some(AxisFault::Limits) => return Err(BodyError::InvalidLimits { joint: i, axis }),
                    Some(AxisFault::Stiffness) => return Err(BodyError::InvalidStiffness { joint: i, axis }),
                    None => {}
                }
                let s = joint.stiffness[axis];
                // An infinite stiffness locks the angle (as in the chain solver): not an unknown,
                // so no step and no restart moves it.
                if s == f32::INFINITY {
                    continue;
                }
                self.unknowns.push(Unknown {
                    joint: i as u32,
                    axis: axis as u8,
                    clamped: 0,
                    weight: 1.0 / f64::from(s),
                });
            }
        }
        if problem.floating_root && settings.root_weight > 0.0 {
            for axis in 3..9 {
                self.unknowns.push(Unknown {
                    joint: 0,
                    axis,
                    clamped: 0,
                    weight: f64::from(settings.root_weight),
                });
            }
        }
        if self.unknowns.is_empty() {
            return Err(BodyError::NoFreeDof);
        }
        // Row blocks, primary goals first, then secondary, then poles.
        self.blocks.clear();
        let mut row = 0;
        for level in [Priority::Primary, Priority::Secondary] {
            for (i, g) in problem.goals.iter().enumerate().filter(|(_, g)| g.priority == level) {
                let level = level as u8;
                if g.aim.is_some() {
                    self.blocks.push(Block { kind: BlockKind::Aim(i), joint: g.joint, level, row });
                    row += 3;
                } else if g.weight > 0.0 {
                    self.blocks.push(Block { kind: BlockKind::Position(i), joint: g.joint, level, row });
                    row += 3;
                }
                if g.has_orientation() {
                    self.blocks.push(Block { kind: BlockKind::Orientation(i), joint: g.joint, level, row });
                    row += 3;
                }
            }
        }
        for (i, p) in problem.poles.iter().enumerate() {
            let mid = skeleton.parent(p.joint).expect("checked above");
            // The rows act on the middle joint's position: the end's own angles do not move it.
            self.blocks.push(Block { kind: BlockKind::Pole(i), joint: mid, level: 2, row });
            row += 3;
        }
        // Ancestor tables and the joints forward kinematics needs.
        self.ancestors.clear();
        self.ancestors.resize(self.blocks.len() * len, false);
        let mut needed = core::mem::take(&mut self.needed);
        needed.clear();
        needed.resize(len, false);
        for (b, block) in self.blocks.iter().enumerate() {
            let mut node = Some(block.joint);
            // A pole's rows act on its joint's parent: its depth counts from the pole's joint,
            // which is the one an error names.
            let (named, mut depth) = match block.kind {
                BlockKind::Pole(i) => (problem.poles[i].joint, 1),
                _ => (block.joint, 0),
            };
            while let Some(j) = node {
                self.ancestors[b * len + j] = true;
                needed[j] = true;
                node = skeleton.parent(j);
                depth += 1;
                if depth > super::MAX_DEPTH {
                    return Err(BodyError::TooDeep { joint: named });
                }
            }
        }
        // Each block's columns: the root's six (translation columns are zero in rotational
        // rows), then the angles of its joint's movable ancestors, parents first.
        self.support.clear();
        self.support_of.clear();
        for b in 0..self.blocks.len() {
            let from = self.support.len() as u32;
            let anc = &self.ancestors[b * len..(b + 1) * len];
            let unknowns = self.unknowns.iter().enumerate();
            self.support.extend(unknowns.clone().filter_map(|(k, u)| (u.axis >= 3).then_some(k as u32)));
            self.support.extend(
                unknowns.filter_map(|(k, u)| (u.axis < 3 && anc[u.joint as usize]).then_some(k as u32)),
            );
            self.support_of.push((from, self.support.len() as u32));
        }
        self.shared_of.clear();
        for a in 0..self.blocks.len() {
            let (a0, a1) = self.support_of[a];
            let sa = &self.support[a0 as usize..a1 as usize];
            for b in 0..=a {
                let (b0, b1) = self.support_of[b];
                let sb = &self.support[b0 as usize..b1 as usize];
                let prefix = sa.iter().zip(sb).take_while(|(x, y)| x == y).count();
                debug_assert_eq!(
                    prefix,
                    sa.iter().filter(|k| sb.contains(k)).count(),
                    "what two blocks share is a prefix"
                );
                self.shared_of.push(prefix as u32);
            }
        }
        // A pole's rows also read the limb's end (a child of the middle joint, whose line is in).
        for p in &problem.poles {
            needed[p.joint] = true;
        }
        // Everything is checked: only now is the skeleton touched. Free angles start within
        // their limits, and with their whole turns taken off beyond ±WOUND (as in the chain
        // solver: out there f32 angles are too coarse to step).
        for (i, joint) in skeleton.joints_mut().iter_mut().enumerate() {
            if problem.movable.get(i).copied().unwrap_or(false) {
                if settings.use_limits {
                    joint.clamp_to_limits();
                }
                for axis in (0..3).filter(|&a| joint.dof.has(a)) {
                    let (lo, hi) = if settings.use_limits {
                        (joint.min[axis], joint.max[axis])
                    } else {
                        (f32::NEG_INFINITY, f32::INFINITY)
                    };
                    joint.angles[axis] = super::joint::unwound_within(joint.angles[axis], lo, hi);
                }
            }
        }
        // A floating root turns about joint 0's pivot (its columns and its way home): that
        // frame is computed even when no goal hangs below it (a second top joint, a prop), so
        // the pivot is never a leftover of an earlier solve.
        if problem.floating_root && len > 0 {
            needed[0] = true;
        }
        self.relevant.clear();
        self.relevant.extend((0..len).filter(|&j| needed[j]));
        self.needed = needed;
        let n = self.unknowns.len();
        self.jac.clear();
        self.jac.resize(row * n, 0.0);
        self.err.clear();
        self.err.resize(row, 0.0);
        self.active.resize(n, 0.0);
        self.delta.resize(n, 0.0);
        self.world.resize(len, Affine3A::IDENTITY);
        self.axes.resize(len, [Vec3A::ZERO; 3]);
        self.general.clear();
        self.general.resize(len, None);
        self.similar = self.frames_similar(skeleton);
        // (The unknowns are listed joint by joint.)
        self.moved.clear();
        for u in self.unknowns.iter().filter(|u| u.axis < 3) {
            if self.moved.last() != Some(&u.joint) {
                self.moved.push(u.joint);
            }
        }
        let joints = skeleton.joints();
        self.best_angles.clear();
        self.best_angles.extend(self.moved.iter().map(|&j| joints[j as usize].angles));
        self.accepted_angles.clone_from(&self.best_angles);
        self.goal_reports.clear();
        self.goal_reports.resize(problem.goals.len(), GoalReport::default());
        Ok(())
    }

    /// Whether the placement and every relevant joint's scale make every frame a rotation times
    /// a positive uniform scale.
    fn frames_similar(&self, skeleton: &Skeleton) -> bool {
        let placement = skeleton.placement.matrix3;
        is_similarity(placement)
            && placement.determinant() > 0.0
            && self.relevant.iter().all(|&j| uniform_scale(skeleton.joints()[j].scale))
    }

    /// The length the relative settings scale by: the longest goal chain (sum of the world
    /// lengths of the bones from its top movable joint to its effector, the whole line up with
    /// a floating root); when that is zero, the summed bone lengths of the joints the goals
    /// read; else one unit.
    fn reach(&mut self, skeleton: &Skeleton, problem: &BodyProblem) -> f32 {
        self.forward(skeleton);
        let mut reach = 0.0f32;
        self.beyond_reach = false;
        for g in &problem.goals {
            let (length, top) = self.goal_chain(skeleton, problem, g);
            reach = reach.max(if problem.floating_root { length } else { top.map_or(0.0, |(_, l)| l) });
            self.beyond_reach |= self.a_goal_beyond_reach(problem, g, top);
        }
        if reach > 0.0 && reach.is_finite() {
            return reach;
        }
        // No goal chain has a length (a goal on a joint at its movable parent's pivot, say): the
        // size of the skeleton's part the goals read, else of the whole skeleton, else one unit.
        let size: f32 = self
            .relevant
            .iter()
            .filter_map(|&j| {
                skeleton.parent(j).map(|p| self.world[j].translation.distance(self.world[p].translation))
            })
            .sum();
        if size > 0.0 && size.is_finite() {
            return size;
        }
        // A goal on the root alone (of a floating root): the whole skeleton's size.
        let whole: f32 = (0..skeleton.len())
            .filter_map(|j| {
                let parent = skeleton.parent(j)?;
                Some(
                    skeleton
                        .world_transform(j)
                        .translation
                        .distance(skeleton.world_transform(parent).translation),
                )
            })
            .sum();
        if whole > 0.0 && whole.is_finite() { whole } else { 1.0 }
    }

    /// A goal's chain after the forward pass: the summed world lengths from its effector up to
    /// the skeleton's root, and its top movable joint (the goal's own joint swings its offset)
    /// with the length from the effector up to that joint's pivot. A look-at's offset is not
    /// used.
    fn goal_chain(
        &self,
        skeleton: &Skeleton,
        problem: &BodyProblem,
        g: &Goal,
    ) -> (f32, Option<(usize, f32)>) {
        let movable = |j: usize| problem.movable.get(j).copied().unwrap_or(false);
        let offset = if g.aim.is_some() { Vec3A::ZERO } else { Vec3A::from(g.offset) };
        let mut length = self.world[g.joint].matrix3.mul_vec3a(offset).length();
        let mut top = movable(g.joint).then_some((g.joint, length));
        let mut node = g.joint;
        while let Some(p) = skeleton.parent(node) {
            length += self.world[node].translation.distance(self.world[p].translation);
            if movable(p) {
                top = Some((p, length));
            }
            node = p;
        }
        (length, top)
    }

    /// Whether position goal `g`, whose chain's top movable joint and length to it are `top`
    /// (from [`goal_chain`](Self::goal_chain)), has its target beyond the chain's reach:
    /// farther from that joint's pivot than the chain is long, the root fixed. No pose does
    /// better for it than stretching towards it, and restarts from other poses cannot help.
    fn a_goal_beyond_reach(&self, problem: &BodyProblem, g: &Goal, top: Option<(usize, f32)>) -> bool {
        let position = g.aim.is_none() && g.weight > 0.0;
        position
            && !problem.floating_root
            && top.is_some_and(|(top, length)| {
                Vec3A::from(g.position).distance(self.world[top].translation) > length
            })
    }

    /// World transforms and world Euler axes of the relevant joints.
    fn forward(&mut self, skeleton: &Skeleton) {
        let joints = skeleton.joints();
        for &j in &self.relevant {
            let joint = &joints[j];
            let base = skeleton.parent(j).map_or(skeleton.placement, |p| self.world[p]);
            let (rotation, axes) = joint.rotation_and_axes();
            // The same arithmetic as `Skeleton`'s own forward kinematics, so that an error the
            // solve measures is the error a caller measures.
            self.world[j] =
                base * Affine3A::from_scale_rotation_translation(joint.scale, rotation, joint.translation);
            let m = base.matrix3;
            if self.similar {
                // Every frame is a rotation times a positive uniform scale (checked in
                // `prepare` and `measure`): no mirroring, no general frames.
                self.axes[j] = axes.map(|a| (m * a).normalize_or_zero());
                continue;
            }
            // A mirroring frame turns the other way: L·(a × v) = det(Q)·(Q·a × Q·v) for L = s·Q.
            let sign = if m.determinant() < 0.0 { -1.0 } else { 1.0 };
            self.axes[j] = axes.map(|a| (m * a).normalize_or_zero() * sign);
            self.general[j] =
                (!is_similarity(m)).then(|| GeneralFrame { lin: m, inverse: m.inverse(), axes });
        }
    }

    /// Fills the Jacobian and error rows and measures the pose.
    fn rows(
        &mut self,
        skeleton: &Skeleton,
        problem: &BodyProblem,
        reach: f32,
        tolerances: &Tolerances,
        settings: &BodySettings,
    ) -> Evaluation {
        let n = self.unknowns.len();
        let max_error = settings.max_error_step * reach;
        let root_pivot = self.world.first().map_or(Vec3A::ZERO, |w| w.translation);
        for r in self.goal_reports.iter_mut() {
            *r = GoalReport { reached: true, error: 0.0, angle_error: 0.0 };
        }
        let mut sums = Sums::default();
        let mut worst = 0.0f64;
        // The heaviest goal weight of each level (position and look-at `weight`, orientation
        // `rotation_weight`): the merit and the cost count each goal's rows as the step weighs
        // them, relative to it (so that the trust region's slack keeps its meaning).
        let mut heaviest = [0.0f64; 3];
        for block in &self.blocks {
            let weight = match block.kind {
                BlockKind::Position(g) | BlockKind::Aim(g) => problem.goals[g].weight,
                BlockKind::Orientation(g) => problem.goals[g].rotation_weight,
                BlockKind::Pole(_) => continue,
            };
            let level = &mut heaviest[usize::from(block.level)];
            *level = level.max(f64::from(weight));
        }
        let reach64 = f64::from(reach);
        let share = |level: u8, weight: f32| {
            let top = heaviest[usize::from(level)];
            if top > 0.0 { f64::from(weight) / top } else { 0.0 }
        };
        for b in 0..self.blocks.len() {
            let block = self.blocks[b];
            let (epsilon, angle_epsilon) = if block.level == 0 {
                (tolerances.primary, tolerances.primary_angle)
            } else {
                (tolerances.epsilon, tolerances.angle)
            };
            // The point the rows act on (for position-like rows), the row scale and the error.
            let (point, scale, error, rotational) = match block.kind {
                BlockKind::Position(g) => {
                    let goal = &problem.goals[g];
                    let p = self.world[goal.joint].transform_point3a(Vec3A::from(goal.offset));
                    let e = Vec3A::from(goal.position) - p;
                    let d = error_length(e);
                    let report = &mut self.goal_reports[g];
                    report.error = d;
                    report.reached &= d <= epsilon;
                    let relative = f64::from(d) / f64::from(epsilon.max(f32::MIN_POSITIVE));
                    let merit_relative = f64::from(d / tolerances.merit_epsilon);
                    sums.add(block.level, relative, merit_relative, share(block.level, goal.weight));
                    worst = worst.max(f64::from(d));
                    (p, f64::from(goal.weight), if d > max_error { e * (max_error / d) } else { e }, false)
                }
                BlockKind::Aim(g) => {
                    let goal = &problem.goals[g];
                    let world = self.world[goal.joint];
                    let origin = world.translation;
                    let to_target = Vec3A::from(goal.position) - origin;
                    let range = error_length(to_target).max(1e-3 * reach);
                    // (The axis made a unit vector first: one of any finite length is a
                    // direction, and the frame's scale alone then sets the product's size.)
                    let axis = unit_direction(goal.aim.unwrap_or(Vec3::X));
                    let dir = (world.matrix3 * axis).normalize_or_zero();
                    let p = origin + dir * range;
                    // atan2 resolves small angles (acos of a dot product does not, below about
                    // 6e-4 rad in f32: more than a primary look-at's tolerance). An axis the
                    // frame collapses to nothing aims nowhere: not met.
                    let angle = if dir == Vec3A::ZERO {
                        core::f32::consts::PI
                    } else {
                        // (Of the target's direction: a distance whose square overflows, or
                        // underflows (1e-20), would make the angle infinite or lose small ones.)
                        let toward = unit_direction(Vec3::from(to_target));
                        dir.cross(toward).length().atan2(dir.dot(toward))
                    };
                    let report = &mut self.goal_reports[g];
                    report.error = error_length(Vec3A::from(goal.position) - p);
                    report.angle_error = report.angle_error.max(angle);
                    report.reached &= angle <= angle_epsilon;
                    let relative = f64::from(angle) / f64::from(angle_epsilon.max(f32::MIN_POSITIVE));
                    let merit_relative = f64::from(angle / tolerances.merit_angle);
                    sums.add(block.level, relative, merit_relative, share(block.level, goal.weight));
                    worst = worst.max(f64::from(report.error));
                    let e = Vec3A::from(goal.position) - p;
                    let d = error_length(e);
                    // The rows' error is `s·e`. One iteration's aim is capped on `e·reach/range`,
                    // the aimed point's error at one reach, without the weight (as a position
                    // goal's is: a heavier look-at turned slower), whatever the range (a cap on
                    // `e` itself held a target farther than about 1e6 reaches to a crawl, and
                    // past 1e10 to a stall).
                    let ds = d * (reach / range);
                    let s = f64::from(goal.weight.max(0.0)) * reach64 / f64::from(range);
                    (p, s, if ds > max_error { e * (max_error / ds) } else { e }, false)
                }
                BlockKind::Orientation(g) => {
                    let goal = &problem.goals[g];
                    let (_, current, _) = self.world[goal.joint].to_scale_rotation_translation();
                    let target = goal.orientation.unwrap_or(Quat::IDENTITY);
                    let mut q = target * current.conjugate();
                    if q.w < 0.0 {
                        q = -q;
                    }
                    let v = Vec3A::new(q.x, q.y, q.z);
                    let sin_half = v.length();
                    let angle = 2.0 * sin_half.atan2(q.w);
                    let report = &mut self.goal_reports[g];
                    report.angle_error = report.angle_error.max(angle);
                    report.reached &= angle <= angle_epsilon;
                    let relative = f64::from(angle) / f64::from(angle_epsilon.max(f32::MIN_POSITIVE));
                    let s = f64::from(goal.rotation_weight) * reach64;
                    let merit_relative = f64::from(angle / tolerances.merit_angle);
                    sums.add(block.level, relative, merit_relative, share(block.level, goal.rotation_weight));
                    let step_angle = angle.min(MAX_ANGLE_ERROR_STEP);
                    let e = if sin_half > 0.0 { v * (step_angle / sin_half) } else { Vec3A::ZERO };
                    (Vec3A::ZERO, s, e, true)
                }
                BlockKind::Pole(i) => {
                    let pole = &problem.poles[i];
                    let mid = skeleton.parent(pole.joint).expect("checked in prepare");
                    let top = skeleton.parent(mid).expect("checked in prepare");
                    let (a, m, e) = (
                        self.world[top].translation,
                        self.world[mid].translation,
                        self.world[pole.joint].translation,
                    );
                    let axis = (e - a).normalize_or_zero();
                    let centre = a + axis * (m - a).dot(axis);
                    let radius = m.distance(centre);
                    let towards = Vec3A::from(pole.pole) - centre;
                    let towards = towards - axis * towards.dot(axis);
                    let error = if radius > 0.0 && towards.length_squared() > 0.0 {
                        centre + towards.normalize() * radius - m
                    } else {
                        Vec3A::ZERO
                    };
                    let d = error.length();
                    (
                        m,
                        f64::from(pole.weight),
                        if d > max_error { error * (max_error / d) } else { error },
                        false,
                    )
                }
            };
            let row = block.row;
            // (In f64: a weight times a reach can overflow f32.)
            for r in 0..3 {
                self.err[row + r] = f64::from(error[r]) * scale;
            }
            let rows = &mut self.jac[row * n..(row + 3) * n];
            let (from, to) = self.support_of[b];
            // The columns outside the support are zero (from `prepare`).
            for &k in &self.support[from as usize..to as usize] {
                let (k, u) = (k as usize, &self.unknowns[k as usize]);
                let c = match u.axis {
                    0..3 => {
                        let j = u.joint as usize;
                        if rotational {
                            self.axes[j][u.axis as usize]
                        } else {
                            let to_point = point - self.world[j].translation;
                            match &self.general[j] {
                                // Non-uniform scale above the joint: L·(a × L⁻¹·(p − pivot)).
                                Some(g) => g.lin * g.axes[u.axis as usize].cross(g.inverse * to_point),
                                None => self.axes[j][u.axis as usize].cross(to_point),
                            }
                        }
                    }
                    3..6 if rotational => Vec3A::ZERO,
                    3..6 => Vec3A::AXES[(u.axis - 3) as usize] * reach,
                    _ => {
                        let axis = Vec3A::AXES[(u.axis - 6) as usize];
                        if rotational { axis } else { axis.cross(point - root_pivot) }
                    }
                };
                for r in 0..3 {
                    rows[r * n + k] = f64::from(c[r]) * scale;
                }
            }
        }
        let all = self.goal_reports.iter().all(|g| g.reached);
        let met = |priority| {
            problem.goals.iter().zip(&self.goal_reports).all(|(g, r)| r.reached || g.priority != priority)
        };
        let secondary_met = met(Priority::Secondary);
        self.levels_met = [met(Priority::Primary), secondary_met, false];
        let Sums { cost, merit, plain } = sums;
        Evaluation { cost, merit, plain, worst, all, secondary_met }
    }

    /// One task-priority damped least-squares step into `delta`, with the null-space levels
    /// when `pulls` is given (the factor of the rest-pose and root-home pulls). Returns the
    /// largest angle change due to the null-space levels (poles, rest pull; for the root's way
    /// home, its motion over the gain), or `None` if
    /// nothing can move.
    fn step(
        &mut self,
        skeleton: &Skeleton,
        lambda: f64,
        settings: &BodySettings,
        home: Option<Affine3A>,
        reach: f32,
        pulls: Option<f64>,
    ) -> Option<f64> {
        let n = self.unknowns.len();
        let rows = self.err.len();
        let joints = skeleton.joints();
        self.home_motion = 0.0;
        // Level boundaries (rows are sorted by level).
        let mut bounds = [rows; 4];
        bounds[0] = 0;
        for level in 1..3u8 {
            bounds[level as usize] = self.blocks.iter().find(|b| b.level >= level).map_or(rows, |b| b.row);
        }
        let levels = if pulls.is_some() { 3 } else { 2 };
        // Active set: an angle on a limit that the error (or the last step) pushes further out
        // sits this step out. The push is that of the first level (primary, secondary, poles)
        // that is not met and pulls on the angle, so a lower level never locks an angle a
        // higher one needs; with every level met, that of all the levels this step solves.
        let mut any = false;
        for (k, u) in self.unknowns.iter().enumerate() {
            let mut w = u.weight;
            if settings.use_limits && u.axis < 3 {
                let j = &joints[u.joint as usize];
                let axis = u.axis as usize;
                let theta = j.angles[axis];
                let at_max = theta >= j.max[axis] - LIMIT_TOLERANCE;
                let at_min = theta <= j.min[axis] + LIMIT_TOLERANCE;
                if at_max || at_min {
                    let push = |rows: core::ops::Range<usize>| -> f64 {
                        rows.map(|r| self.jac[r * n + k] * self.err[r]).sum()
                    };
                    let gradient = (0..levels)
                        .filter(|&l| !self.levels_met[l])
                        .map(|l| push(bounds[l]..bounds[l + 1]))
                        .find(|&g| g != 0.0)
                        .unwrap_or_else(|| push(0..bounds[levels]));
                    if (at_max && (u.clamped > 0 || gradient > 0.0))
                        || (at_min && (u.clamped < 0 || gradient < 0.0))
                    {
                        w = 0.0;
                    }
                }
            }
            self.active[k] = w;
            any |= w > 0.0;
        }
        if !any {
            return None;
        }
        // Every level's step lies in the row space: Δθ = W·Jᵀ·z for a vector `z` of one entry
        // per row, so the whole task-priority solve runs on the R×R Gram matrix K = J·W·Jᵀ.
        self.gram_all(rows);
        self.z.clear();
        self.z.resize(rows, 0.0);
        let lambda2 = lambda * lambda;
        // One Cholesky factor of K (regularised) serves every level and both pulls: its leading
        // block factors the rows above a level, and its rows below give that level's projected
        // Gram matrix (see `level_step`). The pulls need all of it, the levels the rows above
        // the last one.
        let root_moves = self.unknowns.last().is_some_and(|u| u.axis >= 3);
        let pulled = pulls.is_some() && (settings.rest_weight > 0.0 || (home.is_some() && root_moves));
        // The first row of the last level that has rows.
        let last_top = (1..levels).rev().find(|&l| bounds[l] < bounds[l + 1]).map_or(0, |l| bounds[l]);
        let factored = self.factor_gram(rows, if pulled { rows } else { last_top });
        for level in 0..levels {
            let (a, b) = (bounds[level], bounds[level + 1]);
            if a == b {
                continue;
            }
            if level == 2 {
                self.before.clone_from(&self.z);
            }
            // A level whose system fails (round-off with no damping) is left out; only the
            // primary goals' failure means nothing can move.
            if self.level_step(a, b, rows, lambda2, factored).is_none() && level == 0 {
                return None;
            }
        }
        // Δθ = W·Jᵀ·z.
        self.delta.iter_mut().for_each(|d| *d = 0.0);
        let mut delta = core::mem::take(&mut self.delta);
        self.add_jt(&self.z, &mut delta);
        self.delta = delta;
        for (d, w) in self.delta.iter_mut().zip(&self.active) {
            *d *= w;
        }
        let mut null_largest = 0.0f64;
        if pulls.is_some() && bounds[2] < rows {
            // The pole level's own share of Δθ: W·Jᵀ·(z − z_before).
            self.tmp.clear();
            self.tmp.resize(n, 0.0);
            for (b, z) in self.before.iter_mut().zip(&self.z) {
                *b = z - *b;
            }
            let mut tmp = core::mem::take(&mut self.tmp);
            self.add_jt(&self.before, &mut tmp);
            self.tmp = tmp;
            null_largest = self.tmp.iter().zip(&self.active).fold(0.0, |m, (t, w)| m.max((t * w).abs()));
        }
        if let Some(pull) = pulls.filter(|_| settings.rest_weight > 0.0 || home.is_some()) {
            // Both pulls live in the null space of every row, which needs K⁻¹ (factored above).
            let factored = factored == rows;
            // (A gain above 1 overshoots, above 2 swings ever further: it acts as 1.)
            let beta = f64::from(settings.rest_weight.min(1.0)) * pull;
            // The root motion the rest pull brings with it (its projection keeps the goals by
            // moving the root too), which the way home then takes into account.
            let mut rest_root = [0.0f64; 6];
            if beta > 0.0 {
                // z = −β·θ projected onto the null space of every row: z − W·Jᵀ·K⁻¹·J·z.
                self.tmp.clear();
                for (k, u) in self.unknowns.iter().enumerate() {
                    let z = if u.axis < 3 && self.active[k] > 0.0 {
                        -beta * f64::from(joints[u.joint as usize].angles[u.axis as usize])
                    } else {
                        0.0
                    };
                    self.tmp.push(z);
                }
                self.project_tmp(rows, factored);
                for ((d, p), u) in self.delta.iter_mut().zip(&self.tmp).zip(&self.unknowns) {
                    *d += p;
                    null_largest = null_largest.max(p.abs());
                    if u.axis >= 3 {
                        rest_root[usize::from(u.axis - 3)] = *p;
                    }
                }
            }
            if let Some(h) = home {
                // The root's way home: translation in units of the reach, rotation as a vector
                // about the root pivot, both scaled by the return gain.
                let gain = settings.root_return.min(1.0) * pull as f32;
                let current = skeleton.placement;
                let pivot = self.world.first().map_or(Vec3A::ZERO, |w| w.translation);
                // Where the pivot would be at home, and the turn from now to home.
                let home_pivot = (h * current.inverse()).transform_point3a(pivot);
                let (_, q_now, _) = current.to_scale_rotation_translation();
                let (_, q_home, _) = h.to_scale_rotation_translation();
                let mut turn = q_home * q_now.conjugate();
                if turn.w < 0.0 {
                    turn = -turn;
                }
                let (t, r) = (Vec3::from(home_pivot - pivot) * (gain / reach), turn.to_scaled_axis() * gain);
                let mut way = [0.0f64; 6];
                for (i, w) in way.iter_mut().enumerate() {
                    let aim = if i < 3 { t[i] } else { r[i - 3] };
                    *w = f64::from(aim) - rest_root[i];
                }
                // The root's own motion over the gain: about the offset still to close, times
                // the share of the way the goals let it go (the solve loop compares it with
                // `HOME_SETTLED`).
                let root_motion = self.home_step(rows, factored, &way);
                if gain > 0.0 {
                    self.home_motion = root_motion / f64::from(gain);
                }
            }
        }
        // The cap applies to angles (and the root's turn); a step that only moves the root is a
        // step too.
        let mut largest = 0.0f64;
        let mut moves = false;
        for (k, u) in self.unknowns.iter().enumerate() {
            let d = self.delta[k];
            if !d.is_finite() {
                return None;
            }
            moves |= d != 0.0;
            if u.axis < 3 || u.axis >= 6 {
                largest = largest.max(d.abs());
            }
        }
        if !moves {
            return None;
        }
        let step = f64::from(settings.step);
        let cap = f64::from(settings.max_angle_step);
        let scale = if largest * step > cap { cap / largest } else { step };
        for d in &mut self.delta {
            *d *= scale;
        }
        Some(null_largest * scale)
    }

    /// The Gram matrix `K = J·W·Jᵀ` of all rows into `k` (`rows²`, row major).
    fn gram_all(&mut self, rows: usize) {
        let n = self.unknowns.len();
        // J and W·J compressed to each block's support, so that each entry of K between two
        // blocks is a dot product over their common prefix.
        self.cjac.clear();
        self.cwjac.clear();
        for (block, &(from, to)) in self.blocks.iter().zip(&self.support_of) {
            let support = &self.support[from as usize..to as usize];
            for r in block.row..block.row + 3 {
                let row = &self.jac[r * n..(r + 1) * n];
                self.cjac.extend(support.iter().map(|&k| row[k as usize]));
                self.cwjac.extend(support.iter().map(|&k| row[k as usize] * self.active[k as usize]));
            }
        }
        self.k.clear();
        self.k.resize(rows * rows, 0.0);
        // Block by block: a foot and a hand share only the root and the joints above the hips.
        let mut pair = 0;
        let mut offset_a = 0;
        for (a, ba) in self.blocks.iter().enumerate() {
            let ma = (self.support_of[a].1 - self.support_of[a].0) as usize;
            let mut offset_b = 0;
            for (b, bb) in self.blocks[..=a].iter().enumerate() {
                let mb = (self.support_of[b].1 - self.support_of[b].0) as usize;
                let shared = self.shared_of[pair] as usize;
                pair += 1;
                for i in 0..3 {
                    let wi = &self.cwjac[offset_a + i * ma..offset_a + (i + 1) * ma];
                    // Within a block, the lower triangle.
                    let last = if a == b { i + 1 } else { 3 };
                    for j in 0..last {
                        let rj = &self.cjac[offset_b + j * mb..offset_b + (j + 1) * mb];
                        let s = dot(&wi[..shared], &rj[..shared]);
                        let (i, j) = (ba.row + i, bb.row + j);
                        self.k[i * rows + j] = s;
                        self.k[j * rows + i] = s;
                    }
                }
                offset_b += 3 * mb;
            }
            offset_a += 3 * ma;
        }
    }

    /// Adds `Jᵀ·z` to `out` (one entry per unknown), block by block over each block's support
    /// (the compressed rows of [`gram_all`](Self::gram_all)); the caller applies the weights.
    fn add_jt(&self, z: &[f64], out: &mut [f64]) {
        let mut offset = 0;
        for (block, &(from, to)) in self.blocks.iter().zip(&self.support_of) {
            let support = &self.support[from as usize..to as usize];
            let m = support.len();
            let rows = &self.cjac[offset..offset + 3 * m];
            offset += 3 * m;
            let (z0, z1, z2) = (z[block.row], z[block.row + 1], z[block.row + 2]);
            if z0 == 0.0 && z1 == 0.0 && z2 == 0.0 {
                continue;
            }
            let (r0, rest) = rows.split_at(m);
            let (r1, r2) = rest.split_at(m);
            for ((&k, (a, b)), c) in support.iter().zip(r0.iter().zip(r1)).zip(r2) {
                out[k as usize] += a * z0 + b * z1 + c * z2;
            }
        }
    }

    /// Subtracts `W·Jᵀ·y` from `tmp` (a joint-space motion; `jt` is scratch): a null-space
    /// task's motion less its row-space correction `y`.
    fn weighted_minus_jt(&mut self, y: &[f64]) {
        let n = self.unknowns.len();
        let mut jt = core::mem::take(&mut self.jt);
        jt.clear();
        jt.resize(n, 0.0);
        self.add_jt(y, &mut jt);
        for ((t, j), w) in self.tmp.iter_mut().zip(&jt).zip(&self.active) {
            *t -= w * j;
        }
        self.jt = jt;
    }

    /// Damped least squares for rows `a..b` in the null space of rows `0..a`, in row space:
    /// with `A = K[0..a, 0..a]`, `C = K[a..b, 0..a]` and `X = A⁻¹·Cᵀ`, the projected rows are
    /// `Ĵ = Jₗ − Xᵀ·J₍<ₗ₎`, `Ĵ·W·Ĵᵀ = K[a..b, a..b] − C·X`, and the step `W·Ĵᵀ·y` adds `y` to
    /// `z[a..b]` and `−X·y` to `z[0..a]`.
    ///
    /// Both come from the factor of `K` in `prev` (`factored` of its columns): with `L_A` its
    /// leading `a×a` block and `L_C` its rows `a..b` in columns `0..a`, `C·X = L_C·L_Cᵀ` and
    /// `X·y = L_A⁻ᵀ·(L_Cᵀ·y)`.
    fn level_step(&mut self, a: usize, b: usize, rows: usize, lambda2: f64, factored: usize) -> Option<()> {
        let r = b - a;
        if a > factored {
            // The rows above are singular (round-off with no damping): no projection to do.
            return None;
        }
        // Residual eₗ − Jₗ·Δθ = eₗ − K[a..b, :]·z.
        self.rhs.clear();
        for i in a..b {
            let krow = &self.k[i * rows..(i + 1) * rows];
            self.rhs.push(self.err[i] - dot(krow, &self.z));
        }
        // G = K[a..b, a..b] − L_C·L_Cᵀ.
        self.gram.clear();
        self.gram.resize(r * r, 0.0);
        for i in 0..r {
            let li = &self.prev[(a + i) * rows..(a + i) * rows + a];
            for j in 0..=i {
                let lj = &self.prev[(a + j) * rows..(a + j) * rows + a];
                let g = self.k[(a + i) * rows + a + j] - dot(li, lj);
                self.gram[i * r + j] = g;
                self.gram[j * r + i] = g;
            }
        }
        let diagonal = |i: usize| self.k[(a + i) * rows + a + i];
        let floor = regulariser(&self.gram, r, diagonal);
        for i in 0..r {
            self.gram[i * r + i] += lambda2 + floor * diagonal(i) + 1e-30;
        }
        if !cholesky_in_place(&mut self.gram, r) {
            return None;
        }
        cholesky_solve(&self.gram, r, &mut self.rhs);
        for (i, y) in self.rhs.iter().enumerate() {
            self.z[a + i] += y;
        }
        if a > 0 {
            self.col.clear();
            self.col.resize(a, 0.0);
            for (i, &y) in self.rhs.iter().enumerate() {
                let li = &self.prev[(a + i) * rows..(a + i) * rows + a];
                for (c, l) in self.col.iter_mut().zip(li) {
                    *c += l * y;
                }
            }
            solve_lower_transposed(&self.prev, rows, a, &mut self.col);
            for (z, xy) in self.z.iter_mut().zip(&self.col) {
                *z -= xy;
            }
        }
        Some(())
    }

    /// Factors the first `columns` columns of the Gram matrix of rows `0..rows` (regularised)
    /// into `prev` for [`level_step`](Self::level_step), [`project_tmp`](Self::project_tmp)
    /// and [`home_step`](Self::home_step). Returns how many were factored: fewer where a
    /// leading block is singular (the null space of those rows is then taken as empty).
    ///
    /// Each diagonal entry is raised by a tiny fraction of itself, so that the regularisation
    /// of a level's rows does not depend on the rows below it (a heavily weighted pole would
    /// otherwise loosen the primary goals' projection).
    fn factor_gram(&mut self, rows: usize, columns: usize) -> usize {
        self.prev.clear();
        self.prev.extend_from_slice(&self.k[..rows * rows]);
        for i in 0..rows {
            self.prev[i * rows + i] *= 1.0 + 1e-9;
            self.prev[i * rows + i] += 1e-30;
        }
        cholesky_columns(&mut self.prev, rows, columns)
    }

    /// Projects `tmp` (a joint-space motion `z`) in place onto the null space of rows
    /// `0..rows`: `z − W·Jᵀ·(J·W·Jᵀ)⁻¹·J·z`, with the factor from
    /// [`factor_gram`](Self::factor_gram) (`factored`: whether it succeeded; if not, `tmp` is
    /// zeroed).
    fn project_tmp(&mut self, rows: usize, factored: bool) {
        let n = self.unknowns.len();
        if rows == 0 {
            return;
        }
        if !factored {
            self.tmp.iter_mut().for_each(|z| *z = 0.0);
            return;
        }
        self.col.clear();
        self.col.resize(rows, 0.0);
        for (block, &(from, to)) in self.blocks.iter().zip(&self.support_of) {
            let support = &self.support[from as usize..to as usize];
            for r in block.row..block.row + 3 {
                let row = &self.jac[r * n..(r + 1) * n];
                self.col[r] = support.iter().map(|&k| row[k as usize] * self.tmp[k as usize]).sum();
            }
        }
        cholesky_solve(&self.prev, rows, &mut self.col);
        // z − W·Jᵀ·y.
        let y = core::mem::take(&mut self.col);
        self.weighted_minus_jt(&y);
        self.col = y;
    }

    /// The floating root's way home as a task of its own below every row (task priority, not
    /// a projected gradient: a projected pull on the root alone is almost all cancelled,
    /// because a root move shifts every goal by as much and the goals' correction takes the
    /// root back): the least `W⁻¹`-norm motion in the null space of rows `0..rows` whose root
    /// part comes closest to `way` (the six root unknowns), damped where the goals hold the
    /// root. Adds it to `delta` and returns the largest change of the root's own unknowns
    /// (reach units and radians): how far the root gets on its way, not the joints' share.
    ///
    /// With `N = P·W` the weighted null-space projector (`P = I − W·Jᵀ·K⁻¹·J`) and `S` the
    /// selection of the root unknowns: `Δ = N·Sᵀ·(S·N·Sᵀ + μ·I)⁻¹·way`, where
    /// `S·N·Sᵀ = W_root − Bᵀ·K⁻¹·B` for `B` the columns of `J·W` at the root unknowns (6×6).
    fn home_step(&mut self, rows: usize, factored: bool, way: &[f64; 6]) -> f64 {
        let n = self.unknowns.len();
        let mut root = [usize::MAX; 6];
        for (k, u) in self.unknowns.iter().enumerate() {
            if u.axis >= 3 && self.active[k] > 0.0 {
                root[usize::from(u.axis - 3)] = k;
            }
        }
        if root.contains(&usize::MAX) || (rows > 0 && !factored) {
            return 0.0;
        }
        // V = L⁻¹·B (rows × 6, row major in `x`), for K = L·Lᵀ: then Bᵀ·K⁻¹·B = Vᵀ·V and
        // K⁻¹·B·y = L⁻ᵀ·(V·y).
        self.x.clear();
        for r in 0..rows {
            self.x.extend(root.iter().map(|&k| self.jac[r * n + k] * self.active[k]));
        }
        solve_lower_6(&self.prev, rows, rows, &mut self.x);
        // M = S·N·Sᵀ + μ·I: W_root − Vᵀ·V, damped by `HOME_DAMPING` times the root's mobility
        // (so a root the goals hold gets a bounded, small motion).
        let mut vv = [0.0f64; 36];
        for v in self.x.as_chunks::<6>().0 {
            for (i, row) in vv.as_chunks_mut::<6>().0.iter_mut().enumerate() {
                for (e, vj) in row.iter_mut().zip(v) {
                    *e += v[i] * vj;
                }
            }
        }
        let mut m = [0.0f64; 36];
        let mut mobility = 0.0f64;
        for (i, &ki) in root.iter().enumerate() {
            mobility = mobility.max(self.active[ki]);
            for j in 0..6 {
                m[i * 6 + j] = if i == j { self.active[ki] } else { 0.0 } - vv[i * 6 + j];
            }
        }
        for i in 0..6 {
            m[i * 6 + i] += HOME_DAMPING * mobility;
        }
        if !cholesky_in_place(&mut m, 6) {
            return 0.0;
        }
        let mut y = *way;
        cholesky_solve(&m, 6, &mut y);
        // Δ = W·Sᵀ·y − W·Jᵀ·(K⁻¹·B·y).
        self.col.clear();
        self.col.extend(
            self.x.as_chunks::<6>().0.iter().map(|v| v.iter().zip(&y).map(|(v, y)| v * y).sum::<f64>()),
        );
        solve_lower_transposed(&self.prev, rows, rows, &mut self.col);
        self.tmp.clear();
        self.tmp.resize(n, 0.0);
        for (j, &k) in root.iter().enumerate() {
            self.tmp[k] = self.active[k] * y[j];
        }
        let c = core::mem::take(&mut self.col);
        self.weighted_minus_jt(&c);
        self.col = c;
        for (d, t) in self.delta.iter_mut().zip(&self.tmp) {
            *d += t;
        }
        root.iter().fold(0.0f64, |m, &k| m.max(self.tmp[k].abs()))
    }

    /// Adds `delta` to the angles (clamped) and to the floating root.
    fn apply(&mut self, skeleton: &mut Skeleton, reach: f64, settings: &BodySettings) {
        let root_pivot = Vec3::from(self.world.first().map_or(Vec3A::ZERO, |w| w.translation));
        let mut translation = Vec3::ZERO;
        let mut rotation = Vec3::ZERO;
        let joints = skeleton.joints_mut();
        for (u, &d) in self.unknowns.iter_mut().zip(&self.delta) {
            match u.axis {
                0..3 => {
                    let j = &mut joints[u.joint as usize];
                    let axis = u.axis as usize;
                    let mut theta = j.angles[axis] + d as f32;
                    u.clamped = 0;
                    if settings.use_limits {
                        if theta > j.max[axis] {
                            theta = j.max[axis];
                            u.clamped = 1;
                        } else if theta < j.min[axis] {
                            theta = j.min[axis];
                            u.clamped = -1;
                        }
                    }
                    j.angles[axis] = theta;
                }
                3..6 => translation[(u.axis - 3) as usize] = (d * reach) as f32,
                _ => rotation[(u.axis - 6) as usize] = d as f32,
            }
        }
        if translation != Vec3::ZERO || rotation != Vec3::ZERO {
            let turn = Affine3A::from_rotation_translation(Quat::from_scaled_axis(rotation), Vec3::ZERO);
            let about = Affine3A::from_translation(root_pivot + translation)
                * turn
                * Affine3A::from_translation(-root_pivot);
            let placed = about * skeleton.placement;
            if placed.is_finite() {
                skeleton.placement = placed;
            }
        }
    }
}

/// How good a pose is.
struct Evaluation {
    /// Picks the best pose: primary goals beyond their tolerance weigh far more.
    cost: f64,
    /// Drives the trust region and the stall test: every goal's error relative to the
    /// secondary tolerance, times its weight over the heaviest of its level, primary ones ×10.
    /// A planted foot's second-order slip of a few tenths of a millimetre (corrected by the next
    /// step) does not reject a step that brings a hand centimetres closer.
    merit: f64,
    /// The merit without the weights: progress in it also counts against a stall (a light goal
    /// closing in while a heavy one sits within its tolerance).
    plain: f64,
    /// Largest position error of the position and look-at goals, world units.
    worst: f64,
    /// Whether every goal is within tolerance.
    all: bool,
    /// Whether every secondary goal is within tolerance.
    secondary_met: bool,
}

/// Smallest tolerance the merit divides by, relative to the reach (positions) or in radians
/// (angles): about what f32 resolves. A zero tolerance is met by an exact hit only, and the
/// solve keeps the closest pose it finds.
const MIN_TOLERANCE: f32 = 1e-7;

/// The direction of `v` as a unit vector, computed without overflow or underflow for any
/// finite `v` (scaled by its largest component first); zero for a zero or non-finite `v`.
pub(crate) fn unit_direction(v: Vec3) -> Vec3A {
    by_largest(Vec3A::from(v)).map_or(Vec3A::ZERO, |(scaled, _)| scaled.normalize_or_zero())
}

/// A goal's share of the merit, from its error relative to the secondary tolerance.
fn merit_of(level: u8, relative: f64) -> f64 {
    if level == 0 { 10.0 * relative * relative } else { relative * relative }
}

/// The cost and the merits summed over the goals.
#[derive(Default)]
struct Sums {
    cost: f64,
    merit: f64,
    plain: f64,
}

impl Sums {
    /// Adds a goal: `relative` is its error over its own tolerance, `merit_relative` over the
    /// merit's, and `share` its weight over the heaviest of its level (position and look-at
    /// `weight`, orientation `rotation_weight`). The merit and a secondary goal's cost count
    /// the error times the share, as the step weighs the goals against each other (a primary
    /// goal's cost is its excess over its tolerance, whatever its weight); the plain merit
    /// counts it without.
    fn add(&mut self, level: u8, relative: f64, merit_relative: f64, share: f64) {
        self.merit += merit_of(level, share * merit_relative);
        self.plain += merit_of(level, merit_relative);
        self.cost += if level == 0 { goal_cost(0, relative) } else { goal_cost(level, share * relative) };
    }
}

impl Tolerances {
    fn new(settings: &BodySettings, reach: f32) -> Self {
        let epsilon = settings.epsilon.resolve(reach);
        Self {
            epsilon,
            angle: settings.angle_epsilon,
            // The merit divides by these: a zero tolerance counts as the least f32 resolves.
            merit_epsilon: epsilon.max(reach * MIN_TOLERANCE).max(f32::MIN_POSITIVE),
            merit_angle: settings.angle_epsilon.max(MIN_TOLERANCE),
            primary: settings.primary_epsilon.resolve(reach),
            primary_angle: settings.angle_epsilon * 0.1,
        }
    }
}

/// Tolerances in force, world units and radians.
struct Tolerances {
    epsilon: f32,
    angle: f32,
    /// `epsilon` and `angle` as the merit uses them: never zero.
    merit_epsilon: f32,
    merit_angle: f32,
    primary: f32,
    primary_angle: f32,
}

/// A goal's share of the weighted error that picks the best pose and drives the trust region,
/// from its error relative to its tolerance: a secondary goal counts its squared relative error;
/// a primary goal counts nothing within its tolerance and far more beyond it, so a pose that
/// lets a planted foot slip is hardly ever preferred, while the second-order wobble of a foot that
/// stays within its (tight) tolerance does not block the other goals.
fn goal_cost(level: u8, relative: f64) -> f64 {
    if level == 0 {
        let excess = (relative - 1.0).max(0.0);
        1e4 * excess * excess
    } else {
        relative * relative
    }
}

/// A tiny diagonal term that keeps a rank-deficient system (a goal no movable joint can
/// affect) defined without changing a well-posed one: this times each row's own scale (its
/// diagonal entry in `K`, given by `scale`), a 10⁻⁹ of the mean of the diagonal relative to
/// those scales. Relative to each row, so that a goal weighted 10⁵ times another does not drown
/// the other's rows in it (as a fraction of the whole trace did).
fn regulariser(gram: &[f64], n: usize, scale: impl Fn(usize) -> f64) -> f64 {
    let (mut sum, mut count) = (0.0, 0usize);
    for i in (0..n).filter(|&i| scale(i) > 0.0) {
        sum += gram[i * n + i] / scale(i);
        count += 1;
    }
    1e-9 * sum / count.max(1) as f64
}

fn validate(settings: &BodySettings) -> Result<(), BodyError> {
    let bad = |what| Err(BodyError::InvalidSettings(what));
    if !(settings.lambda.is_finite() && settings.lambda >= 0.0) {
        return bad("lambda must be finite and not negative");
    }
    if !(settings.step.is_finite() && settings.step > 0.0) {
        return bad("step must be finite and positive");
    }
    if !matches!(settings.epsilon, Tolerance::Absolute(e) | Tolerance::Relative(e) if e.is_finite() && e >= 0.0)
    {
        return bad("epsilon must be finite and not negative");
    }
    if !matches!(settings.primary_epsilon, Tolerance::Absolute(e) | Tolerance::Relative(e) if e.is_finite() && e >= 0.0)
    {
        return bad("primary_epsilon must be finite and not negative");
    }
    if !(settings.angle_epsilon.is_finite() && settings.angle_epsilon >= 0.0) {
        return bad("angle_epsilon must be finite and not negative");
    }
    if !(settings.max_angle_step.is_finite()
        && settings.max_angle_step > 0.0
        && settings.max_error_step > 0.0)
    {
        return bad("max_angle_step must be finite and positive, max_error_step positive");
    }
    if !(settings.rest_weight.is_finite() && settings.rest_weight >= 0.0) {
        return bad("rest_weight must be finite and not negative");
    }
    if !(settings.root_return.is_finite() && settings.root_return >= 0.0) {
        return bad("root_return must be finite and not negative");
    }
    if !(settings.root_weight.is_finite() && settings.root_weight >= 0.0) {
        return bad("root_weight must be finite and not negative");
    }
    Ok(())
}
