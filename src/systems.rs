//! The systems: capture rest rotations, gather chains into plain skeletons, solve them (in
//! parallel, one task per batch of skeletons), write the results back.
//!
//! Only [`gather_chains`] and [`write_back`] touch the ECS; [`solve_chains`] runs the pure
//! [`solver`](crate::solver) on owned data.

#[cfg(feature = "gltf")]
use bevy::asset::LoadState;
use bevy::ecs::entity::{EntityHashMap, EntityHashSet};
use bevy::ecs::entity_disabling::Disabled;
use bevy::ecs::system::SystemParam;
use bevy::math::{Affine3A, Mat3A};
use bevy::prelude::*;
use bevy::tasks::{ComputeTaskPool, TaskPool};
#[cfg(feature = "gltf")]
use bevy::world_serialization::WorldAssetRoot;

use crate::components::{
    Bone, BoneWritten, ByNameResolved, ChainRole, IkChain, IkChainByName, IkPin, IkPinStatus, IkPriority,
    IkProblem, IkProblemReported, IkRoot, IkRootMotion, IkStatus, IkTarget, RootMotionState,
};
use crate::solver::{
    AxisFault, BodyError, BodyProblem, BodySettings, BodySolver, Chain, Goal, Joint, MAX_DEPTH, Method,
    PathError, PoleHint, Priority, Skeleton, SkeletonChain, SolveError, SolveReport, SolveSettings, Solver,
    StopReason, ZERO_LENGTH, find_path_into,
};

/// One chain to solve this frame.
#[derive(Debug)]
struct ChainJob {
    entity: Entity,
    /// `IkChain::order`.
    order: i32,
    start: Entity,
    end: Entity,
    target: Entity,
    effector: Vec3,
    weight: f32,
    settings: SolveSettings,
    priority: IkPriority,
    pole: Option<Entity>,
    aim: Option<Vec3>,
    /// `IkTarget::rotation_weight` of the target (0: position only).
    rotation_weight: f32,
    /// Whether it needs the full-body solver even alone (orientation, look-at, pole).
    needs_body: bool,
    /// The chain read into the group's skeleton.
    gathered: Option<Gathered>,
    outcome: Option<Result<SolveReport, IkProblem>>,
    /// Whether `outcome` comes from the full-body solver.
    full_body: bool,
    /// With `full_body`: the chain whose settings that solve took (its set's first).
    settings_from: Option<Entity>,
    /// Whether `outcome` repeats [`repeat`](Self::repeat)'s (this frame's solve was skipped).
    repeated: bool,
    /// The last solve of this chain alone that left its pose as it was (a fixed point: a
    /// blocked limb standing still, or one at its target): see [`Repeat`].
    repeat: Option<Box<Repeat>>,
    /// The same for the full-body set this chain is the first of: see [`BodyRepeat`].
    body_repeat: Option<Box<BodyRepeat>>,
}

/// A full-body solve that left the skeleton as it was, bit for bit (its angles and placement):
/// the skeleton, problem and settings it was given, and each chain's outcome (by chain index,
/// with its goal's index). As with [`Repeat`], the same input again is not solved.
#[derive(Debug)]
struct BodyRepeat {
    skeleton: Skeleton,
    body: BodyProblem,
    settings: BodySettings,
    goal_of: Vec<usize>,
    /// The blend weight of each joint, and of the root's placement.
    weights: Vec<f32>,
    root_weight: f32,
    outcomes: Vec<(usize, SolveReport)>,
}

/// A solve of a chain alone that left the pose it started from as it was, bit for bit: the
/// chain as built, its target and settings, and the report. The solver is deterministic, so
/// the same chain built again (its bones still hold that pose, nothing above them moved), for
/// the same target and settings, would give the same pose and report again: it is not solved,
/// and reports that outcome with no iteration. A limb its limits keep from its target in a
/// scene that stands still then stops spending its restarts (up to `max_iterations`) every
/// frame.
#[derive(Debug)]
struct Repeat {
    chain: Chain,
    target: Vec3,
    settings: SolveSettings,
    report: SolveReport,
}

/// The outcome of a solve that is repeated (see [`Repeat`]): its report with no iteration or
/// restart this frame, and an error history (with `record_errors`) of its one error.
fn repeated_report(report: &SolveReport, record_errors: bool) -> SolveReport {
    let mut report = report.clone();
    report.iterations = 0;
    report.restarts = 0;
    report.errors.clear();
    if record_errors {
        report.errors.push(report.error);
    }
    report
}

/// Whether `a` and `b` are the same bit for bit (`-0.0` is not `0.0`).
fn same_bits(a: Vec3, b: Vec3) -> bool {
    a.to_array().map(f32::to_bits) == b.to_array().map(f32::to_bits)
}

/// A chain read into its group's skeleton.
#[derive(Clone, Copy, Debug)]
struct Gathered {
    start: usize,
    end: usize,
    target: Vec3,
    /// World rotation of the target (used with a rotation weight).
    rotation: Quat,
    /// World position of the pole entity.
    pole: Option<Vec3>,
    /// A pole hanging from the skeleton: the joint, and its world transform when the pole was
    /// read (followed as the target is, see [`GroupJob::follow_target`]).
    pole_attached: Option<(usize, Affine3A)>,
    /// A target hanging from the skeleton: the joint, and its world transform when the target
    /// was read. A chain solved earlier in the frame that moves that joint (a hand holding a
    /// rifle the other hand reaches for) moves the target with it: see
    /// [`GroupJob::follow_target`].
    attached: Option<(usize, Affine3A)>,
    /// Whether the target is at or below a pin (which keeps its world pose, and the target's).
    held: bool,
}

/// A joint read on an ancestor walk, before it is added to the skeleton.
#[derive(Clone, Copy, Debug)]
struct LineJoint {
    joint: Joint,
    /// Whether it has a `Bone`.
    movable: bool,
    /// Whether its `Bone` must be refreshed from its `Transform` (see `GroupJob::stale`).
    stale: bool,
    /// The angles IK last read or wrote (`Bone::angles`, wrapped as the joint's are): last
    /// frame's result where IK wrote the bone and something (an animation) set it since.
    previous: Vec3,
    /// Its `Transform` as read, bit for bit ([`transform_print`]; 0 on a skeleton without holds
    /// from last frame, which compares none).
    print: u64,
}

/// The solvers of one parallel task.
#[derive(Debug, Default)]
pub(crate) struct Solvers {
    chain: Solver,
    body: BodySolver,
    /// The reports of a batch.
    reports: Vec<Result<SolveReport, SolveError>>,
}

/// All chains of one skeleton (one hierarchy root), gathered into plain data. Kept across
/// frames so its buffers are reused.
#[derive(Debug, Default)]
struct GroupJob {
    root: Option<Entity>,
    /// World transform of the root's parent (identity at the top of a hierarchy): the skeleton's
    /// placement before IK moves it.
    base: Affine3A,
    /// The skeleton's placement as read: the base, or where IK last placed a root that is a
    /// bone (see [`BoneWritten::placed`]).
    placement_read: Affine3A,
    /// Each joint's `Transform` as read, bit for bit ([`LineJoint::print`]).
    prints: Vec<u64>,
    /// Why the base could not be read this frame (a NaN above the root), for every chain.
    base_problem: Option<IkProblem>,
    skeleton: Skeleton,
    /// Entity of each skeleton joint.
    entities: Vec<Entity>,
    /// Whether each joint has a `Bone` (only those are written back).
    movable: Vec<bool>,
    /// Each joint's angles as gathered, to write back only what changed.
    gathered: Vec<Vec3>,
    /// Per joint, [`LineJoint::previous`]: a single chain's previous pose (see
    /// [`Chain::previous`](crate::solver::Chain::previous)). Empty while every joint's is its
    /// angles as gathered (no restart would start from it).
    previous: Vec<Vec3>,
    index: EntityHashMap<usize>,
    chains: Vec<ChainJob>,
    /// `(joint index, new rotation)` of every bone the solve changed, computed in the task.
    changed: Vec<(usize, Quat)>,
    /// Whether each joint's `Bone` (angles, or the rotation they were recovered from) differed
    /// from what was read from its `Transform`.
    stale: Vec<bool>,
    /// Bones the solve left alone whose `Bone::angles` are refreshed to what was read.
    refreshed: Vec<usize>,
    /// Pinned bones (`IkPin`) of this skeleton, and their joint indices once read.
    pins: Vec<Entity>,
    pin_joints: Vec<usize>,
    /// Whether this frame's solve (or a repeat of the last one) held the pins: a set with them,
    /// at a weight above 0, that solved.
    pins_used: bool,
    /// Pins that could not be read (a NaN `Transform` on their line), warned about once, and
    /// why.
    failed_pins: Vec<(Entity, IkProblem)>,
    /// The pose each bone pinned last frame was held at, and where the solve left it (see
    /// [`PinAnchor`]); and this frame's, being recorded.
    anchors: Vec<PinAnchor>,
    /// This frame's holds, for the next.
    next_anchors: Vec<PinAnchor>,
    /// The pin goals of the full-body problem being solved (indices into its goals), and the
    /// anchored hold of each (the hold and its base, as last frame's anchor had them).
    pin_goals: Vec<usize>,
    pin_holds: Vec<Option<(Hold, Affine3A)>>,
    /// The anchored hold of the pinned chain last built into `scratch` (the same).
    chain_hold: Option<(Hold, Affine3A)>,
    /// Whether the root has `IkRootMotion`, its home (world transform of the root) and gain.
    floating_root: bool,
    root_home: Option<Transform>,
    root_return: f32,
    /// Per chain: the first chain of the set it is solved with (chains sharing movable joints).
    component: Vec<usize>,
    /// Per joint: the first chain whose path moves it.
    owner: Vec<usize>,
    /// The full-body problem being built, per joint blend weights, per chain goal index.
    body: BodyProblem,
    weights: Vec<f32>,
    goal_of: Vec<usize>,
    was_movable: Vec<bool>,
    /// The next chain to solve, and the chain built into `scratch` awaiting its solve.
    next: usize,
    pending: Option<usize>,
    /// Whether the chain last built into `scratch` repeats its [`ChainJob::repeat`].
    repeats: bool,
    /// Whether the pending chain is in the batch being solved.
    selected: bool,
    /// Scratch buffers.
    line: Vec<Entity>,
    target_line: Vec<Entity>,
    pole_line: Vec<Entity>,
    line_joints: Vec<LineJoint>,
    scratch: SkeletonChain,
    incoming: Vec<Joint>,
    /// World transform of every joint, and the frames along a chain (joint or `usize::MAX`,
    /// whether it is a link's pivot, its length to the effector), for the zero-length check.
    worlds: Vec<Affine3A>,
    origins: Vec<(usize, bool, f32)>,
}

/// A pinned bone's hold (an [`IkPin`]; the start of a chain whose start is not an ancestor of
/// its end, for the full-body solver a pin goal, for the chain solver the chain's base): the
/// world pose it was held at and the pose the solve left it in. A pin holds the pose its bone
/// has when IK runs, which, where nothing else moves the skeleton, is where IK left it last
/// frame. A primary goal is met within its tolerance, not exactly, and re-taking the pin from
/// there every frame let the hold walk away: a hand pinned while the other one followed a
/// moving target slid 13.8 mm and turned 0.66° in 20,000 frames. So where nothing but IK moved
/// the bone since, it is held where it was held before. Nothing else moved it where, exactly,
/// the `Transform` of every entity from it up to the root is as IK's write-back left it (their
/// prints, [`transform_print`], the same bit for bit); and, within rounding (the pose went
/// through the `Transform`s), it is where the solve left it. (A tolerance alone swallowed slow
/// outside motion: a character on a platform 1 km from the origin moving under 1 mm a frame
/// was held still in the world and slid off it.) The skeleton's base (a platform, a level: see
/// [`GroupJob::base`]) may move: the hold goes with it, carried from the base it was taken on
/// (not from last frame's, so rounding does not add up), as long as the base moves rigidly.
#[derive(Clone, Copy, Debug)]
struct PinAnchor {
    /// The pinned bone.
    entity: Entity,
    /// Where it was held, on base `held_on`.
    held: Hold,
    held_on: Affine3A,
    /// Its world pose as the solve left it, on base `left_on`.
    left: Affine3A,
    left_on: Affine3A,
    /// Its joint index in the frame it was recorded, and the print of the `Transform`s of the
    /// line from it up to the root as that frame's write-back left them (`None` until then, or
    /// where the line was not whole).
    joint: usize,
    line: Option<u64>,
}

/// FNV-1a's start and step, over 64-bit words.
const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
fn fnv(hash: u64, word: u64) -> u64 {
    (hash ^ word).wrapping_mul(0x0000_0100_0000_01b3)
}

/// A print of entity `entity` with `transform`, bit for bit: equal prints are the same
/// `Transform` on the same entity (but for a 64-bit hash's chance).
fn transform_print(entity: Entity, transform: &Transform) -> u64 {
    let Transform { translation: t, rotation: r, scale: s } = *transform;
    [t.x, t.y, t.z, r.x, r.y, r.z, r.w, s.x, s.y, s.z]
        .iter()
        .fold(fnv(FNV_OFFSET, entity.to_bits()), |hash, v| fnv(hash, u64::from(v.to_bits())))
}

impl Hold {
    /// The hold carried by the rigid motion `carry` (`None`: where it is).
    fn carried(self, carry: Option<Affine3A>) -> Self {
        let Some(carry) = carry else { return self };
        match self {
            Self::Goal { position, rotation } => Self::Goal {
                position: carry.transform_point3(position),
                rotation: (Quat::from_mat3a(&carry.matrix3) * rotation).normalize(),
            },
            Self::Base(base) => Self::Base(carry * base),
        }
    }
}

/// The motion carrying what is on base `from` to base `to`: `Some(None)` for none (equal bit for
/// bit), `None` where it is not rigid (a base scaled on the way).
#[allow(clippy::option_option, reason = "no motion and no rigid motion are two answers")]
fn base_motion(from: &Affine3A, to: &Affine3A) -> Option<Option<Affine3A>> {
    if from == to {
        return Some(None);
    }
    let carry = *to * from.inverse();
    (carry.is_finite() && is_rigid(carry.matrix3)).then_some(Some(carry))
}

/// Whether `m` is a rotation to rounding (unit, orthogonal axes, not a mirror).
fn is_rigid(m: Mat3A) -> bool {
    let (x, y, z) = (m.x_axis, m.y_axis, m.z_axis);
    let tolerance = 1e-4;
    [x.length_squared(), y.length_squared(), z.length_squared()].iter().all(|&l| (l - 1.0).abs() <= tolerance)
        && x.dot(y).abs() <= tolerance
        && y.dot(z).abs() <= tolerance
        && z.dot(x).abs() <= tolerance
        && m.determinant() > 0.0
}

