//! The components a user puts on entities: [`Bone`], [`IkChain`], [`IkTarget`], and the
//! [`IkStatus`] the plugin writes back.

use core::fmt;

use bevy::ecs::entity::{EntityMapper, MapEntities};
use bevy::prelude::*;

use crate::solver::{Dof, Method};

// The solver types are plain Rust (no bevy import in `solver`); give them reflection here, and
// what a scene needs to save and load them: the enums as enums (an inspector can switch a
// chain's method and edit its parameter), a DOF mask as the letters of its free axes.
#[allow(unused_qualifications, reason = "the macros need paths to register the solver's type paths")]
mod reflect_solver_types {
    use core::fmt;

    use bevy::prelude::ReflectDefault;
    use bevy::reflect::{ReflectDeserialize, ReflectSerialize};
    use serde::de::{self, Visitor};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use crate::solver::{Dof, Method, Priority, StopReason};

    bevy::reflect::impl_reflect_opaque!(
        (in bevy_jacobian_ik::solver) crate::solver::Dof(Clone, Debug, PartialEq, Hash, Default, Serialize, Deserialize)
    );
    bevy::reflect::impl_reflect!(
        #[reflect(Clone, Debug, PartialEq, Default)]
        #[type_path = "bevy_jacobian_ik::solver"]
        enum Method {
            PseudoInverse { threshold: f32 },
            DampedLeastSquares { lambda: f32 },
            SelectivelyDamped { gamma_max: f32 },
            Transpose,
        }
    );
    bevy::reflect::impl_reflect!(
        #[reflect(Clone, Debug, PartialEq, Hash, Default)]
        #[type_path = "bevy_jacobian_ik::solver"]
        enum Priority {
            Primary,
            Secondary,
        }
    );
    bevy::reflect::impl_reflect!(
        #[reflect(Clone, Debug, PartialEq, Hash)]
        #[type_path = "bevy_jacobian_ik::solver"]
        enum StopReason {
            Reached,
            MaxIterations,
            Stalled,
            OutOfReach,
        }
    );

    /// The letters of each mask, by its bits.
    const LETTERS: [&str; 8] = ["", "X", "Y", "XY", "Z", "XZ", "YZ", "XYZ"];

    /// Saved as the letters of its free angles in order: `"XYZ"` (a ball joint), `"Y"` (a hinge),
    /// `""` (rigid).
    impl Serialize for Dof {
        fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
            serializer.serialize_str(LETTERS[usize::from(self.bits() & 7)])
        }
    }

    /// Read from the letters [`Serialize`] writes, in any order and case; anything else (another
    /// letter, one given twice) is an error that says what a DOF mask is.
    impl<'de> Deserialize<'de> for Dof {
        fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
            struct Letters;
            impl Visitor<'_> for Letters {
                type Value = Dof;

                fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                    f.write_str(
                        r#"the letters of the free angles, each at most once: "XYZ", "Y", "XZ", "" for none"#,
                    )
                }

                fn visit_str<E: de::Error>(self, v: &str) -> Result<Dof, E> {
                    let mut bits = 0u8;
                    for c in v.chars() {
                        let bit = match c.to_ascii_uppercase() {
                            'X' => 1,
                            'Y' => 2,
                            'Z' => 4,
                            _ => return Err(E::invalid_value(de::Unexpected::Str(v), &self)),
                        };
                        if bits & bit != 0 {
                            return Err(E::invalid_value(de::Unexpected::Str(v), &self));
                        }
                        bits |= bit;
                    }
                    Ok(Dof::from_bits(bits))
                }
            }
            deserializer.deserialize_str(Letters)
        }
    }
}

/// The least-squares method of a chain: an alias of [`solver::Method`](crate::solver::Method).
/// The default is damped least squares with `lambda` 0.05 (of the chain's reach).
///
/// `IkSolver::DampedLeastSquares { lambda: 0.1 }` damps by a tenth of the chain's reach.
pub type IkSolver = Method;

/// Makes a joint movable by IK.
///
/// A joint is any entity with a [`Transform`] in a [`ChildOf`] hierarchy; without `Bone` it is
/// rigid but still part of the kinematics. With `Bone`, its local rotation is
/// `rest · Quat::from_euler(euler, a.x, a.y, a.z)`, where `a` are its IK angles in the order of
/// `euler` and `rest` its rest rotation; IK changes only the free angles (`dof`), within
/// `min..=max`. With an axis [`frame`](Self::frame) `F` it is `rest · F · from_euler(..) · F⁻¹`:
/// the angles turn about `F`'s axes (in the rest frame) instead of the rest frame's own.
///
/// The angles are read back from the incoming `Transform` each frame (so an animation playing
/// underneath is respected): `a = to_euler(F⁻¹ · rest⁻¹ · rotation · F)`. Angles that are not free keep
/// whatever that gives (zero when nothing else turns the bone).
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(BoneWritten)]
pub struct Bone {
    /// Which Euler angles IK may change.
    pub dof: Dof,
    /// Lower bound per Euler angle, radians, relative to the rest rotation.
    pub min: Vec3,
    /// Upper bound per Euler angle, radians, relative to the rest rotation.
    pub max: Vec3,
    /// The Euler order; angle `i` of the limits is its `i`-th angle.
    pub euler: EulerRot,
    /// Resistance per angle (default 1): an angle of stiffness 10 moves a tenth as readily.
    pub stiffness: Vec3,
    /// The rest rotation (local). `None` until the plugin captures the `Transform`'s rotation
    /// at the first frame it sees the bone (in the frame the `Bone` is added, before
    /// animation: the pose the scene or the game set, not a clip's first frame); setting it
    /// back to `None` captures it again (then after that frame's animation). Used
    /// normalised; a zero or non-finite quaternion is reported as [`IkProblem::InvalidRotation`].
    pub rest: Option<Quat>,
    /// Orientation of the frame whose X, Y and Z axes the Euler angles turn about, relative to
    /// the rest frame (default identity). Rig presets set it so that a hinge's angle turns about
    /// the limb's bend axis whatever the exporter's local axes are. Used normalised, like `rest`.
    pub frame: Quat,
    /// The IK angles the plugin last read or wrote, radians. Written by the plugin; they keep
    /// the Euler representation continuous from frame to frame (a rotation has several Euler
    /// triples, and only one may be within the limits). Setting them does not pose the bone:
    /// the plugin reads the pose from the `Transform` (set its rotation instead), and uses
    /// these only to choose among the Euler triples of that rotation. The plugin's writes do not
    /// mark the `Bone` changed (it would be every bone, every frame): `Changed<Transform>`
    /// shows what IK moved.
    pub angles: Vec3,
}

