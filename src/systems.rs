//! The systems: capture rest rotations, gather chains into plain skeletons, solve them (in
//! parallel, one task per batch of skeletons), write the results back.
//!
//! Only [`gather_chains`] and [`write_back`] touch the ECS; [`solve_chains`] runs the pure
//! [`solver`](crate::solver) on owned data.

use bevy::math::Affine3A;
use bevy::platform::collections::HashMap;
use bevy::prelude::*;
use bevy::tasks::{ComputeTaskPool, TaskPool};

use crate::components::{Bone, ChainRole, IkChain, IkProblem, IkProblemReported, IkStatus};
use crate::solver::{
    Joint, MAX_DEPTH, PathError, Skeleton, SkeletonChain, SolveError, SolveReport, SolveSettings, Solver,
};

/// One chain to solve this frame.
#[derive(Debug)]
struct ChainJob {
    entity: Entity,
    start: usize,
    end: usize,
    target: Vec3,
    effector: Vec3,
    weight: f32,
    settings: SolveSettings,
    outcome: Option<Result<SolveReport, IkProblem>>,
}

/// All chains of one skeleton (one hierarchy root), gathered into plain data.
#[derive(Debug)]
struct GroupJob {
    root: Entity,
    skeleton: Skeleton,
    /// Entity of each skeleton joint.
    entities: Vec<Entity>,
    /// Whether each joint has a `Bone` (only those are written back).
    movable: Vec<bool>,
    /// Joints as gathered, to write back only what changed.
    gathered: Vec<Joint>,
    index: HashMap<Entity, usize>,
    chains: Vec<ChainJob>,
}

/// This frame's work, passed from gathering to solving to writing back.
#[derive(Resource, Default)]
pub(crate) struct IkFrame {
    groups: Vec<GroupJob>,
    /// Chains that could not be gathered.
    problems: Vec<(Entity, IkProblem)>,
    /// Solvers reused across frames, one per parallel task.
    solvers: Vec<Solver>,
}

/// Plugin-wide options.
#[derive(Resource, Debug, Clone)]
pub(crate) struct IkConfig {
    pub parallel: bool,
}