/// Where a [`PinAnchor`]'s bone was held.
#[derive(Clone, Copy, Debug)]
enum Hold {
    /// A full-body pin goal's world position and rotation.
    Goal {
        /// The goal's world position.
        position: Vec3,
        /// The goal's world rotation.
        rotation: Quat,
    },
    /// A pinned chain's base (the start's world transform) for the chain solver.
    Base(Affine3A),
}

/// Whether two world poses are the same but for the rounding of a trip through `Transform`s:
/// positions within a millionth of their distance from the origin (plus 1 µm), axes within
/// 1e-5 of their length.
fn same_pose(a: &Affine3A, b: &Affine3A) -> bool {
    let (ta, tb) = (a.translation, b.translation);
    let near = ta.distance(tb) <= 1e-6 * (ta.length() + 1.0);
    near && (0..3).all(|c| {
        let (u, v) = (a.matrix3.col(c), b.matrix3.col(c));
        u.distance(v) <= 1e-5 * u.length()
    })
}

/// This frame's work, passed from gathering and solving to writing back.
#[derive(Resource, Default)]
pub(crate) struct IkFrame {
    groups: Vec<GroupJob>,
    /// Groups in use this frame (the rest keep their buffers for later frames).
    used: usize,
    group_of: EntityHashMap<usize>,
    /// Chains that could not be gathered.
    problems: Vec<(Entity, IkProblem)>,
    /// Whether last frame's grouping may be reused when nothing it depends on changed (see
    /// [`GroupingChanges`]): set after a grouping without problems in which every pin found
    /// its skeleton.
    reusable: bool,
    /// The chains and pins that grouping saw (a disabled one is not seen).
    chain_count: usize,
    pin_count: usize,
    /// The entities on the lines from each chain's start and each pin up to its skeleton's
    /// root, as that grouping walked them: a change to the hierarchy elsewhere (an entity
    /// spawned, despawned or parented anywhere else in the world) leaves the grouping as it is.
    seen: EntityHashSet,
    /// Where that grouping put each chain: its group and its place in the group's chains.
    slot_of: EntityHashMap<(usize, usize)>,
    /// Solvers reused across frames, one per parallel task.
    solvers: Vec<Solvers>,
    /// While grouping: the pins that failed and were warned about (see `GroupJob::failed_pins`).
    failed_pins: Vec<(Entity, IkProblem)>,
    /// While grouping: last frame's pin holds of each skeleton, by root (see [`PinAnchor`]), for
    /// whichever slot it gets now.
    holds: EntityHashMap<Vec<PinAnchor>>,
    /// The pins that grouping found no skeleton with chains for (not in use), with the problem
    /// that kept it from finding their skeleton's root, if one did (warned about once while it
    /// lasts).
    unplaced_pins: Vec<(Entity, Option<IkProblem>)>,
    /// Chains solved with others whose own settings differ from the set's first chain's (which
    /// apply), warned about once while it lasts; and the same for this frame, being gathered.
    settings_warned: EntityHashSet,
    settings_differ: EntityHashSet,
}

/// Plugin-wide options.
#[derive(Resource, Debug, Clone)]
pub(crate) struct IkConfig {
    pub parallel: bool,
}

/// Visits `root` and its descendants breadth first until `visit` returns true, each entity once
/// (a cyclic hierarchy, which Bevy does not rule out, ends instead of hanging); whether one did.
pub(crate) fn find_descendant(
    root: Entity,
    children: &Query<&Children>,
    mut visit: impl FnMut(Entity) -> bool,
) -> bool {
    let mut queue = std::collections::VecDeque::from([root]);
    let mut seen = EntityHashSet::default();
    while let Some(e) = queue.pop_front() {
        if !seen.insert(e) {
            continue;
        }
        if visit(e) {
            return true;
        }
        if let Ok(c) = children.get(e) {
            queue.extend(c.iter());
        }
    }
    false
}

/// The first descendant of `root` (breadth first, `root` included) named `name`, or else the
/// first whose name after a `namespace:` prefix is `name`.
pub(crate) fn find_named(
    root: Entity,
    name: &str,
    children: &Query<&Children>,
    names: &Query<&Name>,
) -> Option<Entity> {
    let (mut exact, mut suffix_match) = (None, None);
    find_descendant(root, children, |e| {
        let Ok(n) = names.get(e) else { return false };
        if n.as_str() == name {
            exact = Some(e);
            return true;
        }
        if suffix_match.is_none() && n.as_str().rsplit(':').next() == Some(name) {
            suffix_match = Some(e);
        }
        false
    });
    exact.or(suffix_match)
}

/// A by-name chain's bone: [`find_named`], or else the one descendant of `root` (`root`
/// included) whose name [`classify`](crate::rig::classify)
/// reads as the body part and side that `name` reads as, so that one name finds a bone in any
/// naming convention (`"RightUpperArm"` finds Mixamo's `mixamorig:RightArm`, VRM's
/// `rightUpperArm`, Blender's `upper_arm.R`). Only for the parts a humanoid has one of (on each
/// side): not the spine's joints, fingers or thumbs. The entities with a [`Bone`] are asked
/// first (a socket or a mesh node named like a hand, `hand.R.socket`, has none), then, where
/// none is that part (a skeleton without `Bone`s), every named one. `None` when none is that
/// part, or several are (the CMU skeleton's `rwrist` and `rhand` are both a right hand).
fn find_bone(
    root: Entity,
    name: &str,
    children: &Query<&Children>,
    names: &Query<&Name>,
    bones: &Query<(), With<Bone>>,
) -> Option<Entity> {
    if let Some(found) = find_named(root, name, children, names) {
        return Some(found);
    }
    let matches = same_part(root, name, children, names);
    let with_bone: Vec<Entity> = matches.iter().copied().filter(|&e| bones.contains(e)).collect();
    match (with_bone.as_slice(), matches.as_slice()) {
        ([one], _) | ([], [one]) => Some(*one),
        _ => None,
    }
}

/// The descendants of `root` (`root` included) whose names [`classify`](crate::rig::classify)
/// reads as the body part and side `name` reads as, breadth first; none for a name that is not
/// such a part, or is one a humanoid has several of (see [`find_bone`]).
fn same_part(root: Entity, name: &str, children: &Query<&Children>, names: &Query<&Name>) -> Vec<Entity> {
    use crate::rig::{BodyPart, classify};
    let mut matches = Vec::new();
    let Some(class) = classify(name) else { return matches };
    if matches!(class.part, BodyPart::Spine | BodyPart::Finger | BodyPart::Thumb) {
        return matches;
    }
    find_descendant(root, children, |e| {
        if names.get(e).is_ok_and(|n| classify(n.as_str()) == Some(class)) {
            matches.push(e);
        }
        false
    });
    matches
}

/// Whether the character's bones may not have been spawned yet (a glTF scene still loading).
#[cfg(feature = "gltf")]
type PendingScene = (With<WorldAssetRoot>, Without<crate::gltf::IkRigReady>);
/// Whether the character's bones may not have been spawned yet.
#[cfg(not(feature = "gltf"))]
type PendingScene = (With<IkChainByName>, Without<IkChainByName>);

/// The character itself or the first of its descendants whose scene has not spawned its bones
/// yet (a character entity may hold its glTF scene on a child).
fn pending_scene(
    character: Entity,
    pending: &Query<(), PendingScene>,
    children: &Query<&Children>,
) -> Option<Entity> {
    let mut found = None;
    find_descendant(character, children, |e| {
        found = Some(e);
        pending.contains(e)
    })
    .then_some(found)
    .flatten()
}

/// A by-name chain's status once it has no chain to solve: the problem, and nothing reached
/// (as `write_back` reports a chain's problem; no system writes this status again until the
/// chain is made).
fn enter_problem(status: &mut IkStatus, problem: IkProblem) {
    *status = problem_status(problem, false);
}

/// A chain as a warning names it: its entity, and its [`Name`] when it has one
/// (`IK chain 12v1 ("Right arm"): ...`).
fn label(entity: Entity, names: &Query<&Name>) -> String {
    match names.get(entity) {
        Ok(name) => format!("{entity} ({:?})", name.as_str()),
        Err(_) => entity.to_string(),
    }
}

/// The status of a chain with `problem`: nothing reached, solved or measured.
fn problem_status(problem: IkProblem, full_body: bool) -> IkStatus {
    IkStatus { problem: Some(problem), full_body, ..IkStatus::default() }
}

/// What [`resolve_chains_by_name`] reads of each by-name chain (and the chain made from it).
type NamedChain = (
    Entity,
    Ref<'static, IkChainByName>,
    &'static mut ByNameResolved,
    &'static mut IkStatus,
    Option<&'static IkChain>,
);

/// Turns [`IkChainByName`]s into [`IkChain`]s once their character's bones exist.
#[expect(clippy::too_many_arguments, reason = "a system's queries")]
pub(crate) fn resolve_chains_by_name(
    mut named: Query<NamedChain>,
    pending: Query<(), PendingScene>,
    exists: Query<()>,
    children: Query<&Children>,
    names: Query<&Name>,
    bones: Query<(), With<Bone>>,
    changed_children: Query<(), Changed<Children>>,
    changed_names: Query<(), Changed<Name>>,
    mut enabled: RemovedComponents<Disabled>,
    #[cfg(feature = "gltf")] scenes: Query<&WorldAssetRoot>,
    #[cfg(feature = "gltf")] server: Option<Res<AssetServer>>,
    mut reported: MessageWriter<IkProblemReported>,
    mut commands: Commands,
) {
    // A name not found is looked up again whenever a hierarchy or a name changes or an entity
    // is enabled again (bones spawned a frame later, a scene without the `gltf` feature's
    // tracking, a bone named later): checked once per frame, and only while such a chain waits.
    let reenabled = !enabled.is_empty();
    enabled.clear();
    let mut hierarchy_changed = None;
    for (entity, by_name, mut resolved, mut status, current) in &mut named {
        // Looked up again when the hierarchy changes: a name not found yet, a scene that failed
        // to load (a fallback or a hot reload may spawn the bones), and a chain made earlier
        // whose bones are gone (the model was swapped for another with the same names).
        let waiting = matches!(
            status.problem,
            Some(
                IkProblem::UnknownBoneName { .. }
                    | IkProblem::SceneFailedToLoad
                    | IkProblem::MissingEntity { role: ChainRole::Start | ChainRole::End, .. }
            )
        );
        // And at once when the character goes (despawned or disabled: its chain is removed in
        // the same frame, so that is the one problem reported) or comes back (enabled again).
        let character_reported_missing =
            matches!(status.problem, Some(IkProblem::MissingEntity { role: ChainRole::Character, .. }));
        let character_toggled = exists.contains(by_name.character) == character_reported_missing;
        // A problem new since the last lookup is looked at at once: the bones may have gone in
        // the same frame as their replacements came.
        let new_problem = status.problem != resolved.1;
        // Bones of the chain made earlier that are gone (despawned or disabled) are looked up
        // before the chain is solved without them: one problem reported, the lookup's, or a
        // replacement of the same name solved in the same frame.
        let bones_gone = current.is_some_and(|c| !(exists.contains(c.start) && exists.contains(c.end)));
        if resolved.0
            && !by_name.is_changed()
            && !character_toggled
            && !bones_gone
            && !(waiting
                && (new_problem
                    || *hierarchy_changed.get_or_insert_with(|| {
                        reenabled || !changed_children.is_empty() || !changed_names.is_empty()
                    })))
        {
            continue;
        }
        resolved.1 = status.problem;
        if !exists.contains(by_name.character) {
            let problem = IkProblem::MissingEntity { entity: by_name.character, role: ChainRole::Character };
            if status.problem != Some(problem) {
                warn!("IK chain {}: {problem}", label(entity, &names));
                reported.write(IkProblemReported { chain: entity, problem });
                enter_problem(&mut status, problem);
                // A chain made earlier would go on driving (or reporting) bones of the old
                // character: the status says the character is missing until it exists again.
                commands.entity(entity).try_remove::<IkChain>();
            }
            resolved.0 = true;
            continue;
        }
        let start = find_bone(by_name.character, &by_name.start, &children, &names, &bones);
        let end = find_bone(by_name.character, &by_name.end, &children, &names, &bones);
        match (start, end) {
            (Some(start), Some(end)) => {
                // (An error recording turned on for the chain itself, by the panel, stays on; one
                // the template had turned on goes when the template turns it off.)
                let own_recording = current.is_some_and(|c| c.record_errors) && !resolved.2;
                let record_errors = by_name.chain.record_errors || own_recording;
                resolved.2 = by_name.chain.record_errors;
                let chain =
                    IkChain { start, end, target: by_name.target, record_errors, ..by_name.chain.clone() };
                // The same chain again (its template edited back and forth, a lookup after an
                // unrelated hierarchy change) is not inserted again: that would make the
                // grouping again, and clear a problem the chain still has (which would then
                // be reported again).
                if current != Some(&chain) {
                    // (`try_`: the entity may be despawned by commands applied before these.)
                    commands.entity(entity).try_insert(chain);
                }
                // A lookup problem is over; a problem of the chain's own is for the solve to
                // report or clear: it is new with new bones, except a problem of the target or
                // the settings, which the bones do not change (it would be reported again).
                if status.problem.is_some_and(|p| {
                    matches!(
                        p,
                        IkProblem::UnknownBoneName { .. }
                            | IkProblem::SceneFailedToLoad
                            | IkProblem::MissingEntity { role: ChainRole::Character, .. }
                    ) || (current.is_none_or(|c| c.start != start || c.end != end)
                        && !matches!(
                            p,
                            IkProblem::NonFiniteTarget
                                | IkProblem::MissingEntity { role: ChainRole::Target, .. }
                                | IkProblem::InvalidSettings(_)
                        ))
                }) {
                    status.problem = None;
                }
            }
            _ if let Some(scene) = pending_scene(by_name.character, &pending, &children) => {
                // Still loading, unless loading failed: then the bones never come.
                #[cfg(not(feature = "gltf"))]
                let _ = scene;
                #[cfg(feature = "gltf")]
                if let (Ok(root), Some(server)) = (scenes.get(scene), server.as_deref()) {
                    let failed =
                        match server.load_state(&root.0) {
                            LoadState::Failed(error) => Some(error.to_string()),
                            _ => root.0.path().and_then(|p| server.get_path_id(p.without_label())).and_then(
                                |id| match server.load_state(id) {
                                    LoadState::Failed(error) => Some(error.to_string()),
                                    _ => None,
                                },
                            ),
                        };
                    if let Some(error) = failed {
                        let problem = IkProblem::SceneFailedToLoad;
                        if status.problem != Some(problem) {
                            warn!(
                                "IK chain {}: the scene of character {} failed to load: {error}",
                                label(entity, &names),
                                by_name.character
                            );
                            reported.write(IkProblemReported { chain: entity, problem });
                            enter_problem(&mut status, problem);
                            // A chain made for a model the failed one replaced would report
                            // its missing bones instead.
                            commands.entity(entity).try_remove::<IkChain>();
                        }
                        resolved.0 = true;
                    }
                }
                continue;
            }
            (start, _) => {
                let (role, name) = if start.is_none() {
                    (ChainRole::Start, &by_name.start)
                } else {
                    (ChainRole::End, &by_name.end)
                };
                let problem = IkProblem::UnknownBoneName { role };
                if status.problem != Some(problem) {
                    // Where the name is a body part that several bones could be, say which.
                    let candidates: Vec<String> = same_part(by_name.character, name, &children, &names)
                        .iter()
                        .filter_map(|&e| names.get(e).ok().map(|n| format!("{:?}", n.as_str())))
                        .collect();
                    let hint = if candidates.len() > 1 {
                        format!(" (the bones of that body part are {}: name one)", candidates.join(", "))
                    } else {
                        String::new()
                    };
                    warn!(
                        "IK chain {}: character {} has no bone named {name:?}{hint}",
                        label(entity, &names),
                        by_name.character
                    );
                    reported.write(IkProblemReported { chain: entity, problem });
                    enter_problem(&mut status, problem);
                    commands.entity(entity).try_remove::<IkChain>();
                }
            }
        }
        resolved.0 = true;
    }
}