/// The plugin's bookkeeping for a [`Bone`] (kept out of it so that `Bone { dof, ..default() }`
/// works).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct BoneWritten {
    /// The local rotation the plugin last wrote to the `Transform` (or read back from it).
    /// While the `Transform` still holds it, `Bone::angles` are used as they are instead of
    /// being recovered from the rotation.
    pub(crate) rotation: Option<Quat>,
    /// On a skeleton's root that IK re-placed (root motion, pins, a pinned chain): the
    /// `Transform` it wrote, and within it the bone's own local transform (the rest is the
    /// skeleton's placement). While the `Transform` still holds what was written, the bone is
    /// read as that local transform and the placement as the remainder, so that the turn IK
    /// gave the whole skeleton is not read back as the bone's angles (and cut by its limits).
    pub(crate) placed: Option<(Transform, Transform)>,
}

impl Default for Bone {
    fn default() -> Self {
        Self::new(Dof::XYZ)
    }
}

impl Bone {
    /// A bone with the given free angles, no limits, unit stiffness, `EulerRot::XYZ`.
    #[must_use]
    pub const fn new(dof: Dof) -> Self {
        Self {
            dof,
            min: Vec3::NEG_INFINITY,
            max: Vec3::INFINITY,
            euler: EulerRot::XYZ,
            stiffness: Vec3::ONE,
            rest: None,
            frame: Quat::IDENTITY,
            angles: Vec3::ZERO,
        }
    }

    /// Sets the limits: radians, bounds on the Euler angles `(a.x, a.y, a.z)`.
    #[must_use]
    pub const fn with_limits(mut self, min: Vec3, max: Vec3) -> Self {
        self.min = min;
        self.max = max;
        self
    }

    /// Sets the Euler order.
    #[must_use]
    pub const fn with_euler(mut self, euler: EulerRot) -> Self {
        self.euler = euler;
        self
    }

    /// Sets the stiffness per angle.
    #[must_use]
    pub const fn with_stiffness(mut self, stiffness: Vec3) -> Self {
        self.stiffness = stiffness;
        self
    }

    /// Sets the rest rotation explicitly instead of capturing it from the `Transform`.
    #[must_use]
    pub const fn with_rest(mut self, rest: Quat) -> Self {
        self.rest = Some(rest);
        self
    }

    /// Sets the axis frame the Euler angles turn about (see [`frame`](Self::frame)).
    #[must_use]
    pub const fn with_frame(mut self, frame: Quat) -> Self {
        self.frame = frame;
        self
    }

    /// Puts the bone back in its rest pose: the `Transform`'s rotation becomes
    /// [`rest`](Self::rest) (normalised where it is not unit length, as the plugin uses it) and
    /// [`angles`](Self::angles) zero; its translation and scale are left alone. Returns `false`
    /// and changes nothing when the rest is not known yet (the plugin captures it the first
    /// frame it sees the bone) or is a zero or non-finite quaternion.
    ///
    /// A chain turned off (its [`weight`](IkChain::weight) at 0, the chain entity `Disabled`, or
    /// its `IkChain` removed) leaves its bones where IK last put them, unless an animation
    /// writes them: this takes them back (the tuning panel's "Reset pose" does it for a chain's
    /// bones).
    pub fn reset_to_rest(&mut self, transform: &mut Transform) -> bool {
        let Some(rest) = self.rest.and_then(unit_rotation) else { return false };
        transform.rotation = rest;
        self.angles = Vec3::ZERO;
        true
    }
}

/// A bone's rotation as the plugin uses it: as it is when it is unit length to within 1e-5,
/// else normalised; `None` for a zero or non-finite quaternion.
pub(crate) fn unit_rotation(q: Quat) -> Option<Quat> {
    let length_squared = q.length_squared();
    if (length_squared - 1.0).abs() <= 1e-5 {
        Some(q)
    } else if length_squared.is_finite() && length_squared > 1e-12 {
        Some(q / length_squared.sqrt())
    } else {
        None
    }
}

/// An entity whose world position is an IK target. Any entity with a `Transform` can be a
/// chain's target; this component asks for the end bone's orientation too, and tools (the
/// tuning panel) find targets by it.
///
/// With [`rotation_weight`](Self::rotation_weight) above 0 the chain's end bone should also take
/// the target's world rotation (a foot flat on sloped ground, a hand on a handle): three more
/// rows in the solve, so the chain is solved by the full-body solver. It is the bone's own world
/// rotation that is matched, with no offset: give the target the rotation the bone should have.
/// A foot bone's axes are the exporter's, so "flat" is the foot's world rotation in the rest
/// pose (read from its `GlobalTransform` once), turned by the slope; only on a rig whose foot
/// bones rest unrotated, as the bundled humanoid's do, is a target's identity rotation flat.
#[derive(Component, Clone, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(Transform)]
pub struct IkTarget {
    /// Weight of the orientation goal: one radian of rotation error counts like this many
    /// reaches of position error. 0 (the default): position only. Negative or not finite is
    /// reported as [`IkProblem::InvalidSettings`] on the chains aiming at this target.
    pub rotation_weight: f32,
}

impl IkTarget {
    /// A position-only target.
    pub const POSITION: Self = Self { rotation_weight: 0.0 };

    /// A target whose world rotation the end bone should match too, with weight 1.
    pub const WITH_ROTATION: Self = Self { rotation_weight: 1.0 };

    /// Sets [`rotation_weight`](Self::rotation_weight): `IkTarget::POSITION.with_rotation_weight(0.5)`
    /// asks for the end bone's orientation at half the weight of [`WITH_ROTATION`](Self::WITH_ROTATION).
    #[must_use]
    pub const fn with_rotation_weight(mut self, rotation_weight: f32) -> Self {
        self.rotation_weight = rotation_weight;
        self
    }

    /// Checks the orientation weight.
    pub(crate) fn check(&self) -> Result<(), IkProblem> {
        if !(self.rotation_weight.is_finite() && self.rotation_weight >= 0.0) {
            return Err(IkProblem::InvalidSettings("the target's rotation_weight is negative or not finite"));
        }
        Ok(())
    }
}