/// Captures the rest rotation of bones that have none yet, from their current `Transform`.
pub(crate) fn capture_rest(mut bones: Query<(&mut Bone, &Transform)>) {
    for (mut bone, transform) in &mut bones {
        if bone.rest.is_none() {
            bone.rest = Some(transform.rotation);
        }
    }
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

/// The solver joint for an entity: its `Transform`, and its `Bone` if it has one.
fn joint_of(transform: &Transform, bone: Option<&Bone>) -> Joint {
    let mut joint = Joint::fixed(transform.translation).with_scale(transform.scale);
    match bone {
        Some(bone) => {
            let rest = bone.rest.unwrap_or(transform.rotation);
            let local = rest.inverse() * transform.rotation;
            let angles =
                if Quat::from_euler(bone.euler, bone.angles.x, bone.angles.y, bone.angles.z).dot(local).abs()
                    > 1.0 - 1e-7
                {
                    // Unchanged since the plugin wrote it: keep the exact angles.
                    bone.angles
                } else {
                    euler_near(local, bone.euler, bone.angles)
                };
            joint.rest = rest;
            joint.euler = bone.euler;
            joint.dof = bone.dof;
            joint.min = bone.min;
            joint.max = bone.max;
            joint.stiffness = bone.stiffness;
            joint.angles = angles;
        }
        None => joint.rest = transform.rotation,
    }
    joint
}

type JointQuery<'w, 's> =
    Query<'w, 's, (&'static Transform, Option<&'static ChildOf>, Option<&'static Bone>)>;

/// The ancestor line of `entity`, itself first, root last.
fn ancestor_line(entity: Entity, joints: &JointQuery, role: ChainRole) -> Result<Vec<Entity>, IkProblem> {
    let mut line = vec![entity];
    let mut node = entity;
    loop {
        let Ok((transform, parent, _)) = joints.get(node) else {
            return Err(if node == entity {
                IkProblem::MissingEntity { entity, role }
            } else {
                // A parent without Transform ends the hierarchy the solver can see.
                line.pop();
                return Ok(line);
            });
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
            None => return Ok(line),
        }
    }
}

/// World transform of the entity at the head of `line` (root last), from current `Transform`s.
fn world_of(line: &[Entity], joints: &JointQuery) -> Affine3A {
    line.iter().rev().fold(Affine3A::IDENTITY, |world, &e| {
        joints.get(e).map_or(world, |(t, _, _)| world * t.compute_affine())
    })
}

impl GroupJob {
    fn new(root: Entity) -> Self {
        Self {
            root,
            skeleton: Skeleton::new(Affine3A::IDENTITY),
            entities: Vec::new(),
            movable: Vec::new(),
            gathered: Vec::new(),
            index: HashMap::default(),
            chains: Vec::new(),
        }
    }

    /// Adds the joints of an ancestor line (root last) that are not there yet; returns the
    /// index of the line's head.
    fn add_line(&mut self, line: &[Entity], joints: &JointQuery) -> usize {
        let mut parent = None;
        for &entity in line.iter().rev() {
            let index = match self.index.get(&entity) {
                Some(&i) => i,
                None => {
                    let (transform, _, bone) = joints.get(entity).expect("checked while walking the line");
                    let joint = joint_of(transform, bone);
                    let i = self.skeleton.add(parent, joint).expect("parents are added first");
                    self.entities.push(entity);
                    self.movable.push(bone.is_some());
                    self.gathered.push(joint);
                    self.index.insert(entity, i);
                    i
                }
            };
            parent = Some(index);
        }
        parent.expect("a line has at least one entity")
    }
}

/// Reads every enabled chain and its bones into [`IkFrame`], grouped by skeleton.
pub(crate) fn gather_chains(
    chains: Query<(Entity, &IkChain)>,
    joints: JointQuery,
    mut frame: ResMut<IkFrame>,
) {
    let frame = &mut *frame;
    frame.groups.clear();
    frame.problems.clear();
    let mut group_of: HashMap<Entity, usize> = HashMap::default();
    let mut sorted: Vec<(Entity, &IkChain)> = chains.iter().collect();
    sorted.sort_by_key(|(e, c)| (c.order, *e));
    for (entity, chain) in sorted {
        let gathered = (|| {
            let start_line = ancestor_line(chain.start, &joints, ChainRole::Start)?;
            let end_line = ancestor_line(chain.end, &joints, ChainRole::End)?;
            let target_line = ancestor_line(chain.target, &joints, ChainRole::Target)?;
            if chain.start == chain.end {
                return Err(IkProblem::StartIsEnd);
            }
            let root = *start_line.last().expect("non-empty");
            if end_line.last() != Some(&root) {
                return Err(IkProblem::Disconnected);
            }
            let target = world_of(&target_line, &joints).translation;
            if !target.is_finite() {
                return Err(IkProblem::NonFiniteTarget);
            }
            Ok((root, start_line, end_line, Vec3::from(target)))
        })();
        let (root, start_line, end_line, target) = match gathered {
            Ok(g) => g,
            Err(problem) => {
                frame.problems.push((entity, problem));
                continue;
            }
        };
        let g = *group_of.entry(root).or_insert_with(|| {
            frame.groups.push(GroupJob::new(root));
            frame.groups.len() - 1
        });
        let group = &mut frame.groups[g];
        let start = group.add_line(&start_line, &joints);
        let end = group.add_line(&end_line, &joints);
        group.chains.push(ChainJob {
            entity,
            start,
            end,
            target,
            effector: chain.effector_offset,
            weight: chain.weight,
            settings: chain.settings(),
            outcome: None,
        });
    }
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
        SolveError::ZeroLengthBone { link } => IkProblem::ZeroLengthBone { bone: entity(link) },
        SolveError::InvalidSettings(what) => IkProblem::InvalidSettings(what),
        SolveError::NonFiniteBase => IkProblem::NonFiniteTransform { entity: entities[0] },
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
    /// Solves the group's chains in order on its skeleton.
    fn solve(&mut self, solver: &mut Solver) {
        for job in &mut self.chains {
            let outcome = (|| {
                let mut sc = self.skeleton.chain(job.start, job.end, job.effector).map_err(path_problem)?;
                let weight = job.weight.clamp(0.0, 1.0);
                let incoming: Vec<Joint> =
                    if weight < 1.0 { sc.chain.links.iter().map(|l| l.joint).collect() } else { Vec::new() };
                let report = solver
                    .solve(&mut sc.chain, job.target, &job.settings)
                    .map_err(|e| problem_of(e, &sc, &self.entities))?;
                if weight <= 0.0 {
                    // Weight 0: report, but leave the incoming pose exactly as it is.
                    return Ok(report);
                }
                if weight < 1.0 {
                    // Blend each joint's rotation with the incoming pose, back into angles.
                    for (link, before) in sc.chain.links.iter_mut().zip(&incoming) {
                        if link.joint.dof.is_none() {
                            continue;
                        }
                        let q = before.rotation().slerp(link.joint.rotation(), weight);
                        let blended = before.angles.lerp(link.joint.angles, weight);
                        link.joint.angles =
                            euler_near(link.joint.rest.inverse() * q, link.joint.euler, blended);
                    }
                }
                self.skeleton.apply(&sc);
                Ok(report)
            })();
            job.outcome = Some(outcome);
        }
    }
}

/// Solves every gathered group: in parallel on the compute task pool when there are several.
pub(crate) fn solve_chains(mut frame: ResMut<IkFrame>, config: Res<IkConfig>) {
    let frame = &mut *frame;
    let pool = ComputeTaskPool::get_or_init(TaskPool::default);
    let tasks = if config.parallel { pool.thread_num().max(1) } else { 1 };
    if frame.groups.len() <= 1 || tasks == 1 {
        if frame.solvers.is_empty() {
            frame.solvers.push(Solver::new());
        }
        let solver = &mut frame.solvers[0];
        for group in &mut frame.groups {
            group.solve(solver);
        }
        return;
    }
    // A few batches per thread balance uneven chains without a task per skeleton.
    let batches = (tasks * 4).min(frame.groups.len());
    frame.solvers.resize_with(frame.solvers.len().max(batches), Solver::new);
    let per_batch = frame.groups.len().div_ceil(batches);
    let mut groups = core::mem::take(&mut frame.groups).into_iter();
    let mut work = Vec::with_capacity(batches);
    for solver in frame.solvers.drain(..batches) {
        work.push((groups.by_ref().take(per_batch).collect::<Vec<_>>(), solver));
    }
    let done = pool.scope(|scope| {
        for (mut batch, mut solver) in work {
            scope.spawn(async move {
                for group in &mut batch {
                    group.solve(&mut solver);
                }
                (batch, solver)
            });
        }
    });
    for (batch, solver) in done {
        frame.groups.extend(batch);
        frame.solvers.push(solver);
    }
}

/// Writes changed bone rotations (and a pinned skeleton's root) and every chain's status.
pub(crate) fn write_back(
    mut frame: ResMut<IkFrame>,
    mut transforms: Query<&mut Transform>,
    mut bones: Query<&mut Bone>,
    mut statuses: Query<&mut IkStatus>,
    mut reported: MessageWriter<IkProblemReported>,
) {
    let frame = &mut *frame;
    let mut set_status = |entity: Entity, outcome: Result<SolveReport, IkProblem>| {
        let Ok(mut status) = statuses.get_mut(entity) else { return };
        let new = match outcome {
            Ok(report) => IkStatus {
                reached: report.reached,
                error: report.error,
                iterations: report.iterations,
                problem: None,
                errors: report.errors,
            },
            Err(problem) => {
                if status.problem != Some(problem) {
                    warn!("IK chain {entity}: {problem}");
                    reported.write(IkProblemReported { chain: entity, problem });
                }
                IkStatus {
                    reached: false,
                    iterations: 0,
                    problem: Some(problem),
                    errors: Vec::new(),
                    ..*status
                }
            }
        };
        status.set_if_neq(new);
    };
    for (entity, problem) in frame.problems.drain(..) {
        set_status(entity, Err(problem));
    }
    for group in &mut frame.groups {
        let joints = group.skeleton.joints();
        for (i, joint) in joints.iter().enumerate() {
            if !group.movable[i] || joint.angles == group.gathered[i].angles {
                continue;
            }
            let rotation = joint.rotation();
            if !(rotation.is_finite() && joint.angles.is_finite()) {
                continue;
            }
            if let Ok(mut transform) = transforms.get_mut(group.entities[i]) {
                transform.rotation = rotation;
            }
            if let Ok(mut bone) = bones.get_mut(group.entities[i]) {
                bone.angles = joint.angles;
            }
        }
        // A pinned chain re-placed the skeleton: move its root so the start stays put.
        if group.skeleton.placement != Affine3A::IDENTITY {
            let root = group.skeleton.placement * joints[0].local_transform();
            let new = Transform::from_matrix(Mat4::from(root));
            if let Ok(mut transform) = transforms.get_mut(group.root)
                && transform_is_finite(&new)
            {
                transform.set_if_neq(new);
            }
        }
        for job in &mut group.chains {
            if let Some(outcome) = job.outcome.take() {
                set_status(job.entity, outcome);
            }
        }
    }
}