/// What [`capture_rest`] reads and writes.
type RestOf = (&'static mut Bone, &'static mut BoneWritten, &'static Transform);
/// A bone's entity and [`RestOf`].
type RestItem = (Entity, RestOf);
/// The bones that can lack a rest rotation when no entity was enabled again.
type NewOrChanged = Or<(Changed<Bone>, Added<Transform>)>;

/// Gives a bone without a rest rotation its `Transform`'s rotation, if that is one (finite and
/// not zero). Returns whether the bone has a rest now.
fn take_rest(bone: &mut Mut<Bone>, transform: &Transform) -> bool {
    if bone.rest.is_none() {
        let q = transform.rotation;
        if !(q.is_finite() && q.length_squared() > 1e-12) {
            return false;
        }
        bone.rest = Some(q);
    }
    true
}

/// Rest rotations of bones added this frame, taken before animation: the `Transform` the scene
/// or the game gave the bone, not a clip's first pose (an animation playing from the frame the
/// `Bone` is added would otherwise become its rest, and shift its limits). [`capture_rest`]
/// still takes those it could not (a rotation that is not one, or a bone added later in the
/// frame).
pub(crate) fn capture_rest_before_animation(mut bones: Query<(&mut Bone, &Transform), Added<Bone>>) {
    for (mut bone, transform) in &mut bones {
        take_rest(&mut bone, transform);
    }
}

/// Captures the rest rotation of bones that have none yet, from their current `Transform`, and
/// makes the solver read the angles of changed bones afresh from their rotation.
///
/// Only a bone that is new or changed, whose `Transform` is new, or that was disabled can lack
/// one: the plugin's own writes to `Bone::angles` bypass change detection, so the thousands of
/// bones of a crowd are not read every frame (their change ticks are).
///
/// A rotation that is zero or not finite is not a rest: the bone is looked at again every frame
/// (from `waiting`) until its `Transform` holds one, and its chain reports the bad rotation
/// meanwhile.
pub(crate) fn capture_rest(
    mut bones: ParamSet<(Query<RestItem, NewOrChanged>, Query<RestItem>)>,
    mut enabled: RemovedComponents<Disabled>,
    mut waiting: Local<EntityHashSet>,
) {
    // Whether the bone has a rest rotation now.
    let capture = |(mut bone, mut written, transform): (Mut<Bone>, Mut<BoneWritten>, &Transform)| {
        // A bone changed by anyone but the plugin (its rest, frame or Euler order may be new)
        // has its angles recovered from the rotation again, not reused as the plugin wrote them.
        // (Not `placed`: it holds transforms, which the bone's settings do not change.)
        written.bypass_change_detection().rotation = None;
        take_rest(&mut bone, transform)
    };
    let mut seen = |(entity, item): (Entity, (Mut<Bone>, Mut<BoneWritten>, &Transform))| {
        if capture(item) {
            waiting.remove(&entity);
        } else {
            waiting.insert(entity);
        }
    };
    // Bones enabled again (changed while disabled, which no query saw): only those, so an
    // object pool enabling entities every frame does not make every bone be read again.
    if !enabled.is_empty() {
        let mut all = bones.p1();
        for entity in enabled.read() {
            if let Ok(item) = all.get_mut(entity) {
                seen(item);
            }
        }
    }
    bones.p0().iter_mut().for_each(&mut seen);
    if waiting.is_empty() {
        return;
    }
    let mut all = bones.p1();
    waiting.retain(|&entity| match all.get_mut(entity) {
        Ok((_, (bone, ..))) if bone.rest.is_some() => false,
        Ok((_, item)) => !capture(item),
        // Despawned, or no longer a bone.
        Err(_) => false,
    });
}

fn transform_is_finite(t: &Transform) -> bool {
    t.translation.is_finite() && t.rotation.is_finite() && t.scale.is_finite()
}

/// The Euler angles of `local` in `order` closest to `reference`.
///
/// A rotation has two Euler triples (three angles each defined up to 2π); glam's `to_euler`
/// returns the one with the middle angle in ±π/2, which may lie outside a joint's limits when
/// the other lies inside. Choosing the one nearest the previous frame's angles keeps the IK
/// state continuous.
pub(crate) fn euler_near(local: Quat, order: EulerRot, reference: Vec3) -> Vec3 {
    use core::f32::consts::PI;
    let (a, b, c) = local.to_euler(order);
    let principal = Vec3::new(a, b, c);
    // Angles set to NaN from outside (an inspector) have no nearest triple: the principal one.
    let reference = if reference.is_finite() { reference } else { principal };
    let wrap = |v: Vec3| {
        let d = v - reference;
        reference + d - (d / (2.0 * PI)).round() * 2.0 * PI
    };
    let mut best = wrap(principal);
    let mut best_distance = best.distance_squared(reference);
    for alternative in [Vec3::new(a + PI, PI - b, c + PI), Vec3::new(a + PI, -b, c + PI)] {
        let candidate = wrap(alternative);
        let q = Quat::from_euler(order, candidate.x, candidate.y, candidate.z);
        if q.dot(local).abs() > 1.0 - 1e-6 {
            let distance = candidate.distance_squared(reference);
            if distance < best_distance {
                (best, best_distance) = (candidate, distance);
            }
        }
    }
    best
}

/// `angles` with each angle that has no limits on either side brought within ±π (whole turns
/// taken off: the same rotation). Following the previous frame's angles, an unlimited angle
/// would otherwise wind up a turn each time a target circles the joint, and the rest-pose pull
/// would unwind every turn.
fn wrap_unlimited(angles: Vec3, min: Vec3, max: Vec3) -> Vec3 {
    use core::f32::consts::{PI, TAU};
    let unlimited = min.cmpeq(Vec3::NEG_INFINITY) & max.cmpeq(Vec3::INFINITY);
    let wound = unlimited & angles.abs().cmpgt(Vec3::splat(PI));
    if wound.any() { Vec3::select(wound, angles - (angles / TAU).round() * TAU, angles) } else { angles }
}

/// The solver joint for an entity: its `Transform`, and its `Bone` if it has one (on the
/// skeleton's `root`, the bone's own part of a `Transform` IK re-placed).
///
/// A bone's rest rotation, axis frame and rotation, and a rigid joint's rotation, are normalised
/// (the solver and the written rotation then agree); one that is zero or not finite is an error.
fn joint_of(
    entity: Entity,
    transform: &Transform,
    bone: Option<(&Bone, &BoneWritten)>,
    root: bool,
) -> Result<Joint, IkProblem> {
    let transform = match bone {
        Some((_, written)) => bone_transform(transform, written, root),
        None => transform,
    };
    let mut joint = Joint::fixed(transform.translation).with_scale(transform.scale);
    let unit =
        |q: Quat| crate::components::unit_rotation(q).ok_or(IkProblem::InvalidRotation { bone: entity });
    match bone {
        Some((bone, written)) => {
            let rotation = unit(transform.rotation)?;
            joint.rest = unit(bone.rest.unwrap_or(rotation))?;
            joint.frame = unit(bone.frame)?;
            let angles = if written.rotation == Some(transform.rotation) {
                // Unchanged since the plugin wrote it: keep the exact angles.
                bone.angles
            } else {
                euler_near(joint.euler_part(rotation), bone.euler, bone.angles)
            };
            let angles = wrap_unlimited(angles, bone.min, bone.max);
            joint.euler = bone.euler;
            joint.dof = bone.dof;
            joint.min = bone.min;
            joint.max = bone.max;
            joint.stiffness = bone.stiffness;
            joint.angles = angles;
        }
        // A rigid joint's rotation too (the solver wants unit quaternions).
        None => joint.rest = unit(transform.rotation)?,
    }
    Ok(joint)
}

/// On a skeleton's root that IK re-placed and that is unchanged since (see
/// [`BoneWritten::placed`]): the bone's own local transform, and the rest of the `Transform`
/// (where IK placed the skeleton, relative to its base).
pub(crate) fn placed_root<'a>(
    transform: &Transform,
    written: &'a BoneWritten,
) -> Option<(&'a Transform, Affine3A)> {
    let (placed, local) = written.placed.as_ref().filter(|(placed, _)| placed == transform)?;
    let offset = placed.compute_affine() * local.compute_affine().inverse();
    offset.is_finite().then_some((local, offset))
}

/// The root's `Transform` for its own local transform `local` re-placed by `offset` (relative
/// to its parent). A rigid offset, the usual case (a pinned chain, pins and root motion move the
/// skeleton without scaling it), is composed with `local` part by part, so the root keeps its
/// scale bit for bit: decomposing the product would round the scale every time IK re-places
/// the skeleton, and a character pinned by a hand grew by 0.09% in 20,000 frames of a moving
/// target. Any other offset (under a parent scaled unevenly) is decomposed.
fn placed_transform(offset: Affine3A, local: &Transform) -> Transform {
    let m = offset.matrix3;
    if is_rigid(m) {
        Transform {
            translation: Vec3::from(offset.transform_point3a(local.translation.into())),
            rotation: (Quat::from_mat3a(&m) * local.rotation).normalize(),
            scale: local.scale,
        }
    } else {
        Transform::from_matrix(Mat4::from(offset * local.compute_affine()))
    }
}

/// A bone's own local transform: its `Transform`, or on the skeleton's `root` its own part of
/// it (see [`placed_root`]).
fn bone_transform<'a>(transform: &'a Transform, written: &'a BoneWritten, root: bool) -> &'a Transform {
    match placed_root(transform, written) {
        Some((local, _)) if root => local,
        _ => transform,
    }
}

/// A bone and the plugin's bookkeeping for it (which every `Bone` has).
type BoneOf = (&'static Bone, &'static BoneWritten);
type JointQuery<'w, 's> =
    Query<'w, 's, (&'static Transform, Option<&'static ChildOf>, Option<BoneOf>, Has<IkRoot>)>;

/// Writes the ancestor line of `entity` into `line`: itself first, root last.
fn ancestor_line(
    entity: Entity,
    joints: &JointQuery,
    role: ChainRole,
    line: &mut Vec<Entity>,
) -> Result<(), IkProblem> {
    line.clear();
    line.push(entity);
    let mut node = entity;
    loop {
        let Ok((transform, parent, _, _)) = joints.get(node) else {
            if node == entity {
                return Err(IkProblem::MissingEntity { entity, role });
            }
            // A parent without Transform ends the hierarchy the solver can see.
            line.pop();
            return Ok(());
        };
        if !transform_is_finite(transform) {
            return Err(match role {
                ChainRole::Target => IkProblem::NonFiniteTarget,
                _ => IkProblem::NonFiniteTransform { entity: node },
            });
        }
        match parent {
            Some(p) => {
                if line.len() > MAX_DEPTH {
                    return Err(IkProblem::HierarchyTooDeep);
                }
                node = p.parent();
                line.push(node);
            }
            None => return Ok(()),
        }
    }
}

/// The root of `entity`'s skeleton: the nearest ancestor (or itself) with [`IkRoot`], else the
/// top of its hierarchy (the last ancestor with a `Transform`), without allocating.
fn root_of(entity: Entity, joints: &JointQuery, role: ChainRole) -> Result<Entity, IkProblem> {
    let Ok((_, mut parent, _, mut is_root)) = joints.get(entity) else {
        return Err(IkProblem::MissingEntity { entity, role });
    };
    let mut node = entity;
    for _ in 0..=MAX_DEPTH {
        if is_root {
            return Ok(node);
        }
        match parent.map(ChildOf::parent) {
            Some(p) => match joints.get(p) {
                Ok((_, next, _, root)) => {
                    node = p;
                    parent = next;
                    is_root = root;
                }
                Err(_) => return Ok(node),
            },
            None => return Ok(node),
        }
    }
    Err(IkProblem::HierarchyTooDeep)
}

/// The part of an ancestor `line` (root last) within the skeleton of `root`, into `out`: empty
/// when the line does not reach that root.
fn in_skeleton(line: &[Entity], root: Option<Entity>, out: &mut Vec<Entity>) {
    out.clear();
    if let Some(k) = root.and_then(|root| line.iter().position(|&e| e == root)) {
        out.extend_from_slice(&line[..=k]);
    }
}

/// World transform of the entity at the head of `line` (root last), from current `Transform`s.
fn world_of(line: &[Entity], joints: &JointQuery) -> Affine3A {
    line.iter().rev().fold(Affine3A::IDENTITY, |world, &e| {
        joints.get(e).map_or(world, |(t, _, _, _)| world * t.compute_affine())
    })
}

impl GroupJob {
    /// Starts the group of skeleton `root`, with no chains yet.
    fn reset(&mut self, root: Entity) {
        self.root = Some(root);
        self.chains.clear();
        self.pins.clear();
        self.failed_pins.clear();
    }

    /// Drops the holds of the skeleton this slot had (see [`PinAnchor`]).
    fn forget_holds(&mut self) {
        self.anchors.clear();
        self.next_anchors.clear();
    }

    /// The print of the line from joint `i` up to the root, from the prints `print_of` gives
    /// (by joint index; `None` if one is missing): see [`PinAnchor::line`].
    fn line_print(&self, i: usize, mut print_of: impl FnMut(usize) -> Option<u64>) -> Option<u64> {
        let mut line = FNV_OFFSET;
        let mut node = Some(i);
        while let Some(j) = node {
            line = fnv(line, print_of(j)?);
            node = self.skeleton.parent(j);
        }
        Some(line)
    }

    /// Clears what is read and solved each frame, keeping the chains and pins (in the parallel
    /// task, at the start of [`begin`](Self::begin)).
    fn clear_frame(&mut self) {
        self.pins_used = false;
        core::mem::swap(&mut self.anchors, &mut self.next_anchors);
        self.next_anchors.clear();
        self.skeleton.clear(Affine3A::IDENTITY);
        self.entities.clear();
        self.movable.clear();
        self.gathered.clear();
        self.previous.clear();
        self.index.clear();
        self.changed.clear();
        self.stale.clear();
        self.prints.clear();
        self.refreshed.clear();
        for job in &mut self.chains {
            job.gathered = None;
            job.outcome = None;
            job.full_body = false;
            job.settings_from = None;
            job.repeated = false;
        }
    }