/// Priority of a chain's goal when several chains of one skeleton are solved together.
pub use crate::solver::Priority as IkPriority;

/// Why a chain's solve stopped, in [`IkStatus::stop`]: an alias of
/// [`solver::StopReason`](crate::solver::StopReason).
pub use crate::solver::StopReason as IkStopReason;

/// Marks a character's root inside a larger hierarchy: the plugin's walks up from the bones stop
/// here, so a character parented under a level entity, a vehicle or a moving platform is a
/// skeleton of its own (solved in parallel with the others), and what a pin, root motion or a
/// pinned chain moves is this entity, never its parent. Without it a skeleton is the whole
/// hierarchy up to its top entity. [`IkRootMotion`] implies it.
///
/// With the `gltf` feature the root of a glTF scene that gets bones when it spawns (from node
/// extras or an [`IkRig`](crate::gltf::IkRig)) is made an `IkRoot`, so a character spawned
/// under a level, a vehicle or a player entity (an `IkRoot` of its own or not) is a skeleton
/// of its own. Not where the entity holding the scene root (its parent) has [`IkRootMotion`]:
/// that entity is then the character's root. Root motion added to the holder later, or the
/// scene root moved below such a holder, takes over from the automatic root; with the root
/// motion removed, or the scene root moved elsewhere, it is one again. An automatic root the
/// game removes, or inserts an `IkRoot` over, is the game's to decide from then on.
#[derive(Component, Clone, Debug, Default, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
pub struct IkRoot;

/// On a skeleton's root (its [`IkRoot`], or the top entity of its hierarchy): the full-body
/// solve may move and turn the whole skeleton, not only bend its bones.
///
/// With it, primary chains keep the feet planted while the hips drop and turn so the hands reach
/// further. All chains of the skeleton are then solved as one problem, and the root's
/// `Transform` is written back (blended by the largest chain weight). The root is pulled back
/// towards where the game last put it (its *home*: the `Transform` it had before IK first moved
/// it, or whatever the game or an animation sets later), in the freedom the goals leave.
///
/// The game's moves and IK's offset share this `Transform`: a game that sets it outright each
/// frame (a path, an animation) gives a new home each time, but a character controller that
/// moves it by increments (`translation += velocity * dt`) would start every move from where IK
/// put it, and the offset would become part of home. Move a parent entity instead and put
/// `IkRootMotion` on the model's root below it: IK's offset then lives in the model root's
/// local `Transform`, which the controller never touches (the parent is the skeleton's base,
/// like a level above an [`IkRoot`]).
///
/// The root may itself be a [`Bone`]: the move and turn IK gives the whole skeleton stay the
/// skeleton's placement in the root's `Transform` (until something else writes it), apart from
/// the bone's own angles, which keep within its limits.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(IkRoot, RootMotionState)]
pub struct IkRootMotion {
    /// Gain of the pull back home per iteration (default 0.1; 0: the root stays wherever IK
    /// moved it).
    /// Negative or not finite is reported as [`IkProblem::InvalidSettings`] on the skeleton's
    /// chains, which are then not solved.
    pub return_weight: f32,
}

impl Default for IkRootMotion {
    fn default() -> Self {
        Self { return_weight: 0.1 }
    }
}

impl IkRootMotion {
    /// Sets [`return_weight`](Self::return_weight): `IkRootMotion::default().with_return_weight(0.0)`
    /// leaves the root wherever IK moved it.
    #[must_use]
    pub const fn with_return_weight(mut self, return_weight: f32) -> Self {
        self.return_weight = return_weight;
        self
    }
}

/// The plugin's bookkeeping for an [`IkRootMotion`] (kept out of it, like [`BoneWritten`]).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct RootMotionState {
    /// The game's placement of the root.
    pub(crate) home: Option<Transform>,
    /// What IK last wrote to the root's `Transform`.
    pub(crate) written: Option<Transform>,
}

/// Holds a bone at the world pose it has when IK starts this frame (after animation): the rest
/// of the body moves about it.
///
/// A pin is a primary goal (position and orientation) of the skeleton's full-body solve, and the
/// skeleton's root may move and turn to keep it: a hand on a wall, a foot on a ledge. It acts
/// only on skeletons that have at least one [`IkChain`]. The root is the character's
/// [`IkRoot`], or else the top of its hierarchy, and its `Transform` is written back: without
/// [`IkRootMotion`] it stays wherever the pins last needed it (as with a pinned chain), with it
/// the root is also pulled back towards where the game put it, as far as the pins allow.
///
/// Where nothing but IK moved the bone since the last frame, it is held where it was held
/// then: a primary goal is met within its tolerance, and a hold taken afresh from there every
/// frame would walk away while the rest of the body moves. Nothing else moved it where the
/// `Transform`s from the skeleton's root down to it are as IK left them, bit for bit, and it is
/// where the solve left it to rounding; the hold moves with the skeleton's parent (a platform,
/// a level) as it moves, and any other motion, however slow, takes the hold afresh from where
/// the bone is (while that lasts, the hold may walk by the pin's tolerance each frame).
///
/// A pin that cannot be used (a NaN or infinite `Transform` on its line, a bone above it that
/// cannot be solved, or no skeleton root to be found: a `ChildOf` cycle through it, a hierarchy
/// too deep, no `Transform` of its own) is left out of the solve with one warning, and its
/// [`IkPinStatus::problem`] says why until it can be used again.
#[derive(Component, Clone, Debug, Default, PartialEq, Eq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(IkPinStatus)]
pub struct IkPin;

/// Whether an [`IkPin`] is in use: added with it, and updated each frame the plugin groups or
/// solves its skeleton.
///
/// The plugin's output, like [`IkStatus`]: `#[non_exhaustive]`, so that it can grow without
/// breaking code that reads it.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[non_exhaustive]
pub struct IkPinStatus {
    /// Whether the pin held its bone in this frame's solve. False until its skeleton is first
    /// solved, while the pin finds no skeleton with an [`IkChain`] (a pin acts only on those: one
    /// not in a hierarchy yet, or on a character without chains), and while it has a
    /// [`problem`](Self::problem).
    pub in_use: bool,
    /// Why the pin is left out of the solve, if it is: the problem of the bone that could not
    /// be read (the pin itself, or a bone above it), as a chain would report it.
    pub problem: Option<IkProblem>,
}