    /// Reads the world transform the skeleton hangs from: the root's parent's (a level or a
    /// platform above an [`IkRoot`]), identity at the top of a hierarchy.
    fn read_base(&mut self, joints: &JointQuery) {
        self.base = Affine3A::IDENTITY;
        self.base_problem = None;
        let parent = self.root.and_then(|r| joints.get(r).ok()).and_then(|(_, parent, _, _)| parent);
        if let Some(parent) = parent {
            match ancestor_line(parent.parent(), joints, ChainRole::Start, &mut self.line) {
                Ok(()) => {
                    let base = world_of(&self.line, joints);
                    // A zero scale above the skeleton (on any axis) collapses it: the entity to
                    // blame is the topmost ancestor with one (found on the entities themselves,
                    // not from the product's determinant, which f32 rounding need not leave at
                    // exactly 0), not the skeleton's root; a product that underflows to 0
                    // (scales nested to below about 1e-15), the root's parent.
                    let singular = self
                        .line
                        .iter()
                        .rev()
                        .find(|&&e| joints.get(e).is_ok_and(|(t, ..)| t.scale.cmpeq(Vec3::ZERO).any()));
                    if let Some(&entity) = singular {
                        self.base_problem = Some(IkProblem::NonFiniteTransform { entity });
                    } else if base.is_finite() && base.matrix3.determinant() != 0.0 {
                        self.base = base;
                    } else {
                        self.base_problem = Some(IkProblem::NonFiniteTransform { entity: parent.parent() });
                    }
                }
                // A parent without `Transform` is not part of the hierarchy.
                Err(IkProblem::MissingEntity { .. }) => {}
                Err(problem) => self.base_problem = Some(problem),
            }
        }
        self.skeleton.placement = self.base;
        // A root IK re-placed (and a bone, read as its own part of the transform): the rest of
        // the transform is where IK placed the skeleton.
        if let Some((transform, _, Some((_, written)), _)) = self.root.and_then(|r| joints.get(r).ok())
            && let Some((_, offset)) = placed_root(transform, written)
        {
            self.skeleton.placement = self.base * offset;
        }
        self.placement_read = self.skeleton.placement;
    }

    /// Reads the root's `IkRootMotion` (if any) for this frame.
    fn read_root_motion(&mut self, root_motion: &Query<(&IkRootMotion, &RootMotionState, &Transform)>) {
        self.floating_root = false;
        self.root_home = None;
        if let Some(Ok((motion, state, transform))) = self.root.map(|root| root_motion.get(root)) {
            // Home is where the game put the root: unchanged since IK wrote it, the stored
            // home; otherwise the game moved it, and that is home now.
            let home = match state.home {
                Some(home) if state.written == Some(*transform) => home,
                _ => *transform,
            };
            self.floating_root = true;
            self.root_home = Some(home);
            self.root_return = motion.return_weight;
        }
    }

    /// Walks up from `entity` like [`ancestor_line`], but stops at the first joint already in
    /// the skeleton (returning its index) and reads each new joint on the way into
    /// `self.line_joints` (so [`add_line`](Self::add_line) needs no second lookup).
    fn walk_line(
        &mut self,
        entity: Entity,
        joints: &JointQuery,
        role: ChainRole,
    ) -> Result<Option<usize>, IkProblem> {
        self.line.clear();
        self.line_joints.clear();
        self.line.push(entity);
        let mut node = entity;
        loop {
            if let Some(&known) = self.index.get(&node) {
                return Ok(Some(known));
            }
            let Ok((transform, parent, bone, is_root)) = joints.get(node) else {
                if node == entity {
                    return Err(IkProblem::MissingEntity { entity, role });
                }
                // A parent without Transform ends the hierarchy the solver can see.
                self.line.pop();
                return Ok(None);
            };
            if !transform_is_finite(transform) {
                return Err(IkProblem::NonFiniteTransform { entity: node });
            }
            let root = Some(node) == self.root;
            let joint = joint_of(node, transform, bone, root)?;
            // Angles recovered from the rotation (not the ones IK wrote): store them and the
            // rotation once, so later frames skip the Euler recovery.
            let stale = bone.is_some_and(|(b, w)| {
                b.angles != joint.angles || w.rotation != Some(bone_transform(transform, w, root).rotation)
            });
            // Unchanged since IK wrote it, the joint's angles are those. (Not finite only where
            // the game set them so: then the start pose.)
            let previous = match bone {
                Some((b, _)) if stale => Some(wrap_unlimited(b.angles, b.min, b.max))
                    .filter(|a| a.is_finite())
                    .unwrap_or(joint.angles),
                _ => joint.angles,
            };
            // Only a skeleton with holds from last frame compares prints (see `PinAnchor`).
            let print = if self.anchors.is_empty() { 0 } else { transform_print(node, transform) };
            self.line_joints.push(LineJoint { joint, movable: bone.is_some(), stale, previous, print });
            // An `IkRoot` is the top of its skeleton: what is above it is the skeleton's base.
            match parent.filter(|_| !is_root) {
                Some(p) => {
                    if self.line.len() > MAX_DEPTH {
                        return Err(IkProblem::HierarchyTooDeep);
                    }
                    node = p.parent();
                    self.line.push(node);
                }
                None => return Ok(None),
            }
        }
    }

    /// Adds the joints read by the last [`walk_line`](Self::walk_line) below `known` (the
    /// joint it stopped at, `None` at the root); returns the index of the line's head.
    fn add_line(&mut self, known: Option<usize>) -> usize {
        let mut parent = known;
        for (k, read) in self.line_joints.iter().enumerate().rev() {
            let i = self.skeleton.add(parent, read.joint).expect("parents are added first");
            let entity = self.line[k];
            self.entities.push(entity);
            self.movable.push(read.movable);
            self.stale.push(read.stale);
            self.prints.push(read.print);
            self.gathered.push(read.joint.angles);
            // Kept only once some joint's differs from its angles as gathered (under animation):
            // then one per joint.
            if !self.previous.is_empty() || read.previous != read.joint.angles {
                if self.previous.is_empty() {
                    self.previous.extend_from_slice(&self.gathered[..i]);
                }
                self.previous.push(read.previous);
            }
            self.index.insert(entity, i);
            parent = Some(i);
        }
        parent.expect("a line has at least one entity")
    }

    /// Where an entity whose ancestor line within the skeleton is `line` (a target, a pole)
    /// hangs from the skeleton: the deepest of its ancestors that was read, with that joint's
    /// world transform now, and whether it is at or below a pin (which holds it where it is).
    /// `None` when the chain from `start` to `end` would carry it with every step.
    fn hanging(
        &self,
        line: &[Entity],
        start: usize,
        end: usize,
    ) -> Option<(Option<(usize, Affine3A)>, bool)> {
        let attached = line.iter().find_map(|e| self.index.get(e).copied());
        let held = line.iter().any(|e| self.pins.contains(e));
        if !held && attached.is_some_and(|k| self.skeleton.moves_with_chain(start, end, k)) {
            return None;
        }
        Some((attached.map(|k| (k, self.skeleton.world_transform(k))), held))
    }

    /// Reads the joints of one chain into the skeleton, with its target (and pole).
    fn gather(&mut self, job: &ChainJob, joints: &JointQuery) -> Result<Gathered, IkProblem> {
        ancestor_line(job.target, joints, ChainRole::Target, &mut self.line)?;
        let target_world = world_of(&self.line, joints);
        in_skeleton(&self.line, self.root, &mut self.target_line);
        let target = Vec3::from(target_world.translation);
        if !target.is_finite() {
            return Err(IkProblem::NonFiniteTarget);
        }
        let rotation = if job.rotation_weight > 0.0 {
            let (_, rotation, _) = target_world.to_scale_rotation_translation();
            if !rotation.is_finite() {
                return Err(IkProblem::NonFiniteTarget);
            }
            rotation.normalize()
        } else {
            Quat::IDENTITY
        };
        self.pole_line.clear();
        let pole = match job.pole {
            Some(pole) => {
                ancestor_line(pole, joints, ChainRole::Pole, &mut self.line)?;
                let at = Vec3::from(world_of(&self.line, joints).translation);
                if !at.is_finite() {
                    return Err(IkProblem::NonFiniteTransform { entity: pole });
                }
                in_skeleton(&self.line, self.root, &mut self.pole_line);
                Some(at)
            }
            None => None,
        };
        // Lines stop at joints already read for an earlier chain of this skeleton.
        let known = self.walk_line(job.end, joints, ChainRole::End)?;
        let top = *self.line.last().expect("a line has at least one entity");
        if known.is_none() && Some(top) != self.root {
            return Err(IkProblem::Disconnected);
        }
        let end = self.add_line(known);
        let known = self.walk_line(job.start, joints, ChainRole::Start)?;
        let start = self.add_line(known);
        let Some((attached, held)) = self.hanging(&self.target_line, start, end) else {
            return Err(IkProblem::TargetMovesWithChain);
        };
        // A pole that the chain's own bones carry turns with the bend it asks for: the limb
        // twists after it as far as its limits go (an upper arm's pole: the arm turned to its
        // limit, the elbow 66° from the pole, reported as reached). (One carried only by the
        // whole skeleton's move, with root motion or a pin, keeps its place on the body: it is
        // read again next frame, and the bend follows.)
        let Some((pole_attached, _)) = self.hanging(&self.pole_line, start, end) else {
            return Err(IkProblem::PoleMovesWithChain);
        };
        Ok(Gathered { start, end, target, rotation, pole, pole_attached, attached, held })
    }
}

/// What the grouping of chains into skeletons depends on, beyond the bones' poses: the chains,
/// their targets' `IkTarget`s, the pins and the hierarchy (`ChildOf`, which entities have a
/// `Transform` and which are disabled, on the lines the grouping walked and of the chains and
/// pins).
#[derive(SystemParam)]
pub(crate) struct GroupingChanges<'w, 's> {
    chains: Query<'w, 's, Entity, Changed<IkChain>>,
    targets: Query<'w, 's, (), Changed<IkTarget>>,
    pins: Query<'w, 's, (), Added<IkPin>>,
    roots: Query<'w, 's, (), Added<IkRoot>>,
    parents: Query<'w, 's, Entity, Changed<ChildOf>>,
    disabled: Query<'w, 's, Entity, Added<Disabled>>,
    enabled: RemovedComponents<'w, 's, Disabled>,
    removed_chains: RemovedComponents<'w, 's, IkChain>,
    removed_targets: RemovedComponents<'w, 's, IkTarget>,
    removed_pins: RemovedComponents<'w, 's, IkPin>,
    removed_roots: RemovedComponents<'w, 's, IkRoot>,
    removed_parents: RemovedComponents<'w, 's, ChildOf>,
    removed_transforms: RemovedComponents<'w, 's, Transform>,
}

impl GroupingChanges<'_, '_> {
    /// Whether anything the grouping depends on changed since the last frame, other than the
    /// settings of chains it placed (see [`refresh_chains`]): a change to the hierarchy counts
    /// only on the lines it walked (`seen`). Reads every removal list to the end, so each
    /// removal is seen once.
    fn any(
        &mut self,
        seen: &EntityHashSet,
        chains: &Query<(Entity, &IkChain)>,
        pins: &Query<Entity, With<IkPin>>,
    ) -> bool {
        // (An entity enabled again counts where the grouping walked up to it, and when it is a
        // chain or a pin, which the grouping did not see while it was disabled.)
        let enabled = |e: Entity| seen.contains(&e) || chains.contains(e) || pins.contains(e);
        // `|`, not `||`: every list is read to its end.
        let removed = self.enabled.read().fold(false, |any, e| any | enabled(e))
            | drained(&mut self.removed_chains)
            | drained(&mut self.removed_targets)
            | drained(&mut self.removed_pins)
            | drained(&mut self.removed_roots)
            | self.removed_parents.read().fold(false, |any, e| any | seen.contains(&e))
            | self.removed_transforms.read().fold(false, |any, e| any | seen.contains(&e));
        removed
            || !self.targets.is_empty()
            || !self.pins.is_empty()
            || !self.roots.is_empty()
            || self.parents.iter().any(|e| seen.contains(&e))
            || self.disabled.iter().any(|e| seen.contains(&e))
    }
}

/// Whether anything was removed since the last read; marks it all read.
fn drained<C: Component>(removed: &mut RemovedComponents<C>) -> bool {
    let any = !removed.is_empty();
    removed.clear();
    any
}

/// Updates the jobs of the chains whose `IkChain` changed since last frame's grouping (a weight
/// faded, a setting tuned) in place. Returns `false`, with nothing to rely on, when one needs
/// the grouping made again: a chain it did not place, a new start or order, or a problem.
fn refresh_chains(
    changed: &Query<Entity, Changed<IkChain>>,
    chains: &Query<(Entity, &IkChain)>,
    targets: &Query<&IkTarget>,
    frame: &mut IkFrame,
) -> bool {
    for entity in changed {
        let (Some(&(g, i)), Ok((_, chain))) = (frame.slot_of.get(&entity), chains.get(entity)) else {
            return false;
        };
        let Some(job) = frame.groups.get_mut(g).and_then(|group| group.chains.get_mut(i)) else {
            return false;
        };
        let target = targets.get(chain.target).ok();
        if job.entity != entity
            || job.start != chain.start
            || job.order != chain.order
            || (job.weight <= 0.0) != (chain.weight <= 0.0)
            || chain.start == chain.end
            || check_settings(chain, target).is_err()
        {
            return false;
        }
        *job = ChainJob::new(entity, chain, target);
    }
    true
}

/// The checks the grouping makes of a chain's settings and of its target's `IkTarget`.
fn check_settings(chain: &IkChain, target: Option<&IkTarget>) -> Result<(), IkProblem> {
    chain.check()?;
    target.map_or(Ok(()), IkTarget::check)
}

/// Marks the entities from `entity` up to `root` (its [`root_of`]) as seen by the grouping, and
/// the root's parent (where the walk stopped: an entity above an `IkRoot`, or one without a
/// `Transform` or disabled, which may gain it or be enabled).
fn mark_line(entity: Entity, root: Entity, joints: &JointQuery, seen: &mut EntityHashSet) {
    let mut node = entity;
    for _ in 0..=MAX_DEPTH {
        seen.insert(node);
        if node == root {
            if let Some(parent) = joints.get(root).ok().and_then(|(_, parent, _, _)| parent) {
                seen.insert(parent.parent());
            }
            return;
        }
        match joints.get(node).ok().and_then(|(_, parent, _, _)| parent) {
            Some(parent) => node = parent.parent(),
            None => return,
        }
    }
}

impl ChainJob {
    /// The job of chain `entity`, aiming at a target with `target` (if it has one).
    fn new(entity: Entity, chain: &IkChain, target: Option<&IkTarget>) -> Self {
        // Checked by the caller: finite and not negative.
        let rotation_weight = target.map_or(0.0, |t| t.rotation_weight);
        Self {
            entity,
            order: chain.order,
            start: chain.start,
            end: chain.end,
            target: chain.target,
            effector: chain.effector_offset,
            weight: chain.weight,
            // A chain at weight 0 leaves the incoming pose: it is only measured there.
            settings: if chain.weight <= 0.0 {
                chain.settings().with_max_iterations(0)
            } else {
                chain.settings()
            },
            priority: chain.priority,
            pole: chain.pole,
            aim: chain.aim,
            rotation_weight,
            needs_body: chain.needs_body_solver() || rotation_weight > 0.0,
            gathered: None,
            outcome: None,
            full_body: false,
            settings_from: None,
            repeated: false,
            repeat: None,
            body_repeat: None,
        }
    }
}

/// Whether `root` is still the top of its hierarchy as [`root_of`] finds it: it exists with a
/// `Transform`, and has no parent with one.
fn still_root(root: Option<Entity>, joints: &JointQuery) -> bool {
    match root.map(|root| joints.get(root)) {
        Some(Ok((_, parent, _, is_root))) => {
            is_root || parent.is_none_or(|p| joints.get(p.parent()).is_err())
        }
        _ => false,
    }
}

/// Sorts every chain into its skeleton's group (cheap checks only; the bones are read by
/// [`solve_chains`], in parallel). When nothing the grouping depends on changed since a frame
/// whose grouping had no problems, and the same number of chains and pins is seen (another
/// disabling component than `Disabled` shows there), that grouping is kept and only the root
/// motion is read again.
pub(crate) fn gather_chains(
    chains: Query<(Entity, &IkChain)>,
    targets: Query<&IkTarget>,
    pins: Query<Entity, With<IkPin>>,
    root_motion: Query<(&IkRootMotion, &RootMotionState, &Transform)>,
    joints: JointQuery,
    mut changes: GroupingChanges,
    mut frame: ResMut<IkFrame>,
) {
    let frame = &mut *frame;
    let changed = changes.any(&frame.seen, &chains, &pins);
    let used = frame.used;
    if frame.reusable
        && !changed
        && chains.iter().len() == frame.chain_count
        && pins.iter().len() == frame.pin_count
        && frame.groups[..used].iter().all(|g| still_root(g.root, &joints))
        && refresh_chains(&changes.chains, &chains, &targets, frame)
    {
        for group in &mut frame.groups[..used] {
            group.read_root_motion(&root_motion);
        }
        return;
    }
    // A failing pin was warned about once: that is remembered by pin, whichever slot its
    // skeleton gets now.
    frame.failed_pins.clear();
    frame.holds.clear();
    for group in &mut frame.groups[..used] {
        frame.failed_pins.append(&mut group.failed_pins);
        // (`next_anchors` holds last frame's until this frame's `clear_frame`.)
        if let Some(root) = group.root {
            frame.holds.insert(root, core::mem::take(&mut group.next_anchors));
        }
    }
    frame.used = 0;
    frame.problems.clear();
    frame.group_of.clear();
    frame.chain_count = 0;
    frame.pin_count = 0;
    // Last grouping's, to warn about a pin's problem once while it lasts.
    let unplaced_before = core::mem::take(&mut frame.unplaced_pins);
    frame.seen.clear();
    frame.slot_of.clear();
    let mut pins_placed = true;
    for (entity, chain) in &chains {
        frame.chain_count += 1;
        // The end's hierarchy and the target are checked when the bones are read.
        let grouped = (|| {
            check_settings(chain, targets.get(chain.target).ok())?;
            let root = root_of(chain.start, &joints, ChainRole::Start)?;
            if chain.start == chain.end {
                return Err(IkProblem::StartIsEnd);
            }
            Ok(root)
        })();
        let root = match grouped {
            Ok(root) => root,
            Err(problem) => {
                frame.problems.push((entity, problem));
                continue;
            }
        };
        let g = match frame.group_of.get(&root) {
            Some(&g) => g,
            None => {
                if frame.used == frame.groups.len() {
                    frame.groups.push(GroupJob::default());
                }
                let g = frame.used;
                frame.used += 1;
                let group = &mut frame.groups[g];
                group.reset(root);
                group.anchors.clear();
                group.next_anchors = frame.holds.remove(&root).unwrap_or_default();
                group.read_root_motion(&root_motion);
                frame.group_of.insert(root, g);
                g
            }
        };
        mark_line(chain.start, root, &joints, &mut frame.seen);
        frame.seen.insert(entity);
        frame.groups[g].chains.push(ChainJob::new(entity, chain, targets.get(chain.target).ok()));
    }
    // Pins act on skeletons that have chains. One that finds none (not in the hierarchy yet, or
    // on a skeleton without chains) may find one later without any change the grouping watches
    // (an ancestor gaining a `Transform`): then the grouping is made again every frame.
    for pin in &pins {
        frame.pin_count += 1;
        let root = root_of(pin, &joints, ChainRole::Pin);
        if let Ok(root) = root
            && let Some(&g) = frame.group_of.get(&root)
        {
            mark_line(pin, root, &joints, &mut frame.seen);
            let group = &mut frame.groups[g];
            group.pins.push(pin);
            if let Some(&failed) = frame.failed_pins.iter().find(|(p, _)| *p == pin) {
                group.failed_pins.push(failed);
            }
        } else {
            pins_placed = false;
            // A pin whose skeleton cannot be found (a hierarchy too deep, or a cycle) is a
            // problem; one on a skeleton without chains is only not in use.
            let problem = root.err();
            let known = unplaced_before.contains(&(pin, problem))
                || frame.failed_pins.iter().any(|&(p, known)| p == pin && Some(known) == problem);
            if let Some(problem) = problem
                && !known
            {
                warn!("IK pin {pin} is ignored: {problem}");
            }
            frame.unplaced_pins.push((pin, problem));
        }
    }
    // The documented order within a skeleton: `IkChain::order`, then spawn order (the entity's
    // index: `Entity`'s own order is not, its index being stored inverted); the chains at weight
    // 0, which move nothing, last, so that they are measured on the pose the others leave.
    let key = |job: &ChainJob| {
        (job.weight <= 0.0, job.order, job.entity.index_u32(), job.entity.generation().to_bits())
    };
    for (g, group) in frame.groups[..frame.used].iter_mut().enumerate() {
        if !group.chains.is_sorted_by_key(key) {
            group.chains.sort_by_key(key);
        }
        frame.slot_of.extend(group.chains.iter().enumerate().map(|(i, job)| (job.entity, (g, i))));
    }
    // A slot left unused forgets its skeleton and holds (those of skeletons gone are dropped).
    for group in &mut frame.groups[frame.used..] {
        group.forget_holds();
        group.root = None;
    }
    frame.holds.clear();
    frame.reusable = frame.problems.is_empty() && pins_placed;
}

/// Maps a solver error on a chain built from `sc` to a problem naming the entity.
fn problem_of(error: SolveError, sc: &SkeletonChain, entities: &[Entity]) -> IkProblem {
    let entity = |link: usize| entities[sc.joints[link]];
    match error {
        SolveError::NonFiniteTarget => IkProblem::NonFiniteTarget,
        SolveError::NonFiniteJoint { link } | SolveError::SingularScale { link } => {
            IkProblem::NonFiniteTransform { entity: entity(link) }
        }
        SolveError::InvalidLimits { link, .. } => IkProblem::InvalidLimits { bone: entity(link) },
        SolveError::InvalidStiffness { link, .. } => IkProblem::InvalidStiffness { bone: entity(link) },
        SolveError::NonUnitRotation { link } => IkProblem::InvalidRotation { bone: entity(link) },
        SolveError::ZeroLengthBone { link } => IkProblem::ZeroLengthBone { bone: entity(link) },
        SolveError::InvalidSettings(what) => IkProblem::InvalidSettings(what),
        SolveError::NonFiniteBase => IkProblem::NonFiniteTransform { entity: entities[0] },
        // (The plugin gives only finite previous poses, one per link.)
        SolveError::InvalidPrevious => IkProblem::InvalidSettings("the bones' previous angles"),
        _ => IkProblem::NoMovableJoint,
    }
}

/// Union-find: the representative of `k`, compressing the path.
fn find(parent: &mut [usize], mut k: usize) -> usize {
    while parent[k] != k {
        parent[k] = parent[parent[k]];
        k = parent[k];
    }
    k
}

/// Union-find: joins the sets of `a` and `b`, keeping the smaller index as representative.
fn union(parent: &mut [usize], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        parent[ra.max(rb)] = ra.min(rb);
    }
}

/// The full-body settings matching a chain's settings (its damping if it uses damped least
/// squares; the full-body solve always damps).
fn body_settings(s: &SolveSettings) -> BodySettings {
    let lambda = match s.method {
        Method::DampedLeastSquares { lambda } => lambda,
        _ => BodySettings::DEFAULT_LAMBDA,
    };
    BodySettings {
        lambda,
        step: s.step,
        epsilon: s.epsilon,
        max_iterations: s.max_iterations,
        max_angle_step: s.max_angle_step,
        max_error_step: s.max_error_step,
        rest_weight: s.rest_weight,
        settle_iterations: s.settle_iterations,
        use_limits: s.use_limits,
        stall_iterations: s.stall_iterations,
        restarts: s.restarts,
        record_errors: s.record_errors,
        ..BodySettings::default()
    }
}

/// Maps a full-body solver error to a problem naming the entity.
fn body_problem(error: BodyError, entities: &[Entity]) -> IkProblem {
    let entity = |joint: usize| entities.get(joint).copied().unwrap_or(Entity::PLACEHOLDER);
    match error {
        BodyError::NonFiniteTarget { .. } => IkProblem::NonFiniteTarget,
        BodyError::InvalidGoal { .. } => {
            IkProblem::InvalidSettings("a goal's offset, weight or look-at axis")
        }
        BodyError::TooDeep { .. } => IkProblem::HierarchyTooDeep,
        BodyError::NonFiniteJoint { joint } => IkProblem::NonFiniteTransform { entity: entity(joint) },
        BodyError::NonUnitRotation { joint } => IkProblem::InvalidRotation { bone: entity(joint) },
        BodyError::NonFinitePlacement | BodyError::InvalidRootHome => {
            IkProblem::NonFiniteTransform { entity: entity(0) }
        }
        BodyError::SingularScale { joint } => {
            IkProblem::NonFiniteTransform { entity: entity(joint.unwrap_or(0)) }
        }
        BodyError::InvalidLimits { joint, .. } => IkProblem::InvalidLimits { bone: entity(joint) },
        BodyError::InvalidStiffness { joint, .. } => IkProblem::InvalidStiffness { bone: entity(joint) },
        BodyError::InvalidSettings(what) => IkProblem::InvalidSettings(what),
        _ => IkProblem::NoMovableJoint,
    }
}

fn path_problem(error: PathError) -> IkProblem {
    match error {
        PathError::StartIsEnd => IkProblem::StartIsEnd,
        PathError::Disconnected | PathError::UnknownJoint => IkProblem::Disconnected,
        _ => IkProblem::HierarchyTooDeep,
    }
}

impl GroupJob {
    /// Reads the group's bones and sorts its chains into sets solved together; the solving is
    /// then done by [`advance`](Self::advance), one chain or full-body set at a time.
    fn begin(&mut self, joints: &JointQuery) {
        self.clear_frame();
        self.read_base(joints);
        let mut chains = core::mem::take(&mut self.chains);
        for job in &mut chains {
            if let Some(problem) = self.base_problem {
                job.outcome = Some(Err(problem));
                continue;
            }
            match self.gather(job, joints) {
                Ok(gathered) => job.gathered = Some(gathered),
                Err(problem) => job.outcome = Some(Err(problem)),
            }
        }
        self.pin_joints.clear();
        for k in 0..self.pins.len() {
            let pin = self.pins[k];
            match self.walk_line(pin, joints, ChainRole::Pin) {
                Ok(known) => {
                    let joint = self.add_line(known);
                    // The bones a pin makes movable must be fit to solve: a bad one would fail
                    // every chain of the skeleton (no chain's own), so the pin is left out.
                    if let Some(problem) = self.bad_bone_above(joint) {
                        self.pin_failed(pin, problem);
                        continue;
                    }
                    self.pin_joints.push(joint);
                    self.failed_pins.retain(|&(p, _)| p != pin);
                }
                // The skeleton is solved without it; one warning until it can be read again.
                Err(problem) => self.pin_failed(pin, problem),
            }
        }
        // With root motion or a pin that could be read, the solve moves the whole skeleton (the
        // root floats, or the body pivots about the pin): a target anywhere on it but below a
        // pin moves with the solve that chases it.
        if self.floating_root || !self.pin_joints.is_empty() {
            for job in &mut chains {
                if job.gathered.is_some_and(|g| g.attached.is_some() && !g.held) {
                    job.gathered = None;
                    job.outcome = Some(Err(IkProblem::TargetMovesWithChain));
                }
            }
        }
        // A pin removed while it failed is forgotten: added back and still failing, it is
        // warned about again.
        let pins = &self.pins;
        self.failed_pins.retain(|(p, _)| pins.contains(p));
        self.components(&chains);
        // A pinned chain solved together with others floats the root of their full-body set:
        // a target on the body that the pinned chain moves would run away from its own chain.
        if self.carried_by_pinned(&mut chains) {
            self.components(&chains);
        }
        self.chains = chains;
        self.next = 0;
        self.pending = None;
    }

    /// Solves the chains in chain order, chains that share movable joints (or a skeleton with
    /// pins) as one full-body problem, up to the next chain that is solved alone: that one is
    /// built into `scratch` and left pending (returns `true`) for [`apply_pending`](Self::apply_pending), so
    /// that the pending chains of many skeletons are solved together. Chain order is kept: a
    /// chain is built only once every chain before it has been solved.
    fn advance(&mut self, solver: &mut BodySolver) -> bool {
        let mut chains = core::mem::take(&mut self.chains);
        let mut pending = false;
        while self.next < chains.len() {
            let c = self.next;
            self.next += 1;
            if chains[c].gathered.is_none() || self.component[c] != c {
                continue;
            }
            for (k, job) in chains.iter_mut().enumerate().skip(c) {
                if self.component[k] == c {
                    self.follow_target(job);
                }
            }
            let alone = (c + 1..chains.len()).all(|k| self.component[k] != c);
            if alone
                && !self.floating_root
                && self.pin_joints.is_empty()
                && !chains[c].needs_body
                && !self.shears_when_pinned(&chains[c])
            {
                match self.build_one(&chains[c]) {
                    Ok(()) if self.repeats => {
                        // The solve would repeat the last one (see `Repeat`): its outcome, with
                        // no iteration this frame, and the pose as it is.
                        let repeat = chains[c].repeat.as_ref().expect("repeats");
                        let report = repeated_report(&repeat.report, repeat.settings.record_errors);
                        chains[c].outcome = Some(Ok(report));
                        chains[c].repeated = true;
                        if let Some(g) = chains[c].gathered {
                            self.record_chain_anchor(g.start);
                        }
                    }
                    Ok(()) => {
                        self.pending = Some(c);
                        pending = true;
                        break;
                    }
                    Err(problem) => chains[c].outcome = Some(Err(problem)),
                }
            } else {
                self.solve_body(solver, &mut chains, c);
            }
        }
        self.chains = chains;
        pending
    }