/// A chain from `start` to `end` reaching for `target`.
///
/// The joints are the path from the end bone up to the start bone (through their lowest common
/// ancestor when the start is not an ancestor of the end: then the start keeps its world pose and
/// the rest of the body follows, held where it was held last frame if nothing but IK moved it
/// since, as an [`IkPin`] is; across a bone scaled unevenly above the start such a chain is
/// solved by the full-body solver, which moves the root rigidly). Put it on any entity,
/// typically its own.
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(IkStatus)]
#[component(map_entities)]
pub struct IkChain {
    /// The first bone that may move.
    pub start: Entity,
    /// The bone that must touch the target.
    pub end: Entity,
    /// The entity whose world position is the target.
    pub target: Entity,
    /// Fraction of each computed angle change applied per iteration (default 1, the full
    /// step; finite and above 0, else [`IkProblem::InvalidSettings`]). Smaller is slower and
    /// smoother; above about 2 the iteration overshoots and diverges (see the README's step and
    /// epsilon table).
    pub step: f32,
    /// Tolerance in world units; `None` for 1e-3 of the chain's reach. Chains solved together
    /// as one full-body problem take the first chain's value (see [`order`](Self::order)), and
    /// `None` is then 1e-3 of that problem's reach; a primary goal there is held to 2e-5 of the
    /// reach whatever this says (see [`priority`](Self::priority)).
    pub epsilon: Option<f32>,
    /// Most iterations per frame.
    pub max_iterations: u32,
    /// Restarts from other poses when a solve stalls short of the target (see
    /// [`SolveSettings::restarts`](crate::solver::SolveSettings::restarts); default
    /// [`DEFAULT_RESTARTS`](crate::solver::SolveSettings::DEFAULT_RESTARTS)). They find the poses
    /// a local minimum or a limit hides from the pose the frame starts from, but a chain whose
    /// limits keep it from its target spends up to `max_iterations` on them in every frame that
    /// changes its problem. In a scene that stands still a chain (or full-body set) whose solve
    /// left its pose as it was is not solved again until its bones, base, target or settings change
    /// (the solve would repeat exactly; its [`IkStatus`] repeats that solve's with 0 iterations):
    /// a limited arm in the headless tests takes 100 iterations in each of its first three
    /// frames, then 0. Under animation, where
    /// each frame starts again from the animated pose, a restart's pose that wins in one frame
    /// and not the next would make the limb jump: a chain solved alone starts its first restart
    /// from last frame's pose as IK left it (blended by `weight`; see
    /// [`Chain::previous`](crate::solver::Chain::previous)), so
    /// it finds that pose again (a limited arm under an animation holding its rest pose,
    /// following a target its limits keep it from for 600 frames in the headless tests: 6
    /// jumps of over 0.1 rad, 13 before, 3 without restarts, which miss the target in 313
    /// frames against 177). 0 turns them off; chains solved together as one full-body problem
    /// take the first chain's value (and do not start from last frame's result).
    pub restarts: u32,
    /// The least-squares method of single-chain solves. A chain solved as part of a full-body
    /// problem (shared bones, pins, root motion, orientation, look-at or pole) is solved by
    /// damped least squares: with this `lambda` when the method is damped least squares, else
    /// with [`BodySettings::DEFAULT_LAMBDA`](crate::solver::BodySettings::DEFAULT_LAMBDA).
    pub solver: IkSolver,
    /// The point that must touch the target, in the end bone's frame and its local units (the
    /// bone's world scale applies: under a glTF armature scaled ×0.01, an offset of 8 cm is
    /// `8.0`). Default zero: the end bone's origin.
    #[doc(alias = "effector")]
    pub effector_offset: Vec3,
    /// Blend with the incoming (animated) pose: 0 leaves it, 1 is full IK. Clamped to `0..=1`
    /// when used; NaN is reported as [`IkProblem::InvalidSettings`]. The incoming pose is what
    /// the bones hold when IK starts the frame: under an animation that writes them every frame,
    /// the animated pose; with nothing writing them, last frame's result, so a weight below 1
    /// then closes a share of the remaining distance each frame (it fades in, and does not fade
    /// out: lowering it leaves the pose where IK put it). At 0 the chain is not solved: its
    /// [`IkStatus`] is measured on the pose applied (with no iteration), and it takes no part
    /// in the full-body solve of the chains it shares bones with (it moves neither those bones
    /// nor the root).
    pub weight: f32,
    /// Gain per iteration of the null-space pull towards the rest pose (default 0: none; the
    /// `reach`, `pinned` and `asf` examples use 0.05). It acts only where the target leaves the pose free, so it never
    /// pulls the end off the target; above 1 it acts as 1, [`Method::Transpose`] ignores it,
    /// and negative or not finite is [`IkProblem::InvalidSettings`] (see
    /// [`SolveSettings::rest_weight`](crate::solver::SolveSettings::rest_weight)).
    pub rest_weight: f32,
    /// Most iterations per frame the rest-pose pull (and a pole, or a root's way home) may go
    /// on once every goal is met, on top of those that reach the target (see
    /// [`SolveSettings::settle_iterations`](crate::solver::SolveSettings::settle_iterations)):
    /// a character standing still settles over as many frames as it needs; an animated one,
    /// which starts every frame from its animation, pays at most this many settling iterations
    /// per frame. Chains solved together as one full-body problem take the first chain's value
    /// (as they do its other settings).
    pub settle_iterations: u32,
    /// Whether bone limits are enforced.
    pub use_limits: bool,
    /// Chains on one skeleton that are solved separately (they share no movable bone) are
    /// solved in increasing `order`, then by entity index (spawn order, except that Bevy gives a
    /// new entity the index of one despawned before: set `order` where it matters); a set
    /// solved together comes at the place of
    /// its first chain. Chains at weight 0, which move nothing, are measured after the others.
    /// A chain whose target hangs from bones another chain moves (the left hand on a rifle the
    /// right hand holds) follows that chain's result only when it solves after it: give the
    /// carrying chain the lower `order`.
    pub order: i32,
    /// Whether to keep the error after each iteration in [`IkStatus::errors`].
    pub record_errors: bool,
    /// Primary goals (planted feet) are met first; secondary ones (reaching hands) only in the
    /// freedom they leave. Matters when chains of one skeleton are solved together.
    pub priority: IkPriority,
    /// An entity whose position sets the bend plane of the limb that ends at `end`: the end
    /// bone's parent (elbow, knee) points towards it. Applied below every goal. It may hang
    /// from the body above the chain's start (it follows bones a chain solved earlier in the
    /// frame moved, as a target does), not from bones the chain moves
    /// ([`IkProblem::PoleMovesWithChain`]).
    pub pole: Option<Entity>,
    /// Look-at: instead of touching the target, this axis of the end bone (in its own frame)
    /// points at it, e.g. a head's forward axis. The axis starts at the end bone's origin (the
    /// [`effector_offset`](Self::effector_offset) is not used), and [`IkStatus::reached`] means the
    /// angle between the axis and the target is within the orientation tolerance (0.25°, a
    /// tenth of that for a primary chain), while [`IkStatus::error`] is the distance of the
    /// aimed point (on the axis, at the target's range) from the target.
    pub aim: Option<Vec3>,
}