    /// The anchor of pinned bone `entity` (joint `joint`, found at `now`) from last frame, if
    /// nothing but IK moved it since (see [`PinAnchor`]).
    /// Returns the hold carried to this frame's base, and the anchor's.
    fn anchor_of(&self, entity: Entity, joint: usize, now: &Affine3A) -> Option<(Hold, PinAnchor)> {
        let anchor = *self.anchors.iter().find(|a| a.entity == entity)?;
        if anchor.line.is_none() || self.line_print(joint, |i| self.prints.get(i).copied()) != anchor.line {
            return None;
        }
        let left = match base_motion(&anchor.left_on, &self.base)? {
            Some(carry) => carry * anchor.left,
            None => anchor.left,
        };
        let held = anchor.held.carried(base_motion(&anchor.held_on, &self.base)?);
        same_pose(&left, now).then_some((held, anchor))
    }

    /// The pin goals of the problem being built (`pin_goals`: as [`Goal::pin`] makes them, from
    /// the bone's pose as read) whose bone nothing but IK moved since last frame are held where
    /// they were held then (see [`PinAnchor`]).
    fn anchor_pins(&mut self) {
        self.pin_holds.clear();
        for p in 0..self.pin_goals.len() {
            let k = self.pin_goals[p];
            let joint = self.body.goals[k].joint;
            let now = self.skeleton.world_transform(joint);
            let mut kept = None;
            if let Some((Hold::Goal { position, rotation }, anchor)) =
                self.anchor_of(self.entities[joint], joint, &now)
            {
                let goal = &mut self.body.goals[k];
                goal.position = position;
                goal.orientation = Some(rotation);
                kept = Some((anchor.held, anchor.held_on));
            }
            self.pin_holds.push(kept);
        }
    }

    /// After a full-body solve: each pin goal's hold and where the solve left its bone, for the
    /// next frame (see [`PinAnchor`]).
    fn record_anchors(&mut self) {
        for (p, &k) in self.pin_goals.iter().enumerate() {
            let goal = &self.body.goals[k];
            let Some(rotation) = goal.orientation else { continue };
            let entity = self.entities[goal.joint];
            if !self.next_anchors.iter().any(|a| a.entity == entity) {
                let (held, held_on) = self
                    .pin_holds
                    .get(p)
                    .copied()
                    .flatten()
                    .unwrap_or((Hold::Goal { position: goal.position, rotation }, self.base));
                let left = self.skeleton.world_transform(goal.joint);
                let joint = goal.joint;
                self.next_anchors.push(PinAnchor {
                    entity,
                    held,
                    held_on,
                    left,
                    left_on: self.base,
                    joint,
                    line: None,
                });
            }
        }
    }

    /// Whether chain `job` is pinned (its start is not an ancestor of its end) with a bone
    /// scaled unevenly above its start, or under a parent scaled so. The chain solver keeps
    /// the start's whole world matrix and re-places the root from it: where joints turn inside
    /// an uneven scale that matrix cannot be kept by moving a rigid body, and the root would
    /// take the shear (measured: a hand pinned with an elbow scaled (1.2, 1, 0.8) moved by
    /// 3-10 cm and the hips were scaled (0.93, 1.04, 1.08)). The full-body solver moves the
    /// root rigidly and holds the start as a pin goal: such a chain is solved by it.
    fn shears_when_pinned(&mut self, job: &ChainJob) -> bool {
        let Some(g) = job.gathered.as_ref() else { return false };
        let sc = &mut self.scratch;
        if find_path_into(g.start, g.end, |i| self.skeleton.parent(i), &mut sc.path).is_err()
            || !sc.path.is_pinned()
        {
            return false;
        }
        // A joint's scale is read as written; the placement's, composed along the hierarchy
        // above, carries rounding (about 1e-7 per turned parent), so it is given more room.
        let uneven_by = |s: Vec3, tolerance: f32| {
            let a = s.abs();
            (a.y - a.x).abs() > tolerance * a.x || (a.z - a.x).abs() > tolerance * a.x
        };
        let uneven = |s: Vec3| uneven_by(s, 1e-6);
        let m = self.skeleton.placement.matrix3;
        let scales = Vec3::new(m.x_axis.length(), m.y_axis.length(), m.z_axis.length());
        let joints = self.skeleton.joints();
        let mut node = self.skeleton.parent(g.start);
        while let Some(i) = node {
            if uneven(joints[i].scale) {
                return true;
            }
            node = self.skeleton.parent(i);
        }
        uneven_by(scales, 1e-5)
            || m.x_axis.dot(m.y_axis).abs() + m.y_axis.dot(m.z_axis).abs() + m.z_axis.dot(m.x_axis).abs()
                > 1e-5 * scales.x * scales.x
    }

    /// The pending chain and its target.
    fn pending_chain(&mut self) -> (&mut Chain, Vec3) {
        let c = self.pending.expect("a pending chain");
        let target = self.chains[c].gathered.as_ref().expect("pending chains are gathered").target;
        (&mut self.scratch.chain, target)
    }

    /// The settings of the pending chain.
    fn pending_settings(&self) -> Option<SolveSettings> {
        self.pending.map(|c| self.chains[c].settings)
    }

    /// After the pending chain was solved (or failed): blends and applies it, and records its
    /// outcome.
    fn apply_pending(&mut self, result: Result<SolveReport, SolveError>) {
        let Some(c) = self.pending.take() else { return };
        let weight = self.chains[c].weight;
        let target = self.chains[c].gathered.as_ref().expect("pending chains are gathered").target;
        // A solve at full weight that left every angle as it was (the skeleton still holds the
        // pose the chain was built from) is remembered for the next frame.
        let job = &mut self.chains[c];
        let sc = &self.scratch;
        let joints = self.skeleton.joints();
        match &result {
            Ok(report)
                if weight >= 1.0
                    && sc
                        .chain
                        .links
                        .iter()
                        .zip(&sc.joints)
                        .all(|(link, &j)| same_bits(link.joint.angles, joints[j].angles)) =>
            {
                let settings = job.settings;
                match &mut job.repeat {
                    Some(repeat) => {
                        repeat.chain.clone_from(&sc.chain);
                        (repeat.target, repeat.settings) = (target, settings);
                        repeat.report.clone_from(report);
                    }
                    None => {
                        let (chain, report) = (sc.chain.clone(), report.clone());
                        job.repeat = Some(Box::new(Repeat { chain, target, settings, report }));
                    }
                }
            }
            _ => job.repeat = None,
        }
        let outcome = self.apply_one(weight, target, result);
        if outcome.is_ok()
            && let Some(g) = self.chains[c].gathered
        {
            self.record_chain_anchor(g.start);
        }
        self.chains[c].outcome = Some(outcome);
    }

    /// After a pinned chain in `scratch` was solved (or repeated) by the chain solver: its
    /// start's hold (the chain's base) and where the solve left it (see [`PinAnchor`]).
    fn record_chain_anchor(&mut self, start: usize) {
        if !self.scratch.path.is_pinned() {
            return;
        }
        let entity = self.entities[start];
        if !self.next_anchors.iter().any(|a| a.entity == entity) {
            let (held, held_on) = self.chain_hold.unwrap_or((Hold::Base(self.scratch.chain.base), self.base));
            let left = self.skeleton.world_transform(start);
            let anchor =
                PinAnchor { entity, held, held_on, left, left_on: self.base, joint: start, line: None };
            self.next_anchors.push(anchor);
        }
    }

    /// The new rotations of the bones the solve changed, here in the parallel task rather than
    /// in the sequential write-back.
    fn collect_changes(&mut self) {
        for (i, joint) in self.skeleton.joints().iter().enumerate() {
            if self.movable[i] && joint.angles != self.gathered[i] {
                let rotation = joint.rotation();
                if rotation.is_finite() && joint.angles.is_finite() {
                    self.changed.push((i, rotation));
                }
            } else if self.stale[i] && self.gathered[i].is_finite() {
                // Not moved by IK, but turned by something else (an animation, a user): keep
                // `Bone::angles` what the `Transform` says.
                self.refreshed.push(i);
            }
        }
    }

    /// Sorts the chains into sets solved together: chains whose paths share a movable joint,
    /// or where one moves a joint above the other's start (union-find, each set named by its
    /// first chain), or all of them when the skeleton has pins (the floating root moves every
    /// chain).
    fn components(&mut self, chains: &[ChainJob]) {
        let n = chains.len();
        self.component.clear();
        self.component.extend(0..n);
        if self.floating_root || !self.pin_joints.is_empty() {
            let first = chains.iter().position(|c| c.gathered.is_some()).unwrap_or(0);
            self.component.iter_mut().for_each(|c| *c = first);
            return;
        }
        if n < 2 {
            return;
        }
        self.owner.clear();
        self.owner.resize(self.skeleton.len(), usize::MAX);
        // A chain at weight 0 moves nothing: it is measured on its own (see `solve_body`).
        for (k, job) in chains.iter().enumerate() {
            let Some(g) = job.gathered.filter(|_| job.weight > 0.0) else { continue };
            if find_path_into(g.start, g.end, |i| self.skeleton.parent(i), &mut self.scratch.path).is_err() {
                continue;
            }
            for (j, _) in self.scratch.path.links() {
                if !self.movable[j] || self.skeleton.joints()[j].dof.is_none() {
                    continue;
                }
                match self.owner[j] {
                    usize::MAX => self.owner[j] = k,
                    other => union(&mut self.component, other, k),
                }
            }
        }
        // A chain that moves a bone above another chain's start (hips to hand beside thigh to
        // foot) would carry the other's end off its target once that was solved, the other's
        // status still saying it reached: they are solved together.
        // (Not when the other chain, solved first, carries this one's target, the left hand
        // reaching for a rifle the right hand holds: solved after it, this one follows the
        // target; solved together, the target would stay where it was read.)
        for (k, job) in chains.iter().enumerate() {
            let Some(g) = job.gathered.filter(|_| job.weight > 0.0) else { continue };
            let mut at = self.skeleton.parent(g.start);
            for _ in 0..self.skeleton.len() {
                let Some(a) = at else { break };
                let other = self.owner[a];
                if other != usize::MAX && other != k {
                    // (Only when that chain solves first: solved after, it would carry the
                    // target, and this chain's end, away.)
                    let carries = other < k
                        && chains[other]
                            .gathered
                            .zip(g.attached)
                            .is_some_and(|(o, (t, _))| self.skeleton.moves_with_chain(o.start, o.end, t));
                    if !carries {
                        union(&mut self.component, other, k);
                    }
                }
                at = self.skeleton.parent(a);
            }
        }
        for k in 0..n {
            self.component[k] = find(&mut self.component, k);
        }
    }

    /// Records that `pin` cannot be used, with one warning while it stays so (its problem
    /// updated if it changes).
    fn pin_failed(&mut self, pin: Entity, problem: IkProblem) {
        match self.failed_pins.iter_mut().find(|(p, _)| *p == pin) {
            Some((_, known)) => *known = problem,
            None => {
                warn!("IK pin {pin} is ignored: {problem}");
                self.failed_pins.push((pin, problem));
            }
        }
    }

    /// The first bone at or above `joint` whose limits or stiffness the full-body solver would
    /// refuse (`Joint::axis_fault` on a free angle), as the problem to report.
    fn bad_bone_above(&self, joint: usize) -> Option<IkProblem> {
        let mut at = Some(joint);
        for _ in 0..=self.skeleton.len() {
            let i = at?;
            let j = &self.skeleton.joints()[i];
            if self.movable[i] {
                for axis in (0..3).filter(|&a| j.dof.has(a)) {
                    let bone = self.entities[i];
                    match j.axis_fault(axis) {
                        Some(AxisFault::Limits) => return Some(IkProblem::InvalidLimits { bone }),
                        Some(AxisFault::Stiffness) => return Some(IkProblem::InvalidStiffness { bone }),
                        None => {}
                    }
                }
            }
            at = self.skeleton.parent(i);
        }
        None
    }

    /// Marks `TargetMovesWithChain` on every chain whose target hangs from a part of the body
    /// that a pinned chain of the same set moves (solved together, the set's root floats: the
    /// pinned chain moves all but its start's subtree). Returns whether it marked one.
    fn carried_by_pinned(&self, chains: &mut [ChainJob]) -> bool {
        let mut marked = false;
        for k in 0..chains.len() {
            let Some(g) = chains[k].gathered else { continue };
            let Some((t, _)) = g.attached.filter(|_| !g.held) else { continue };
            let carried = chains.iter().enumerate().any(|(p, other)| {
                p != k
                    && self.component[p] == self.component[k]
                    && other.weight > 0.0
                    && other.gathered.is_some_and(|o| {
                        !self.skeleton.is_ancestor_or_self(o.start, o.end)
                            && self.skeleton.moves_with_chain(o.start, o.end, t)
                    })
            });
            if carried {
                chains[k].gathered = None;
                chains[k].outcome = Some(Err(IkProblem::TargetMovesWithChain));
                marked = true;
            }
        }
        marked
    }

    /// Solves the chains of set `c` (and the skeleton's pins) as one full-body problem. The
    /// chains at weight 0 are left out of it (a chain faded out moves neither the bones it
    /// shares with the others nor the root): they are measured on the pose applied.
    fn solve_body(&mut self, solver: &mut BodySolver, chains: &mut [ChainJob], c: usize) {
        self.solve_set(solver, chains, c, false);
        let faded = |k: usize, job: &ChainJob| {
            self.component[k] == c && job.gathered.is_some() && job.outcome.is_none() && job.weight <= 0.0
        };
        if chains.iter().enumerate().skip(c).any(|(k, job)| faded(k, job)) {
            self.solve_set(solver, chains, c, true);
        }
    }

    /// [`solve_body`](Self::solve_body) of the chains of set `c` at a weight above 0, or (with
    /// `faded`) the measure of those at weight 0 on the skeleton's pose: their goals alone, no
    /// iteration, the pose left as it was.
    fn solve_set(&mut self, solver: &mut BodySolver, chains: &mut [ChainJob], c: usize, faded: bool) {
        self.body.clear(&self.skeleton);
        self.pin_goals.clear();
        self.goal_of.clear();
        self.goal_of.resize(chains.len(), usize::MAX);
        self.weights.clear();
        self.weights.resize(self.skeleton.len(), 0.0);
        let mut settings = None;
        // The chain that gives the set its settings.
        let mut first = None;
        let mut root_weight = 0.0f32;
        self.skeleton.world_transforms_into(&mut self.worlds);
        for (k, job) in chains.iter_mut().enumerate().skip(c) {
            let Some(g) = job.gathered.filter(|_| self.component[k] == c) else { continue };
            if (job.weight <= 0.0) != faded {
                continue;
            }
            // As the chain solver checks a position chain alone: a movable bone on the effector.
            if job.aim.is_none()
                && job.rotation_weight <= 0.0
                && let Some(bone) = self.zero_length_bone(&g, job.effector)
            {
                job.full_body = true;
                job.outcome = Some(Err(IkProblem::ZeroLengthBone { bone: self.entities[bone] }));
                continue;
            }
            let weight = job.weight.clamp(0.0, 1.0);
            let goals = self.body.goals.len();
            match self.body.add_chain(&self.skeleton, g.start, g.end) {
                Ok(pinned) => {
                    if pinned {
                        root_weight = root_weight.max(weight);
                    }
                    // The start's pin, unless another chain pinned it already.
                    if self.body.goals.len() > goals {
                        self.pin_goals.push(goals);
                    }
                }
                Err(error) => {
                    job.full_body = true;
                    job.outcome = Some(Err(path_problem(error)));
                    continue;
                }
            }
            if find_path_into(g.start, g.end, |i| self.skeleton.parent(i), &mut self.scratch.path).is_ok() {
                for (j, _) in self.scratch.path.links() {
                    self.weights[j] = self.weights[j].max(weight);
                }
            }
            let goal = match job.aim {
                Some(axis) => Goal::look_at(g.end, axis, g.target),
                None => Goal::position(g.end, g.target).with_offset(job.effector),
            };
            let mut goal = goal.with_priority(job.priority);
            if job.rotation_weight > 0.0 {
                goal = goal.with_orientation(g.rotation, job.rotation_weight);
            }
            self.goal_of[k] = self.body.goals.len();
            self.body.goals.push(goal);
            if let Some(pole) = g.pole.filter(|_| !faded)
                && self.skeleton.parent(g.end).and_then(|m| self.skeleton.parent(m)).is_some()
            {
                self.body.poles.push(PoleHint::new(g.end, pole));
            }
            if settings.is_none() {
                settings = Some(body_settings(&job.settings));
                first = Some(job.entity);
            }
        }
        let Some(settings) = settings else { return };
        // (Chains at weight 0 are only measured: no chain's settings drive them.)
        for k in (c..chains.len()).filter(|&k| self.goal_of[k] != usize::MAX && !faded) {
            chains[k].settings_from = first;
        }
        let mut settings = settings;
        // The first chain gives the settings; every chain that records errors gets its own.
        settings.record_errors =
            (c..chains.len()).any(|k| self.goal_of[k] != usize::MAX && chains[k].settings.record_errors);
        if faded {
            settings.max_iterations = 0;
        }
        // (Also for the chains at weight 0: the skeleton's settings are theirs too.)
        if self.floating_root
            && self.root_home.is_some()
            && !(self.root_return.is_finite() && self.root_return >= 0.0)
        {
            let problem = IkProblem::InvalidSettings("IkRootMotion::return_weight is negative or not finite");
            for k in (c..chains.len()).filter(|&k| self.goal_of[k] != usize::MAX) {
                chains[k].full_body = true;
                chains[k].outcome = Some(Err(problem));
            }
            return;
        }
        if self.floating_root && !faded {
            self.body.floating_root = true;
            root_weight = self.weights.iter().copied().fold(root_weight, f32::max);
            if let (Some(home), Some(root)) = (self.root_home, self.skeleton.joints().first()) {
                // The placement that puts the root at home: base · home · local⁻¹.
                self.body.root_home =
                    Some(self.base * home.compute_affine() * root.local_transform().inverse());
                settings.root_return = self.root_return;
            }
        }
        if !self.pin_joints.is_empty() && !faded {
            // The joints a pin makes movable blend like the strongest chain.
            self.was_movable.clone_from(&self.body.movable);
            for &p in &self.pin_joints {
                // Only an unknown joint fails, and pins were read into the skeleton.
                let goals = self.body.goals.len();
                let _ = self.body.add_pin(&self.skeleton, p);
                if self.body.goals.len() > goals {
                    self.pin_goals.push(goals);
                }
            }
            let strongest = self.weights.iter().copied().fold(root_weight, f32::max);
            root_weight = strongest;
            for ((w, &now), &before) in self.weights.iter_mut().zip(&self.body.movable).zip(&self.was_movable)
            {
                if now && !before {
                    *w = strongest;
                }
            }
        }
        if !faded {
            self.anchor_pins();
        }
        self.incoming.clear();
        self.incoming.extend_from_slice(self.skeleton.joints());
        let placement = self.skeleton.placement;
        let end = chains.len();
        // The solve would repeat the last one, which left the skeleton as it was (see
        // `BodyRepeat`): its outcomes, with no iteration this frame.
        if !faded
            && let Some(repeat) = chains[c].body_repeat.take_if(|r| {
                r.settings == settings
                    && r.goal_of == self.goal_of
                    && r.root_weight.to_bits() == root_weight.to_bits()
                    && r.weights == self.weights
                    && r.body == self.body
                    && r.skeleton == self.skeleton
            })
        {
            for (k, report) in &repeat.outcomes {
                let report = repeated_report(report, chains[*k].settings.record_errors);
                chains[*k].full_body = true;
                chains[*k].repeated = true;
                chains[*k].outcome = Some(Ok(report));
            }
            chains[c].body_repeat = Some(repeat);
            self.pins_used |= !self.pin_joints.is_empty();
            if !faded {
                self.record_anchors();
            }
            return;
        }
        match solver.solve(&mut self.skeleton, &self.body, &settings) {
            Ok(mut report) => {
                self.pins_used |= !faded && !self.pin_joints.is_empty();
                // A blend moves the effectors off the solved pose: the status describes the pose
                // applied, so its goals are measured again there. So are those of a measure
                // with no iteration, whose pose is put back as it was (its start clamped
                // angles outside their limits into them).
                let moved = if faded {
                    self.skeleton.joints_mut().copy_from_slice(&self.incoming);
                    self.skeleton.placement = placement;
                    true
                } else {
                    self.blend(placement, root_weight)
                };
                if moved {
                    report.goals.clear();
                    report.goals.extend_from_slice(solver.measure(&mut self.skeleton, &self.body, &settings));
                }
                if !faded {
                    self.record_anchors();
                }
                for k in (c..end).filter(|&k| self.goal_of[k] != usize::MAX) {
                    let goal = report.goals[self.goal_of[k]];
                    let epsilon = if chains[k].priority == Priority::Primary {
                        report.primary_epsilon
                    } else {
                        report.epsilon
                    };
                    chains[k].full_body = true;
                    chains[k].outcome = Some(Ok(SolveReport {
                        reached: goal.reached,
                        error: goal.error,
                        epsilon,
                        iterations: report.iterations,
                        restarts: report.restarts,
                        stop: if goal.reached {
                            StopReason::Reached
                        } else {
                            report.stop.unwrap_or(StopReason::Stalled)
                        },
                        reach: report.reach,
                        errors: if chains[k].settings.record_errors {
                            report.goal_errors(self.goal_of[k]).collect()
                        } else {
                            Vec::new()
                        },
                    }));
                }
                // Left as it was, bit for bit: remembered for the next frame.
                let bits = |m: Affine3A| m.to_cols_array().map(f32::to_bits);
                let same = bits(self.skeleton.placement) == bits(placement)
                    && self
                        .skeleton
                        .joints()
                        .iter()
                        .zip(&self.incoming)
                        .all(|(a, b)| same_bits(a.angles, b.angles));
                if !faded {
                    chains[c].body_repeat = same.then(|| {
                        let outcomes = (c..end)
                            .filter(|&k| self.goal_of[k] != usize::MAX)
                            .filter_map(|k| Some((k, chains[k].outcome.clone()?.ok()?)))
                            .collect();
                        Box::new(BodyRepeat {
                            skeleton: self.skeleton.clone(),
                            body: self.body.clone(),
                            settings,
                            goal_of: self.goal_of.clone(),
                            weights: self.weights.clone(),
                            root_weight,
                            outcomes,
                        })
                    });
                }
            }
            Err(error) => {
                let problem = body_problem(error, &self.entities);
                // A problem of some chains' own (a bad bone on their path, a bad target) is
                // theirs: the set is solved again without them, and the other chains go on.
                let culprits: Vec<usize> = (c..end)
                    .filter(|&k| self.goal_of[k] != usize::MAX && self.caused(&chains[k], k, error))
                    .collect();
                let solved = (c..end).filter(|&k| self.goal_of[k] != usize::MAX).count();
                let whole = culprits.is_empty() || culprits.len() == solved;
                for k in (c..end).filter(|&k| self.goal_of[k] != usize::MAX) {
                    if whole || culprits.contains(&k) {
                        chains[k].full_body = true;
                        chains[k].outcome = Some(Err(problem));
                        chains[k].gathered = None;
                        // (Left out of the set solved again without it.)
                        if !whole {
                            chains[k].settings_from = None;
                        }
                    }
                }
                if !whole {
                    self.solve_set(solver, chains, c, faded);
                }
            }
        }
    }

    /// The first joint with a free angle on chain `g`'s path (from its start) that sits on the
    /// effector: the length of the chain from it to the effector is at most [`ZERO_LENGTH`] of
    /// the chain's, as the chain solver finds it (its `ZeroLengthBone`; the end's own angles,
    /// which cannot move a point at its origin, are not asked). Needs `worlds`.
    fn zero_length_bone(&mut self, g: &Gathered, effector: Vec3) -> Option<usize> {
        find_path_into(g.start, g.end, |i| self.skeleton.parent(i), &mut self.scratch.path).ok()?;
        let (worlds, joints, path) = (&self.worlds, self.skeleton.joints(), &self.scratch.path);
        // A collapsed (zero-scaled) or broken joint on the path is the problem the solve
        // reports, not the lengths it collapses.
        if path.links().any(|(j, _)| !(joints[j].is_finite() && joints[j].scale.recip().is_finite())) {
            return None;
        }
        // The frames of the chain the solver would build, in order (joint, whether it is a
        // link's pivot): its base (the start's parent, `usize::MAX` for the placement, or the
        // start itself when pinned), each link's, the common ancestor's between the reversed and
        // the forward links.
        self.origins.clear();
        if path.is_pinned() {
            self.origins.extend(path.up.iter().map(|&u| (u, true, 0.0)));
            self.origins.push((path.common_ancestor, false, 0.0));
            self.origins.extend(path.down.iter().map(|&d| (d, true, 0.0)));
        } else {
            self.origins.push((self.skeleton.parent(g.start).unwrap_or(usize::MAX), false, 0.0));
            self.origins.extend(path.links().map(|(j, _)| (j, true, 0.0)));
        }
        // Each frame's length to the effector, summed from the effector: a link between two
        // frames is the child's translation in its parent's world frame (never a difference of
        // world positions, which loses a short bone far from the origin).
        let matrix =
            |parent: Option<usize>| parent.map_or(self.skeleton.placement.matrix3, |p| worlds[p].matrix3);
        let mut below = (worlds[g.end].matrix3 * Vec3A::from(effector)).length();
        for i in (0..self.origins.len()).rev() {
            if let Some(&(b, ..)) = self.origins.get(i + 1) {
                let a = self.origins[i].0;
                let child = if a == usize::MAX || self.skeleton.parent(b) == Some(a) { b } else { a };
                below +=
                    (matrix(self.skeleton.parent(child)) * Vec3A::from(joints[child].translation)).length();
            }
            self.origins[i].2 = below;
        }
        let total = below;
        self.origins.iter().find_map(|&(j, link, below)| {
            let free = link
                && j != g.end
                && self.movable[j]
                && (0..3).any(|axis| joints[j].dof.has(axis) && joints[j].stiffness[axis] < f32::INFINITY);
            (free && !(below > ZERO_LENGTH * total && below > 0.0)).then_some(j)
        })
    }

    /// Whether the full-body `error` is chain `k`'s own (a joint on its path, its goal or its
    /// pole), after [`solve_body`](Self::solve_body) built the problem.
    fn caused(&mut self, job: &ChainJob, k: usize, error: BodyError) -> bool {
        let Some(g) = job.gathered else { return false };
        match error {
            BodyError::InvalidLimits { joint, .. }
            | BodyError::InvalidStiffness { joint, .. }
            | BodyError::NonFiniteJoint { joint }
            | BodyError::NonUnitRotation { joint }
            | BodyError::SingularScale { joint: Some(joint) } => {
                find_path_into(g.start, g.end, |i| self.skeleton.parent(i), &mut self.scratch.path).is_ok()
                    && self.scratch.path.links().any(|(j, _)| j == joint)
            }
            BodyError::NonFiniteTarget { goal } | BodyError::InvalidGoal { goal } => {
                let goals = self.body.goals.len();
                if goal < goals {
                    self.goal_of[k] == goal
                } else {
                    // A pole, counted after the goals: the poles were added in chain order.
                    g.pole.is_some() && self.body.poles.get(goal - goals).is_some_and(|p| p.joint == g.end)
                }
            }
            _ => false,
        }
    }

    /// Blends the solved pose with the incoming one by each joint's chain weight (and the
    /// placement by the root's). Returns whether that changed the pose.
    fn blend(&mut self, placement: Affine3A, root_weight: f32) -> bool {
        let mut changed = root_weight < 1.0 && self.skeleton.placement != placement;
        for (j, joint) in self.skeleton.joints_mut().iter_mut().enumerate() {
            let w = self.weights[j];
            if w >= 1.0 || joint.dof.is_none() {
                continue;
            }
            let before = &self.incoming[j];
            let angles = if w <= 0.0 {
                before.angles
            } else {
                let q = before.rotation().slerp(joint.rotation(), w);
                let blended = before.angles.lerp(joint.angles, w);
                euler_near(joint.euler_part(q), joint.euler, blended)
            };
            changed |= angles != joint.angles;
            joint.angles = angles;
        }
        if root_weight < 1.0 {
            if root_weight <= 0.0 {
                self.skeleton.placement = placement;
            } else {
                let (s0, r0, t0) = placement.to_scale_rotation_translation();
                let (s1, r1, t1) = self.skeleton.placement.to_scale_rotation_translation();
                self.skeleton.placement = Affine3A::from_scale_rotation_translation(
                    s0.lerp(s1, root_weight),
                    r0.slerp(r1, root_weight),
                    t0.lerp(t1, root_weight),
                );
            }
        }
        changed
    }