/// A chain with default settings whose `start`, `end` and `target` are
/// [`Entity::PLACEHOLDER`]: what reflection builds on when it has no whole chain to copy (an
/// inspector adding the component, or a scene saved before a setting existed, whose missing
/// settings take these values). Until its entities are set it is not solved, and its
/// [`IkStatus::problem`] names the missing entity.
impl Default for IkChain {
    fn default() -> Self {
        Self::new(Entity::PLACEHOLDER, Entity::PLACEHOLDER, Entity::PLACEHOLDER)
    }
}

impl IkChain {
    /// A chain with default settings: `start` is the first bone that may move (a shoulder),
    /// `end` the bone that must touch (a hand), `target` the entity it reaches for.
    ///
    /// `start` is normally an ancestor of `end`. When it is not (the two swapped, or the other
    /// hand), the start is *pinned*: it keeps its world pose and IK moves the skeleton's root
    /// instead (see [`IkChain`]).
    #[must_use]
    pub fn new(start: Entity, end: Entity, target: Entity) -> Self {
        Self {
            start,
            end,
            target,
            step: 1.0,
            epsilon: None,
            max_iterations: crate::solver::SolveSettings::DEFAULT_MAX_ITERATIONS,
            restarts: crate::solver::SolveSettings::DEFAULT_RESTARTS,
            solver: IkSolver::default(),
            effector_offset: Vec3::ZERO,
            weight: 1.0,
            rest_weight: 0.0,
            settle_iterations: crate::solver::SolveSettings::DEFAULT_SETTLE_ITERATIONS,
            use_limits: true,
            order: 0,
            record_errors: false,
            priority: IkPriority::Secondary,
            pole: None,
            aim: None,
        }
    }

    /// Sets the step.
    #[must_use]
    pub const fn with_step(mut self, step: f32) -> Self {
        self.step = step;
        self
    }

    /// Sets the tolerance in world units.
    #[must_use]
    pub const fn with_epsilon(mut self, epsilon: f32) -> Self {
        self.epsilon = Some(epsilon);
        self
    }

    /// Sets the iteration cap per frame.
    #[must_use]
    pub const fn with_max_iterations(mut self, max_iterations: u32) -> Self {
        self.max_iterations = max_iterations;
        self
    }

    /// Sets the number of restarts (see [`restarts`](Self::restarts)).
    #[must_use]
    pub const fn with_restarts(mut self, restarts: u32) -> Self {
        self.restarts = restarts;
        self
    }

    /// Sets the method.
    #[must_use]
    pub const fn with_solver(mut self, solver: IkSolver) -> Self {
        self.solver = solver;
        self
    }

    /// Sets the effector offset (end bone's frame and local units, see
    /// [`effector_offset`](Self::effector_offset)).
    #[must_use]
    pub const fn with_effector_offset(mut self, offset: Vec3) -> Self {
        self.effector_offset = offset;
        self
    }

    /// Sets the blend weight, clamped to `0..=1` when used.
    #[must_use]
    pub const fn with_weight(mut self, weight: f32) -> Self {
        self.weight = weight;
        self
    }

    /// Sets whether bone limits are enforced (see [`use_limits`](Self::use_limits)).
    #[must_use]
    pub const fn with_limits(mut self, use_limits: bool) -> Self {
        self.use_limits = use_limits;
        self
    }

    /// Sets whether the error after each iteration is kept in [`IkStatus::errors`].
    #[must_use]
    pub const fn with_recorded_errors(mut self, record: bool) -> Self {
        self.record_errors = record;
        self
    }

    /// Sets the rest-pose pull.
    #[must_use]
    pub const fn with_rest_weight(mut self, rest_weight: f32) -> Self {
        self.rest_weight = rest_weight;
        self
    }

    /// Sets the most iterations per frame spent settling once every goal is met.
    #[must_use]
    pub const fn with_settle_iterations(mut self, settle_iterations: u32) -> Self {
        self.settle_iterations = settle_iterations;
        self
    }

    /// Sets the order among chains of the same skeleton.
    #[must_use]
    pub const fn with_order(mut self, order: i32) -> Self {
        self.order = order;
        self
    }

    /// Sets the priority ([`IkPriority::Primary`] for planted feet).
    #[must_use]
    pub const fn with_priority(mut self, priority: IkPriority) -> Self {
        self.priority = priority;
        self
    }

    /// Sets the pole entity: the end bone's parent (elbow, knee) bends towards it.
    #[must_use]
    pub const fn with_pole(mut self, pole: Entity) -> Self {
        self.pole = Some(pole);
        self
    }

    /// Makes the chain a look-at: `axis` of the end bone (its own frame) points at the target.
    #[must_use]
    pub const fn with_look_at(mut self, axis: Vec3) -> Self {
        self.aim = Some(axis);
        self
    }

    /// Whether the chain needs the full-body solver even when it is alone on its skeleton.
    pub(crate) fn needs_body_solver(&self) -> bool {
        self.pole.is_some() || self.aim.is_some()
    }

    /// Checks what the solver's own validation does not see: the blend weight, the effector
    /// offset and the look-at axis.
    pub(crate) fn check(&self) -> Result<(), IkProblem> {
        if self.weight.is_nan() {
            return Err(IkProblem::InvalidSettings("weight is NaN"));
        }
        if !self.effector_offset.is_finite() {
            return Err(IkProblem::InvalidSettings("effector_offset is not finite"));
        }
        if self.aim.is_some_and(|axis| crate::solver::body::unit_direction(axis) == Vec3A::ZERO) {
            return Err(IkProblem::InvalidSettings("the look-at axis is zero or not finite"));
        }
        // Checked here, on the chain that has them: a full-body set is solved with its first
        // chain's settings, and would otherwise report them on every chain of the set (or,
        // from a later chain, never).
        match self.settings().validate() {
            Err(crate::solver::SolveError::InvalidSettings(what)) => Err(IkProblem::InvalidSettings(what)),
            Err(_) => Err(IkProblem::InvalidSettings("chain settings")),
            Ok(()) => Ok(()),
        }
    }

    /// The solver settings this chain asks for.
    #[must_use]
    pub fn settings(&self) -> crate::solver::SolveSettings {
        let mut s = crate::solver::SolveSettings::default()
            .with_method(self.solver)
            .with_step(self.step)
            .with_max_iterations(self.max_iterations)
            .with_restarts(self.restarts)
            .with_rest_weight(self.rest_weight)
            .with_settle_iterations(self.settle_iterations)
            .with_limits(self.use_limits)
            .with_recorded_errors(self.record_errors);
        if let Some(e) = self.epsilon {
            s = s.with_epsilon(crate::solver::Tolerance::Absolute(e));
        }
        s
    }
}

/// What the last solve of a chain did. Written by the plugin every frame the chain is solved,
/// in [`IkSystems::Writeback`](crate::plugin::IkSystems::Writeback) (`PostUpdate`): a system in
/// `Update` reads last frame's outcome, one ordered `.after(IkSystems::Writeback)` this frame's.
/// It is written only when it changes, so `Changed<IkStatus>` finds the chains whose outcome
/// changed. Until the chain's first solve (a chain just spawned, or one made by an
/// [`IkChainByName`] whose character is still loading) it is the [`Default`]: not reached, an
/// infinite error, no `stop` and no `problem`.
///
/// The plugin's output, read by the game: `#[non_exhaustive]`, so that what it reports can grow
/// without breaking code that reads it (it is made with `Default`, not a struct literal).
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[non_exhaustive]
pub struct IkStatus {
    /// Whether the effector is within epsilon of the target in the pose applied (for a look-at
    /// chain, the aim within its angle tolerance: see [`IkChain::aim`]): with a
    /// [`weight`](IkChain::weight) below 1, the solve's pose blended with the incoming one (so
    /// a chain fading in reports `false` until its weight brings the effector there).
    pub reached: bool,
    /// Distance from effector to target in the pose applied (after blending), world units;
    /// infinite with a [`problem`](Self::problem), and before the first solve (nothing was
    /// solved or measured).
    pub error: f32,
    /// Iterations this frame: 0 where the chain was not solved because the solve would
    /// repeat last frame's exactly (see [`IkChain::restarts`]), or at its target.
    pub iterations: u32,
    /// Restarts this frame's solve took (see [`IkChain::restarts`]): a chain its limits keep
    /// from its target spends its iterations on them. For a chain solved as part of a full-body
    /// problem, that problem's.
    pub restarts: u32,
    /// Why this frame's solve stopped: [`Reached`](IkStopReason::Reached) (a chain already
    /// there stops at once), [`OutOfReach`](IkStopReason::OutOfReach) (the target is beyond the
    /// chain's reach and the end as near it as any pose can come), [`Stalled`](IkStopReason::Stalled)
    /// (limits or a local minimum) or [`MaxIterations`](IkStopReason::MaxIterations). It is the
    /// solve's: with a [`weight`](IkChain::weight) below 1 the pose applied is blended, so
    /// [`reached`](Self::reached) can be false with `Reached` here. For a chain solved as part of
    /// a full-body problem, `Reached` when its own goal is within tolerance, else why that
    /// problem stopped. `None` when nothing was solved: with a [`problem`](Self::problem), or
    /// at weight 0 (the chain is only measured).
    pub stop: Option<IkStopReason>,
    /// Why the chain could not be solved, if it could not. The pose is then left as it was.
    pub problem: Option<IkProblem>,
    /// The error before each iteration and after the last, when [`IkChain::record_errors`].
    /// For a chain solved with others as one full-body problem: this chain's own error at each
    /// iteration of that problem (`iterations` counts the problem's iterations). The history
    /// ends at the pose the solve returned (when the solver keeps an earlier, better pose, its
    /// last value is that pose's error); it is the solve's, so with a
    /// [`weight`](IkChain::weight) below 1, where `error` is measured on the blended pose, the
    /// two differ.
    pub errors: Vec<f32>,
    /// Whether the chain was solved (or, with a [`problem`](Self::problem) that the full-body
    /// solve found, was to be solved) as part of a full-body problem this frame: with other
    /// chains sharing a movable bone, or alone for an orientation, look-at, pole, pin or root
    /// motion. False with a problem found before the chain got to a solver (a missing or NaN
    /// target, a bad bone read). Such a problem always
    /// damps and takes the settings of its first chain (its `lambda` when that chain's
    /// [`solver`](IkChain::solver) is damped least squares, else the default); the other
    /// chains' solver settings do not apply.
    pub full_body: bool,
    /// With [`full_body`](Self::full_body): the chain whose settings that problem was solved
    /// with, the first of its set (the lowest [`IkChain::order`], then the first spawned; this chain
    /// itself, or another whose `step`, `epsilon`, iterations, restarts, rest-pose pull, limits
    /// and damping this chain's own do not override). `None` otherwise, and for a chain at
    /// weight 0 (only measured). A chain whose own settings differ from that chain's is warned
    /// about once while they do. The tuning panel offers to tune that chain instead. Not saved
    /// with a scene (an entity of the world it was written in): the next solve writes it.
    #[reflect(ignore)]
    pub settings_from: Option<Entity>,
    /// Whether this frame's outcome is that of the last solve run (last frame's, or earlier),
    /// not run again: the chain (or its
    /// full-body set) was built exactly as then, from the pose that solve left as it was, for
    /// the same targets and settings, so the solve would repeat (see [`IkChain::restarts`]).
    /// Its `iterations` and `restarts` are then 0, its `stop` that solve's.
    pub repeated: bool,
}