    /// Moves a target (and a pole) that hangs from the skeleton with the joint it hangs from, if
    /// a chain solved before in this frame moved that joint (chains solve in order, the targets
    /// were read before the first).
    fn follow_target(&self, job: &mut ChainJob) {
        let Some(g) = job.gathered.as_mut() else { return };
        if let (Some(pole), Some((moved, now))) = (g.pole, self.carried(g.pole_attached)) {
            let pole = moved.transform_point3(pole);
            if pole.is_finite() {
                g.pole = Some(pole);
                g.pole_attached = Some(now);
            }
        }
        let Some((moved, now)) = self.carried(g.attached) else { return };
        let (target, rotation) =
            (moved.transform_point3(g.target), Quat::from_mat3a(&moved.matrix3) * g.rotation);
        if target.is_finite() && rotation.is_finite() {
            g.target = target;
            g.rotation = rotation.normalize();
            g.attached = Some(now);
        }
    }

    /// How the joint something hangs from (`attached`: the joint and its world transform when
    /// that was read) has moved since: the motion, and the joint with its world transform now.
    /// `None` when it has not moved.
    fn carried(&self, attached: Option<(usize, Affine3A)>) -> Option<(Affine3A, (usize, Affine3A))> {
        let (k, then) = attached?;
        let now = self.skeleton.world_transform(k);
        (now != then).then(|| (now * then.inverse(), (k, now)))
    }

    /// Builds chain `job` from the skeleton into `scratch` (and keeps the incoming pose for
    /// blending).
    fn build_one(&mut self, job: &ChainJob) -> Result<(), IkProblem> {
        let g = job.gathered.as_ref().expect("only gathered chains are built");
        self.chain_hold = None;
        self.skeleton.chain_into(g.start, g.end, job.effector, &mut self.scratch).map_err(path_problem)?;
        if self.scratch.path.is_pinned() {
            // Held where it was held last frame if nothing but IK moved it since (see
            // `PinAnchor`); the placement keeps that hold already, to rounding.
            let (entity, now) = (self.entities[g.start], self.scratch.chain.base);
            if let Some((Hold::Base(base), anchor)) = self.anchor_of(entity, g.start, &now) {
                self.scratch.chain.base = base;
                self.scratch.placed_base = base;
                self.chain_hold = Some((anchor.held, anchor.held_on));
            }
        }
        let sc = &mut self.scratch;
        // Where the bones were set since IK last wrote them (an animation), its first restart
        // starts from last frame's result.
        sc.chain.previous.clear();
        if job.settings.restarts > 0
            && !self.previous.is_empty()
            && sc.joints.iter().any(|&j| self.previous[j] != self.gathered[j])
        {
            sc.chain.previous.extend(sc.joints.iter().map(|&j| self.previous[j]));
        }
        // (The target bit for bit: a coordinate going from 0.0 to -0.0 is another input.)
        self.repeats = job.repeat.as_ref().is_some_and(|r| {
            same_bits(r.target, g.target) && r.settings == job.settings && r.chain == sc.chain
        });
        self.incoming.clear();
        if job.weight.clamp(0.0, 1.0) < 1.0 {
            self.incoming.extend(sc.chain.links.iter().map(|l| l.joint));
        }
        Ok(())
    }

    /// After the chain in `scratch` was solved: blends it with the incoming pose by the chain's
    /// weight and applies it to the skeleton.
    fn apply_one(
        &mut self,
        weight: f32,
        target: Vec3,
        result: Result<SolveReport, SolveError>,
    ) -> Result<SolveReport, IkProblem> {
        let sc = &mut self.scratch;
        let report = result.map_err(|e| problem_of(e, sc, &self.entities))?;
        let weight = weight.clamp(0.0, 1.0);
        let mut report = report;
        if weight < 1.0 {
            // Blend each joint's rotation with the incoming pose, back into angles (weight 0:
            // the incoming pose exactly).
            for (link, before) in sc.chain.links.iter_mut().zip(&self.incoming) {
                if link.joint.dof.is_none() {
                    continue;
                }
                link.joint.angles = if weight <= 0.0 {
                    before.angles
                } else {
                    let q = before.rotation().slerp(link.joint.rotation(), weight);
                    let blended = before.angles.lerp(link.joint.angles, weight);
                    euler_near(link.joint.euler_part(q), link.joint.euler, blended)
                };
            }
            // The status describes the pose applied: the effector measured again there,
            // relative to the base as the solver measures (f32 keeps its precision far away).
            let origin = core::mem::take(&mut sc.chain.base.translation);
            report.error = sc.chain.effector_position().distance(target - Vec3::from(origin));
            sc.chain.base.translation = origin;
            report.reached = report.error <= report.epsilon;
        }
        if weight > 0.0 {
            self.skeleton.apply_fitted(sc);
        }
        Ok(report)
    }
}

/// Solves a task's groups: each group's chains in chain order, and the chains solved alone of
/// all groups together, one wave at a time (the first such chain of every group, then the
/// second, ...). A wave's chains with equal settings go through [`Solver::solve_batch`], which
/// solves chains of one rig (the same limb of many characters) four at a time.
fn solve_groups(groups: &mut [GroupJob], solvers: &mut Solvers, joints: &JointQuery) {
    // A few dozen skeletons at a time: enough chains per wave to fill the lanes, few enough that
    // their data stays in cache between the waves (all of a thousand skeletons per wave: 15%
    // slower).
    for block in groups.chunks_mut(BLOCK) {
        solve_block(block, solvers, joints);
    }
}

/// Skeletons solved together by [`solve_groups`].
const BLOCK: usize = 32;

fn solve_block(groups: &mut [GroupJob], solvers: &mut Solvers, joints: &JointQuery) {
    for group in groups.iter_mut() {
        group.begin(joints);
    }
    loop {
        let mut pending = 0;
        for group in groups.iter_mut() {
            pending += usize::from(group.advance(&mut solvers.body));
        }
        if pending == 0 {
            break;
        }
        // The pending chains with the first one's settings, then the next settings, ...
        while let Some(first) = groups.iter().position(|g| g.pending.is_some()) {
            let settings = groups[first].pending_settings().expect("pending");
            let mut count = 0;
            for (i, group) in groups.iter_mut().enumerate() {
                // (The first always: settings with a NaN are not equal to themselves.)
                group.selected =
                    group.pending.is_some() && (i == first || group.pending_settings() == Some(settings));
                count += usize::from(group.selected);
            }
            let reports = &mut solvers.reports;
            reports.clear();
            let jobs = groups.iter_mut().filter(|g| g.selected).map(GroupJob::pending_chain);
            solvers.chain.solve_batch(jobs, &settings, reports);
            debug_assert_eq!(reports.len(), count, "one result per pending chain");
            let mut results = reports.drain(..);
            for group in groups.iter_mut().filter(|g| g.selected) {
                group.selected = false;
                // (One result per chain: `solve_batch` and the loop above both give that.)
                let Some(result) = results.next() else { break };
                group.apply_pending(result);
            }
        }
    }
    for group in groups.iter_mut() {
        group.collect_changes();
    }
}

/// Reads and solves every gathered group: in parallel on the compute task pool when there are
/// several (the bone queries are read-only and shared by the tasks).
pub(crate) fn solve_chains(mut frame: ResMut<IkFrame>, joints: JointQuery, config: Res<IkConfig>) {
    let frame = &mut *frame;
    let used = frame.used;
    let pool = ComputeTaskPool::get_or_init(TaskPool::default);
    let tasks = if config.parallel { pool.thread_num().max(1) } else { 1 };
    if used <= 1 || tasks == 1 {
        if frame.solvers.is_empty() {
            frame.solvers.push(Solvers::default());
        }
        solve_groups(&mut frame.groups[..used], &mut frame.solvers[0], &joints);
        return;
    }
    // A few batches per thread balance uneven skeletons without a task per skeleton.
    let batches = (tasks * 4).min(used);
    frame.solvers.resize_with(frame.solvers.len().max(batches), Solvers::default);
    let per_batch = used.div_ceil(batches);
    let joints = &joints;
    pool.scope(|scope| {
        for (batch, solver) in frame.groups[..used].chunks_mut(per_batch).zip(&mut frame.solvers) {
            scope.spawn(async move { solve_groups(batch, solver, joints) });
        }
    });
}

/// Writes changed bone rotations (and a pinned skeleton's root) and every chain's status.
#[expect(clippy::too_many_arguments, reason = "a system's queries")]
pub(crate) fn write_back(
    mut frame: ResMut<IkFrame>,
    mut transforms: Query<(&mut Transform, Option<(&mut Bone, &mut BoneWritten)>)>,
    mut statuses: Query<&mut IkStatus>,
    mut pin_statuses: Query<&mut IkPinStatus>,
    mut root_motion: Query<&mut RootMotionState>,
    mut reported: MessageWriter<IkProblemReported>,
    names: Query<&Name>,
    mut removed_pins: RemovedComponents<IkPin>,
) {
    let frame = &mut *frame;
    // A pin removed holds nothing (its status stays with the entity).
    for pin in removed_pins.read() {
        if let Ok(mut status) = pin_statuses.get_mut(pin) {
            status.set_if_neq(IkPinStatus::default());
        }
    }
    let mut set_status = |entity: Entity,
                          outcome: Result<SolveReport, IkProblem>,
                          settings_from: Option<Entity>,
                          full_body: bool,
                          solved: bool,
                          repeated: bool| {
        let Ok(mut status) = statuses.get_mut(entity) else { return };
        let new = match outcome {
            Ok(report) => IkStatus {
                reached: report.reached,
                error: report.error,
                iterations: report.iterations,
                restarts: report.restarts,
                stop: solved.then_some(report.stop),
                problem: None,
                errors: report.errors,
                full_body,
                settings_from,
                repeated,
            },
            Err(problem) => {
                if status.problem != Some(problem) {
                    warn!("IK chain {}: {problem}", label(entity, &names));
                    reported.write(IkProblemReported { chain: entity, problem });
                }
                IkStatus { settings_from, ..problem_status(problem, full_body) }
            }
        };
        status.set_if_neq(new);
    };
    for (entity, problem) in frame.problems.drain(..) {
        set_status(entity, Err(problem), None, false, false, false);
    }
    for &(pin, problem) in &frame.unplaced_pins {
        if let Ok(mut status) = pin_statuses.get_mut(pin) {
            status.set_if_neq(IkPinStatus { in_use: false, problem });
        }
    }
    for group in &mut frame.groups[..frame.used] {
        for &pin in &group.pins {
            if let Ok(mut status) = pin_statuses.get_mut(pin) {
                let problem = group.failed_pins.iter().find(|(p, _)| *p == pin).map(|&(_, problem)| problem);
                status.set_if_neq(IkPinStatus { in_use: group.pins_used && problem.is_none(), problem });
            }
        }
        let joints = group.skeleton.joints();
        for &(i, rotation) in &group.changed {
            let joint = &joints[i];
            if let Ok((mut transform, bone)) = transforms.get_mut(group.entities[i]) {
                transform.rotation = rotation;
                if let Some((mut bone, mut written)) = bone {
                    // The plugin's bookkeeping: not a change other systems need to see.
                    bone.bypass_change_detection().angles = joint.angles;
                    // (A root's placement, if any, is recorded again when the root is written.)
                    let written = written.bypass_change_detection();
                    written.rotation = Some(rotation);
                    written.placed = None;
                }
            }
        }
        for &i in &group.refreshed {
            if let Ok((transform, Some((mut bone, mut written)))) = transforms.get_mut(group.entities[i]) {
                bone.bypass_change_detection().angles = group.gathered[i];
                let rotation = bone_transform(&transform, &written, i == 0).rotation;
                written.bypass_change_detection().rotation = Some(rotation);
            }
        }
        // A pinned chain, a pin or root motion re-placed the skeleton: move its root (again
        // when the root is a bone whose own rotation was just written, which its transform
        // also holds the placement in).
        let placement = group.skeleton.placement;
        let root_changed = group.changed.first().is_some_and(|&(i, _)| i == 0);
        if (placement != group.placement_read || (root_changed && placement != group.base))
            && !joints.is_empty()
        {
            let joint = &joints[0];
            let local =
                Transform { translation: joint.translation, rotation: joint.rotation(), scale: joint.scale };
            let new = placed_transform(group.base.inverse() * placement, &local);
            if let Some(Ok((mut transform, bone))) = group.root.map(|r| transforms.get_mut(r))
                && transform_is_finite(&new)
            {
                transform.set_if_neq(new);
                // A root that is a bone: which part of the transform is its own.
                if let Some((mut bone, mut written)) = bone {
                    bone.bypass_change_detection().angles = joint.angles;
                    let written = written.bypass_change_detection();
                    written.rotation = Some(local.rotation);
                    written.placed = Some((new, local));
                }
            }
        }
        if let (Some(root), Some(home)) = (group.root, group.root_home)
            && let Ok(mut motion) = root_motion.get_mut(root)
            && let Ok((transform, _)) = transforms.get(root)
        {
            let written = Some(*transform);
            if motion.home != Some(home) || motion.written != written {
                // The plugin's bookkeeping, like `BoneWritten`: not a change to announce.
                let motion = motion.bypass_change_detection();
                motion.home = Some(home);
                motion.written = written;
            }
        }
        // How this write-back leaves each hold's line: found so next frame, nothing else moved
        // the bone (see `PinAnchor`).
        for k in 0..group.next_anchors.len() {
            let print_of = |i: usize| {
                let entity = *group.entities.get(i)?;
                transforms.get(entity).ok().map(|(transform, _)| transform_print(entity, transform))
            };
            group.next_anchors[k].line = group.line_print(group.next_anchors[k].joint, print_of);
        }
        for job in &mut group.chains {
            if let Some(outcome) = job.outcome.take() {
                // (A chain at weight 0 is measured, not solved.)
                let settings_from = job.settings_from.filter(|_| job.full_body);
                set_status(job.entity, outcome, settings_from, job.full_body, job.weight > 0.0, job.repeated);
            }
        }
        // A chain whose own settings are not those its set is solved with (the first chain's):
        // one warning while that lasts.
        for job in &group.chains {
            let Some(first) = job.settings_from.filter(|&f| job.full_body && f != job.entity) else {
                continue;
            };
            let Some(first_job) = group.chains.iter().find(|j| j.entity == first) else { continue };
            // What the set is solved with, as the full-body solve takes it (the method only for
            // its damping; error recording is each chain's own, also in a set).
            let (mut own, theirs) = (body_settings(&job.settings), body_settings(&first_job.settings));
            own.record_errors = theirs.record_errors;
            if own == theirs {
                continue;
            }
            frame.settings_differ.insert(job.entity);
            if !frame.settings_warned.contains(&job.entity) {
                warn!(
                    "IK chain {} is solved together with chain {} as one full-body problem, with that chain's \
                     settings: its own (step, epsilon, iterations, restarts, rest-pose pull, limits, damping) \
                     differ and are not used (see IkStatus::settings_from)",
                    label(job.entity, &names),
                    label(first, &names)
                );
            }
        }
    }
    core::mem::swap(&mut frame.settings_warned, &mut frame.settings_differ);
    frame.settings_differ.clear();
}