impl Default for IkStatus {
    /// The status of a chain not solved yet: not reached, an infinite error (nothing was
    /// measured), no iteration, no `stop` and no `problem`.
    fn default() -> Self {
        Self {
            reached: false,
            error: f32::INFINITY,
            iterations: 0,
            restarts: 0,
            stop: None,
            problem: None,
            errors: Vec::new(),
            full_body: false,
            settings_from: None,
            repeated: false,
        }
    }
}

/// The role of an entity in a chain, for [`IkProblem::MissingEntity`]. `#[non_exhaustive]`,
/// like [`IkProblem`]: a new role does not break a `match` on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Reflect)]
#[non_exhaustive]
pub enum ChainRole {
    /// [`IkChain::start`].
    Start,
    /// [`IkChain::end`].
    End,
    /// [`IkChain::target`].
    Target,
    /// [`IkChain::pole`].
    Pole,
    /// [`IkChainByName::character`].
    Character,
    /// An [`IkPin`]'s own entity (for [`IkPinStatus::problem`]).
    Pin,
}

/// Why a chain could not be solved this frame.
#[derive(Clone, Copy, Debug, PartialEq, Reflect)]
#[non_exhaustive]
pub enum IkProblem {
    /// The start, end, target or pole entity (or a by-name chain's character, or an [`IkPin`]'s
    /// own entity) does not exist or has no `Transform`, or is still [`Entity::PLACEHOLDER`] (a
    /// chain made by `Default`).
    MissingEntity {
        /// The entity.
        entity: Entity,
        /// Its role in the chain.
        role: ChainRole,
    },
    /// The target's world position is NaN or infinite, or (with an orientation goal,
    /// [`IkTarget::rotation_weight`] above 0) its world rotation is not defined: a NaN, or a
    /// zero scale on the target or an entity above it.
    NonFiniteTarget,
    /// Start and end are in different hierarchies, or in different characters: an
    /// [`IkRoot`] (or [`IkRootMotion`]) lies between them, as on hips below the chain's start.
    Disconnected,
    /// Start and end are the same bone.
    StartIsEnd,
    /// The hierarchy is cyclic or deeper than the solver walks.
    HierarchyTooDeep,
    /// No bone on the path has a free angle that can move the end.
    NoMovableJoint,
    /// A movable bone coincides with the effector (zero-length bones).
    ZeroLengthBone {
        /// The bone.
        bone: Entity,
    },
    /// A bone has `min > max`, NaN limits, or `min = +∞` or `max = −∞` on a free angle.
    InvalidLimits {
        /// The bone.
        bone: Entity,
    },
    /// A bone has a zero, negative or NaN stiffness on a free angle.
    InvalidStiffness {
        /// The bone.
        bone: Entity,
    },
    /// A bone's [`rest`](Bone::rest) or [`frame`](Bone::frame), or its (or a rigid joint's)
    /// `Transform`'s rotation, is a zero or non-finite quaternion, so not a rotation. (Other
    /// quaternions are used normalised.)
    InvalidRotation {
        /// The bone.
        bone: Entity,
    },
    /// A joint's `Transform` has a NaN or infinite value, or a zero scale where a frame must
    /// be inverted.
    NonFiniteTransform {
        /// The joint.
        entity: Entity,
    },
    /// The target hangs from a bone that the chain itself moves (the end bone, or a bone below
    /// a movable bone of the path; for a pinned chain anything but the start's own subtree; on
    /// a skeleton with [`IkRootMotion`] or an [`IkPin`], any bone but those below a pin, since
    /// the whole skeleton moves), so it would move away with every step that chases it.
    /// Parent the target elsewhere.
    TargetMovesWithChain,
    /// The chain's pole hangs from a bone that the chain itself moves (as for
    /// [`TargetMovesWithChain`](Self::TargetMovesWithChain), but a pole may hang from a
    /// skeleton that root motion or a pin moves as a whole), so it would turn with the bend it
    /// asks for. Parent it to the body above the chain's start, or elsewhere.
    PoleMovesWithChain,
    /// The chain's settings are out of range (a NaN blend weight, a non-finite effector offset,
    /// a zero or non-finite look-at axis) or the solver's settings made from them are.
    ///
    /// The text says which. Reflection leaves it out (a `&'static str` cannot be read back
    /// from a saved scene): a loaded one is empty until the next frame's solve writes it again.
    InvalidSettings(#[reflect(ignore)] &'static str),
    /// An [`IkChainByName`] names a bone that the character does not have (the warning names it).
    UnknownBoneName {
        /// Which of the two names.
        role: ChainRole,
    },
    /// The glTF scene of an [`IkChainByName`]'s character failed to load (a missing or
    /// malformed file; the warning gives the loader's error), so its bones never appear.
    SceneFailedToLoad,
}

impl fmt::Display for IkProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::MissingEntity { entity, role } => {
                let role = match role {
                    ChainRole::Start => "start",
                    ChainRole::End => "end",
                    ChainRole::Target => "target",
                    ChainRole::Pole => "pole",
                    ChainRole::Character => "character",
                    ChainRole::Pin => "pin",
                };
                if *entity == Entity::PLACEHOLDER {
                    write!(f, "the chain's {role} entity is not set (it is Entity::PLACEHOLDER)")
                } else {
                    write!(f, "the {role} entity {entity} does not exist or has no Transform")
                }
            }
            Self::NonFiniteTarget => write!(
                f,
                "the target's position is NaN or infinite, or its rotation (asked for by IkTarget::rotation_weight) is undefined: NaN, or a zero scale on it or above it"
            ),
            Self::Disconnected => write!(
                f,
                "start and end bones are in different hierarchies, or an IkRoot (or IkRootMotion) lies between them"
            ),
            Self::StartIsEnd => write!(f, "start and end are the same bone: start at one of its ancestors"),
            Self::HierarchyTooDeep => write!(f, "the hierarchy is cyclic or too deep"),
            Self::NoMovableJoint => {
                write!(f, "no bone between start and end has a free angle: add `Bone` components")
            }
            Self::ZeroLengthBone { bone } => {
                write!(f, "bone {bone} sits on the effector (zero-length bones) and cannot move it")
            }
            Self::InvalidLimits { bone } => {
                write!(f, "bone {bone} has min > max, NaN limits, or limits that leave no finite angle")
            }
            Self::InvalidStiffness { bone } => write!(f, "bone {bone} has a non-positive or NaN stiffness"),
            Self::InvalidRotation { bone } => {
                write!(f, "bone {bone} has a rest, frame or rotation that is a zero or non-finite quaternion")
            }
            Self::NonFiniteTransform { entity } => {
                write!(
                    f,
                    "entity {entity} has a NaN or infinite Transform (or a zero scale that must be inverted)"
                )
            }
            Self::UnknownBoneName { role } => {
                write!(f, "the character has no bone with the {role:?} name of the IkChainByName")
            }
            Self::TargetMovesWithChain => write!(
                f,
                "the target hangs from a bone the chain moves, so it would move with the solve: parent it elsewhere"
            ),
            Self::PoleMovesWithChain => write!(
                f,
                "the pole hangs from a bone the chain moves, so it would turn with the bend: parent it above the chain's start"
            ),
            Self::InvalidSettings(what) => write!(f, "invalid chain settings: {what}"),
            Self::SceneFailedToLoad => write!(f, "the character's glTF scene failed to load"),
        }
    }
}

/// Sent once each time a chain enters a problem state (not every frame it stays in it).
#[derive(Message, Clone, Debug, PartialEq)]
pub struct IkProblemReported {
    /// The chain entity.
    pub chain: Entity,
    /// The problem.
    pub problem: IkProblem,
}

/// A chain given by bone names on a character, for skeletons spawned from files (glTF, ASF)
/// whose entities are not known when the chain is made.
///
/// Put it on any entity; once the character's scene is ready (the glTF scene on the character
/// or on one of its descendants; at once for a hierarchy with no scene still loading) the
/// plugin finds the two bones among the character's
/// descendants by [`Name`] (exactly, or after a `namespace:` prefix, so `"RightHand"` finds
/// `"mixamorig:RightHand"`, or else as the one bone of the same body part and side by
/// [`rig::classify`](crate::rig::classify), so the bundled humanoid's `"RightUpperArm"` finds
/// Mixamo's `mixamorig:RightArm`, VRM's `rightUpperArm` and Blender's `upper_arm.R`: for the
/// parts a humanoid has one of per side, not spine joints, fingers or thumbs) and inserts an
/// [`IkChain`] with [`chain`](Self::chain)'s settings on the same entity. A name that no
/// descendant has (nor, where that applies, one bone of its body part) is reported on [`IkStatus::problem`]
/// ([`IkProblem::UnknownBoneName`]) with one warning that names it, and looked up again
/// whenever a hierarchy changes (bones that come a frame later are found then). A character
/// that does not exist (despawned, or `Disabled`) is reported once as
/// [`IkProblem::MissingEntity`] with [`ChainRole::Character`], and the [`IkChain`] made for it
/// is removed; it is made again once the character exists again. Changing the component
/// resolves it again.
///
/// Edit the settings here, on [`chain`](Self::chain): each lookup makes the [`IkChain`] from it
/// again, so an edit to the made `IkChain` itself (a weight faded) lasts only until the next
/// lookup (this component changed, the character's hierarchy changed while a name was missing,
/// a bone of the chain gone).
#[derive(Component, Clone, Debug, PartialEq, Reflect)]
#[reflect(Component, Debug, PartialEq, Default)]
#[require(IkStatus, ByNameResolved)]
#[component(map_entities)]
pub struct IkChainByName {
    /// The character: the root the names are looked up under.
    pub character: Entity,
    /// Name of the start bone.
    pub start: String,
    /// Name of the end bone.
    pub end: String,
    /// The target entity.
    pub target: Entity,
    /// Settings of the chain to make (its `start`, `end` and `target` are replaced).
    pub chain: IkChain,
}

/// The plugin's bookkeeping for an [`IkChainByName`] (kept out of it, like [`BoneWritten`]):
/// whether the names were looked up (successfully or not) since the last change, the chain's
/// problem when they last were, and the template's `record_errors` the chain was last made
/// with (a recording turned on on the chain itself, by the panel, is kept; one the template
/// turned on goes with it).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct ByNameResolved(pub(crate) bool, pub(crate) Option<IkProblem>, pub(crate) bool);

/// The entities a chain names, mapped when it is copied (a cloned prefab, a scene): its start,
/// end, target and pole. An [`Entity::PLACEHOLDER`] (a chain not filled in yet) stays one: a
/// mapper would make up an entity for it, which the copy would then name.
impl MapEntities for IkChain {
    fn map_entities<E: EntityMapper>(&mut self, mapper: &mut E) {
        for entity in [&mut self.start, &mut self.end, &mut self.target].into_iter().chain(self.pole.as_mut())
        {
            map_unless_placeholder(entity, mapper);
        }
    }
}

/// As [`IkChain`'s](IkChain::map_entities): the character, the target and the template chain's
/// entities.
impl MapEntities for IkChainByName {
    fn map_entities<E: EntityMapper>(&mut self, mapper: &mut E) {
        map_unless_placeholder(&mut self.character, mapper);
        map_unless_placeholder(&mut self.target, mapper);
        self.chain.map_entities(mapper);
    }
}

/// No character and no names, with [`IkChain`]'s default settings: what reflection builds on
/// (see [`IkChain`'s `Default`](IkChain::default)). Until its character is set it is reported as
/// [`IkProblem::MissingEntity`].
impl Default for IkChainByName {
    fn default() -> Self {
        Self::new(Entity::PLACEHOLDER, "", "", Entity::PLACEHOLDER)
    }
}

/// Maps `entity`, unless it is [`Entity::PLACEHOLDER`].
fn map_unless_placeholder<E: EntityMapper>(entity: &mut Entity, mapper: &mut E) {
    if *entity != Entity::PLACEHOLDER {
        *entity = mapper.get_mapped(*entity);
    }
}

impl IkChainByName {
    /// A chain from the bone named `start` to the bone named `end` of `character`, reaching for
    /// `target`, with [`IkChain`]'s default settings.
    #[must_use]
    pub fn new(character: Entity, start: impl Into<String>, end: impl Into<String>, target: Entity) -> Self {
        Self {
            character,
            start: start.into(),
            end: end.into(),
            target,
            chain: IkChain::new(Entity::PLACEHOLDER, Entity::PLACEHOLDER, target),
        }
    }

    /// Sets the chain's settings through [`IkChain`]'s builders.
    #[must_use]
    pub fn with_chain(mut self, configure: impl FnOnce(IkChain) -> IkChain) -> Self {
        self.chain = configure(self.chain);
        self
    }
}
