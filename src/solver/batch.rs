//! Many solves of one rig at a time: [`Solver::solve_batch`].
//!
//! A single solve of a short chain waits on its dependency chain (angles → sines → frames →
//! effector → Jacobian → 3×3 solve → angles) much of the time. Four solves of chains with the same joints (the same rig, posed anywhere in
//! the world) run here in the four lanes of SIMD registers, in lock step: the forward pass, the
//! Jacobian, the limit test, the accumulation of `J·W·Jᵀ` and the update work on all four at
//! once, while each lane keeps its own [`Control`] (trust region, stall detection, restarts,
//! stopping) and its own 3×3 solve. A lane that finishes takes the next chain at once.
//!
//! Every lane does exactly the arithmetic of [`Solver::solve`], in the same order, from its own
//! chain's base (its first pass checks the effector and the first free pivot as `solve` does):
//! only the reach (a length) is taken from the batch's first chain, so a chain whose reach comes
//! out the same gets bit for bit the angles and report that `Solver::solve` gives it.

use glam::{Affine3A, BVec4A, Mat3A, Mat4, Vec3, Vec3A, Vec4};

use super::chain::{Chain, same_joints, similarity_scale, start_angles};
use super::linalg::Sym3;
use super::solve::{
    Control, Decision, Floor, FreeDof, LIMIT_TOLERANCE, Method, Poses, SolveError, SolveReport,
    SolveSettings, Solver, damped_solve, error_length, f32_damping, null_space_solve, previous_pose,
    random_pose, sym_columns, valid_previous,
};

/// Solves in flight at once (the lanes of a 128-bit register).
pub(crate) const LANES: usize = 4;

/// Fewer chains than this in a batch are solved one by one.
const BATCH_MIN: usize = 3;

/// Sets lane `i` of `v` to `x` by rewriting the whole register: a vector load that follows a
/// one-lane store is not forwarded from it and waits for the store to reach the cache (measured:
/// writing the lanes of a new chain one float at a time made `solve_batch` 10% slower).
#[inline]
fn put(v: &mut Vec4, i: usize, x: f32) {
    *v = Vec4::select(LANE[i], Vec4::splat(x), *v);
}

/// The error of each lane, `‖e‖` as [`error_length`] computes it for one solve (the same
/// arithmetic: bit for bit the single solve's error).
#[inline]
fn lane_errors(e: V3x4) -> [f32; LANES] {
    let d = e.dot(e).sqrt();
    if d.is_finite() {
        return d.to_array();
    }
    core::array::from_fn(|i| error_length(e.lane(i)))
}

/// The mask of each single lane.
const LANE: [BVec4A; LANES] = [
    BVec4A::new(true, false, false, false),
    BVec4A::new(false, true, false, false),
    BVec4A::new(false, false, true, false),
    BVec4A::new(false, false, false, true),
];

/// Three coordinates of four lanes.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct V3x4 {
    pub x: Vec4,
    pub y: Vec4,
    pub z: Vec4,
}

impl V3x4 {
    pub const ZERO: Self = Self { x: Vec4::ZERO, y: Vec4::ZERO, z: Vec4::ZERO };

    /// The same vector in every lane.
    #[inline]
    pub fn splat(v: Vec3A) -> Self {
        Self { x: Vec4::splat(v.x), y: Vec4::splat(v.y), z: Vec4::splat(v.z) }
    }

    /// Four vectors, one per lane (a 4×4 transpose).
    #[inline]
    pub fn from_lanes([a, b, c, d]: [Vec3A; LANES]) -> Self {
        let m = Mat4::from_cols(a.extend(0.0), b.extend(0.0), c.extend(0.0), d.extend(0.0)).transpose();
        Self { x: m.x_axis, y: m.y_axis, z: m.z_axis }
    }

    /// The four lanes as vectors (a 4×4 transpose).
    #[inline]
    pub fn to_lanes(self) -> [Vec3A; LANES] {
        let m = Mat4::from_cols(self.x, self.y, self.z, Vec4::ZERO).transpose();
        [m.x_axis, m.y_axis, m.z_axis, m.w_axis].map(Vec3A::from_vec4)
    }

    /// Lane `i` as a vector.
    #[inline]
    pub fn lane(&self, i: usize) -> Vec3A {
        Vec3A::new(self.x.as_ref()[i], self.y.as_ref()[i], self.z.as_ref()[i])
    }

    /// Sets lane `i` (with whole-register writes: see [`put`]).
    #[inline]
    pub fn set_lane(&mut self, i: usize, v: Vec3A) {
        put(&mut self.x, i, v.x);
        put(&mut self.y, i, v.y);
        put(&mut self.z, i, v.z);
    }

    #[inline]
    pub fn add(self, o: Self) -> Self {
        Self { x: self.x + o.x, y: self.y + o.y, z: self.z + o.z }
    }

    #[inline]
    pub fn sub(self, o: Self) -> Self {
        Self { x: self.x - o.x, y: self.y - o.y, z: self.z - o.z }
    }

    #[inline]
    pub fn scale(self, s: Vec4) -> Self {
        Self { x: self.x * s, y: self.y * s, z: self.z * s }
    }

    /// Component-wise product.
    #[inline]
    pub fn mul(self, o: Self) -> Self {
        Self { x: self.x * o.x, y: self.y * o.y, z: self.z * o.z }
    }

    /// `(y, z, x)`.
    #[inline]
    pub fn yzx(self) -> Self {
        Self { x: self.y, y: self.z, z: self.x }
    }

    /// The cross product, with glam's operation order (`a.y·b.z − b.y·a.z`, ...).
    #[inline]
    pub fn cross(self, b: Self) -> Self {
        Self {
            x: self.y * b.z - b.y * self.z,
            y: self.z * b.x - b.z * self.x,
            z: self.x * b.y - b.x * self.y,
        }
    }

    /// The dot product, with glam's operation order (`(x + y) + z`).
    #[inline]
    pub fn dot(self, b: Self) -> Vec4 {
        self.x * b.x + self.y * b.y + self.z * b.z
    }
}

/// A 3×3 matrix (by columns) per lane.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct M3x4 {
    pub cols: [V3x4; 3],
}

impl M3x4 {
    /// The same matrix in every lane.
    #[inline]
    pub fn splat(m: Mat3A) -> Self {
        Self { cols: [V3x4::splat(m.x_axis), V3x4::splat(m.y_axis), V3x4::splat(m.z_axis)] }
    }

    /// `self · v` for a vector shared by the lanes, with glam's order (`(x·vx + y·vy) + z·vz`).
    #[inline]
    pub fn mul_vec(&self, v: Vec3A) -> V3x4 {
        let [a, b, c] = self.cols;
        a.scale(Vec4::splat(v.x)).add(b.scale(Vec4::splat(v.y))).add(c.scale(Vec4::splat(v.z)))
    }

    /// `self · m` for a matrix shared by the lanes.
    #[inline]
    pub fn mul_mat(&self, m: Mat3A) -> Self {
        Self { cols: [self.mul_vec(m.x_axis), self.mul_vec(m.y_axis), self.mul_vec(m.z_axis)] }
    }

    /// Every entry times `s`.
    #[inline]
    pub fn scale(&self, s: f32) -> Self {
        let s = Vec4::splat(s);
        Self { cols: self.cols.map(|c| c.scale(s)) }
    }

    /// Right-multiplies by the rotation of `angle` about coordinate axis `axis` (sine `s`,
    /// cosine `c` per lane): only the two other columns change.
    #[inline]
    pub fn rotate_columns(&mut self, axis: u8, s: Vec4, c: Vec4) {
        // One arm per axis, so that the columns are fixed fields (no indexing through memory).
        let turn = |u: &mut V3x4, v: &mut V3x4| {
            (*u, *v) = (u.scale(c).add(v.scale(s)), v.scale(c).sub(u.scale(s)));
        };
        let [x, y, z] = &mut self.cols;
        match axis {
            0 => turn(y, z),
            1 => turn(z, x),
            _ => turn(x, y),
        }
    }
}

/// The forward kinematics of four lanes: what [`Kinematics`](super::chain::Kinematics) keeps
/// for one chain, one lane per solve.
#[derive(Clone, Debug, Default)]
pub(crate) struct LaneKinematics {
    /// The unknown angles, one entry per unknown.
    pub theta: Vec<Vec4>,
    /// Sines and cosines, indexed like the kinematics' tables (constants splatted).
    pub sin: Vec<Vec4>,
    pub cos: Vec<Vec4>,
    /// World axis of each unknown (times the link's sign, over the world scale).
    pub axes: Vec<V3x4>,
    /// World pivot of each link.
    pub pivots: Vec<V3x4>,
    /// World position of the effector.
    pub effector: V3x4,
    /// Each lane's base frame, and the inverse of its uniform scale.
    pub base: M3x4,
    pub base_translation: V3x4,
    pub base_inv_scale: Vec4,
}

impl LaneKinematics {
    /// Sets lane `i`'s base frame (a similarity of scale `1 / inv_scale`).
    pub fn set_base(&mut self, i: usize, base: &Affine3A, inv_scale: f32) {
        for (col, axis) in
            self.base.cols.iter_mut().zip([base.matrix3.x_axis, base.matrix3.y_axis, base.matrix3.z_axis])
        {
            col.set_lane(i, axis);
        }
        self.base_translation.set_lane(i, base.translation);
        put(&mut self.base_inv_scale, i, inv_scale);
    }
}

/// The lanes' requests for a step (see [`Decision::Step`]).
#[derive(Clone, Copy, Debug, Default)]
struct StepLanes {
    /// Bitmask of the lanes that take a step.
    stepping: u32,
    /// Bitmask of the lanes whose current pose is to be kept.
    keep: u32,
    /// The error vector of each lane.
    e: V3x4,
    /// The damping of each lane.
    lambda: [f64; LANES],
    /// The rest-pose pull's gain `β` of each lane (0: no pull).
    beta: Vec4,
}

/// The lanes of bitmask `bits` as a mask.
#[inline]
fn lane_mask(bits: u32) -> BVec4A {
    BVec4A::new(bits & 1 != 0, bits & 2 != 0, bits & 4 != 0, bits & 8 != 0)
}

/// The lanes of [`Solver::solve_batch`] and their buffers (per unknown, one lane per solve).
#[derive(Clone, Debug, Default)]
pub(crate) struct Batch {
    kin: LaneKinematics,
    /// The saved pose and the best pose (see [`Poses`]).
    saved: Vec<Vec4>,
    best: Vec<Vec4>,
    /// +1 where the last update clamped the angle at max, −1 at min, else 0.
    clamped: Vec<Vec4>,
    cols: Vec<V3x4>,
    active: Vec<Vec4>,
    delta: Vec<Vec4>,
    /// Bitmask of each link's unknowns.
    unknown: Vec<u8>,
    /// The template's base scale.
    base_scale: f32,
    /// The first link with a free angle (its pivot decides whether restarts can help).
    first_free: Option<usize>,
    /// Each lane's target, relative to the lane's base origin.
    targets: V3x4,
    /// Each lane's target as given (world space).
    world_targets: [Vec3; LANES],
    /// The first chain, whose prepared kinematics every lane shares.
    template: Chain,
    /// For chains that cannot share the lanes.
    single: Option<Box<Solver>>,
    /// Each lane's previous pose (see [`Chain::previous`]), where `has_previous` says it has one
    /// that is not its start pose: its first restart starts there.
    previous: Vec<Vec4>,
    has_previous: [bool; LANES],
    /// Solves finished in the lanes (for the tests: that the lanes ran).
    #[cfg(test)]
    pub lane_solves: usize,
}

/// The pose buffers of one lane.
struct LanePoses<'a> {
    batch: &'a mut Batch,
    dofs: &'a [FreeDof],
    lane: usize,
}

impl Poses for LanePoses<'_> {
    fn swap_saved(&mut self) {
        let i = self.lane;
        for (t, s) in self.batch.kin.theta.iter_mut().zip(&mut self.batch.saved) {
            core::mem::swap(&mut t.as_mut()[i], &mut s.as_mut()[i]);
        }
    }

    fn save_best(&mut self, from_current: bool) {
        let i = self.lane;
        let from = if from_current { &self.batch.kin.theta } else { &self.batch.saved };
        for (b, f) in self.batch.best.iter_mut().zip(from) {
            b.as_mut()[i] = f.as_ref()[i];
        }
    }

    fn restore_best(&mut self) {
        let i = self.lane;
        for (t, b) in self.batch.kin.theta.iter_mut().zip(&self.batch.best) {
            t.as_mut()[i] = b.as_ref()[i];
        }
    }

    fn randomize(&mut self, seed: u32) {
        let (i, batch) = (self.lane, &mut *self.batch);
        if seed == 1 && batch.has_previous[i] {
            for (t, p) in batch.kin.theta.iter_mut().zip(&batch.previous) {
                t.as_mut()[i] = p.as_ref()[i];
            }
        } else {
            random_pose(self.dofs, seed, |k, angle| batch.kin.theta[k].as_mut()[i] = angle);
        }
        for c in &mut batch.clamped {
            c.as_mut()[i] = 0.0;
        }
    }
}

impl Solver {
    /// Solves each chain for its target, exactly as [`Solver::solve`] would one at a time, and
    /// pushes one result per chain, in order, to `reports` (cleared first).
    ///
    /// Chains with the same joints as the first valid one (the same rig: translations, rest
    /// rotations, limits, stiffness, Euler orders and locked angles; any start angles; any base
    /// of the first chain's uniform scale: turned and moved anywhere) are solved four at a time
    /// in SIMD lanes, which does 1.3× to 1.6× the work per second of one solve at a time, the
    /// most on short chains (see the README's benchmark), with or without a rest-pose pull. Any
    /// other chain, every chain when the method is not [`Method::DampedLeastSquares`], and a
    /// batch of fewer than three chains are solved one by one.
    /// Each lane runs its own chain's forward kinematics from its own base, with the operations
    /// of `Solver::solve` in the same order, relative to its base's origin: a chain whose start
    /// pose and base rotation give the reach the first chain gives (the same pose and rotation
    /// do, wherever the base stands) gets bit for bit the result of `Solver::solve`; any other,
    /// the same up to the reach (a length, here the first chain's: its rounding, and a base
    /// scale admitted within 1e-6 of the first chain's).
    ///
    /// On `Err` the chain was not changed.
    pub fn solve_batch<'a>(
        &mut self,
        jobs: impl IntoIterator<Item = (&'a mut Chain, Vec3)>,
        settings: &SolveSettings,
        reports: &mut Vec<Result<SolveReport, SolveError>>,
    ) {
        reports.clear();
        let mut jobs = jobs.into_iter();
        let lanes_apply =
            matches!(settings.method, Method::DampedLeastSquares { .. }) && settings.validate().is_ok();
        if !lanes_apply {
            reports.extend(jobs.map(|(chain, target)| self.solve(chain, target, settings)));
            return;
        }
        // The first chain that prepares without error (and takes the similarity path) is the
        // template: its prepared kinematics serve every lane. Each lane's control stays in place
        // (a `Control` is large: moving one costs a `memcpy`).
        let mut batch = core::mem::take(&mut self.batch);
        let mut chains: [Option<&'a mut Chain>; LANES] = Default::default();
        let mut controls: [Control; LANES] = Default::default();
        // Each lane's floor, set with its restarts (before its first `decide`).
        let mut floors = [Floor::default(); LANES];
        let mut index = [0usize; LANES];
        let reach = loop {
            let Some((chain, target)) = jobs.next() else {
                self.batch = batch;
                return;
            };
            match self.prepare(chain, target, settings).and_then(|()| self.prepare_reach(chain)) {
                Ok(prepared) if self.kin.similarity => {
                    batch.template.clone_from(chain);
                    batch.start(self);
                    batch.world_targets[0] = target;
                    // Relative to the lane's base origin, as `Solver::solve` does.
                    let target = Vec3A::from(target) - self.origin;
                    controls[0].reset(settings, prepared.0, prepared.1.distance(target));
                    floors[0] = Floor::new(target, prepared.1, prepared.0);
                    batch.targets.set_lane(0, target);
                    index[0] = reports.len();
                    chains[0] = Some(chain);
                    // A place holder, overwritten when the lane finishes (every lane does).
                    reports.push(Err(SolveError::EmptyChain));
                    break prepared.0;
                }
                Ok(_) => reports.push(self.solve(chain, target, settings)),
                Err(e) => reports.push(Err(e)),
            }
        };
        // Fills lane `slot` with the next chain that fits, solving the others on their own. (The
        // restart test and the error floor need the lane's first free pivot: set after its first
        // forward pass.)
        let mut next = |batch: &mut Batch, reports: &mut Vec<_>, slot: usize, control: &mut Control| loop {
            let (chain, target) = jobs.next()?;
            if target.is_finite() && batch.admit(chain, slot, settings) {
                batch.world_targets[slot] = target;
                let target = Vec3A::from(target) - chain.base.translation;
                control.reset(settings, reach, 0.0);
                batch.targets.set_lane(slot, target);
                // A place holder, overwritten when the lane finishes.
                reports.push(Err(SolveError::EmptyChain));
                return Some((chain, reports.len() - 1));
            }
            let single = batch.single.get_or_insert_with(Box::default);
            reports.push(single.solve(chain, target, settings));
        };
        // Whether a lane's chain has yet to see its first forward pass.
        let mut fresh = [false; LANES];
        for slot in 1..LANES {
            if let Some((chain, k)) = next(&mut batch, reports, slot, &mut controls[slot]) {
                (chains[slot], index[slot], fresh[slot]) = (Some(chain), k, true);
            }
        }
        if chains.iter().filter(|c| c.is_some()).count() < BATCH_MIN {
            // The jobs ran out before the lanes filled: one or two chains go faster one by one
            // (the lanes would do the work of four). Nothing was written to them yet.
            for (i, chain) in chains.iter_mut().enumerate() {
                if let Some(chain) = chain.take() {
                    reports[index[i]] = self.solve(chain, batch.world_targets[i], settings);
                }
            }
        }
        while chains.iter().any(Option::is_some) {
            self.kin.forward_lanes(&mut batch.kin);
            // The error of each lane, as `Solver::solve` computes it (empty lanes: garbage).
            let mut e = batch.targets.sub(batch.kin.effector);
            let mut error = lane_errors(e);
            let mut live: [bool; LANES] = core::array::from_fn(|i| chains[i].is_some());
            for i in 0..LANES {
                if !fresh[i] {
                    continue;
                }
                // A lane's first pass, as `prepare_reach` checks it: the effector must be finite
                // (a finite but huge base can overflow); restarts only help a target within the
                // reach sphere about the first free pivot, and beyond it the error has a floor.
                fresh[i] = false;
                let effector = batch.kin.effector.lane(i);
                let origin = chains[i].as_ref().map_or(Vec3A::ZERO, |c| c.base.translation);
                if effector.is_finite() && (origin + effector).is_finite() {
                    let pivot = batch.first_free.map_or(effector, |f| batch.kin.pivots[f].lane(i));
                    controls[i].allow_restarts(settings, reach, pivot.distance(batch.targets.lane(i)));
                    floors[i] = Floor::new(batch.targets.lane(i), pivot, reach);
                    continue;
                }
                // The chain is left as it was; the lane takes the next one (first pass next time).
                reports[index[i]] = Err(SolveError::NonFiniteBase);
                live[i] = false;
                chains[i] = None;
                if let Some((chain, k)) = next(&mut batch, reports, i, &mut controls[i]) {
                    (chains[i], index[i], fresh[i]) = (Some(chain), k, true);
                }
            }
            // The control of each lane, as in `Solver::solve`.
            let mut undo = false;
            for (i, control) in controls.iter_mut().enumerate() {
                if live[i] && control.undo_step(error[i]) {
                    LanePoses { batch: &mut batch, dofs: &self.dofs, lane: i }.swap_saved();
                    undo = true;
                }
            }
            if undo {
                // Back to the accepted pose in the lanes that undid their step (the others
                // compute the same pose again).
                self.kin.forward_lanes(&mut batch.kin);
                e = batch.targets.sub(batch.kin.effector);
                error = lane_errors(e);
            }
            let mut stop = [None; LANES];
            let mut request = StepLanes::default();
            let mut scale = [1.0f32; LANES];
            let mut beta = [0.0f32; LANES];
            for (i, control) in controls.iter_mut().enumerate() {
                if !live[i] {
                    continue;
                }
                let excess = floors[i].excess(e.lane(i), error[i], batch.kin.effector.lane(i));
                match control.decide(error[i], excess) {
                    Decision::Stop(reason) => stop[i] = Some(reason),
                    Decision::Skip => {}
                    Decision::Step { scale: s, lambda, keep_current, pull } => {
                        request.stepping |= 1 << i;
                        request.keep |= u32::from(keep_current) << i;
                        scale[i] = s;
                        request.lambda[i] = lambda;
                        // The rest-pose pull's gain, as `Solver::solve` passes it to its step.
                        beta[i] = (settings.rest_weight * pull).min(1.0);
                    }
                }
            }
            request.e = e.scale(Vec4::from_array(scale));
            request.beta = Vec4::from_array(beta);
            let (taken, null) =
                if request.stepping != 0 { batch.step(self, &request, settings) } else { (0, Vec4::ZERO) };
            for (i, control) in controls.iter_mut().enumerate() {
                if !live[i] {
                    continue;
                }
                let error = error[i];
                if stop[i].is_none() {
                    let poses = &mut LanePoses { batch: &mut batch, dofs: &self.dofs, lane: i };
                    let step = (taken & 1 << i != 0).then_some(null.as_ref()[i]);
                    stop[i] = control.after_step(step, error, poses);
                }
                let Some(reason) = stop[i] else { continue };
                let poses = &mut LanePoses { batch: &mut batch, dofs: &self.dofs, lane: i };
                let report = control.finish(error, reason, reach, poses);
                if let Some(chain) = chains[i].take() {
                    batch.write_lane(self, i, chain, settings.use_limits);
                }
                reports[index[i]] = Ok(report);
                #[cfg(test)]
                {
                    batch.lane_solves += 1;
                }
                if let Some((chain, k)) = next(&mut batch, reports, i, control) {
                    (chains[i], index[i], fresh[i]) = (Some(chain), k, true);
                }
            }
        }
        self.batch = batch;
    }
}

impl Batch {
    /// Sizes the lane buffers for the solver's prepared (template) chain and puts its start pose
    /// in lane 0.
    fn start(&mut self, solver: &Solver) {
        let n = solver.kin.dof_count();
        for buffer in
            [&mut self.kin.theta, &mut self.saved, &mut self.best, &mut self.clamped, &mut self.active]
        {
            buffer.clear();
            buffer.resize(n, Vec4::ZERO);
        }
        self.delta.resize(n, Vec4::ZERO);
        self.cols.resize(n, V3x4::ZERO);
        self.kin.axes.resize(n, V3x4::ZERO);
        self.kin.pivots.resize(solver.kin.links_len(), V3x4::ZERO);
        solver.kin.lane_tables(&mut self.kin);
        self.base_scale = similarity_scale(self.template.base.matrix3).unwrap_or(1.0);
        // As `Kinematics::reach` takes it: the first link with an unknown.
        self.first_free = solver.prepared_unknowns().iter().position(|&unknown| unknown != 0);
        for (t, &theta) in self.kin.theta.iter_mut().zip(&solver.kin.theta) {
            t.as_mut()[0] = theta;
        }
        self.unknown.clone_from(solver.prepared_unknowns());
        self.previous.clear();
        self.previous.resize(n, Vec4::ZERO);
        self.has_previous = [false; LANES];
        if let Some(previous) = solver.previous_theta() {
            for (p, &angle) in self.previous.iter_mut().zip(previous) {
                p.as_mut()[0] = angle;
            }
            self.has_previous[0] = true;
        }
    }

    /// Puts `chain`'s start pose in lane `lane` if it has the template's joints (any finite
    /// angles of the unknowns); else `false`.
    fn admit(&mut self, chain: &Chain, lane: usize, settings: &SolveSettings) -> bool {
        let template = &self.template;
        // Any base that is a rotation and the template's uniform scale (the reach, a length, is
        // the template's): the lane's forward pass starts from it.
        let scale = if chain.base.matrix3 == template.base.matrix3 {
            self.base_scale
        } else {
            let Some(scale) = similarity_scale(chain.base.matrix3) else { return false };
            scale
        };
        if !(chain.base.translation.is_finite() && (scale - self.base_scale).abs() <= 1e-6 * self.base_scale)
        {
            return false;
        }
        if !(same_joints(chain, template, &self.unknown) && valid_previous(chain)) {
            return false;
        }
        // The start pose, as `Kinematics::prepare` takes it.
        let mut k = 0;
        for (link, &unknown) in chain.links.iter().zip(&self.unknown).filter(|&(_, &u)| u != 0) {
            let start = start_angles(&link.joint, settings.use_limits);
            for axis in (0..3).filter(|&axis| unknown & 1 << axis != 0) {
                put(&mut self.kin.theta[k], lane, start[axis]);
                self.saved[k].as_mut()[lane] = 0.0;
                self.best[k].as_mut()[lane] = 0.0;
                self.clamped[k].as_mut()[lane] = 0.0;
                k += 1;
            }
        }
        // Its previous pose, unless it is the start pose (as `Solver::solve` takes it).
        self.has_previous[lane] = false;
        if !chain.previous.is_empty() {
            let (theta, previous) = (&self.kin.theta, &mut self.previous);
            let mut same = true;
            previous_pose(chain, &self.unknown, settings.use_limits, |k, angle| {
                put(&mut previous[k], lane, angle);
                same &= angle.to_bits() == theta[k].as_ref()[lane].to_bits();
            });
            self.has_previous[lane] = !same;
        }
        // The lane works relative to its base's origin (its target is moved likewise).
        self.kin.set_base(lane, &Affine3A { translation: Vec3A::ZERO, ..chain.base }, scale.recip());
        true
    }

    /// Writes lane `lane`'s pose into its chain.
    fn write_lane(&self, solver: &Solver, lane: usize, chain: &mut Chain, clamp: bool) {
        solver.kin.write_angles(self.kin.theta.iter().map(|t| t.as_ref()[lane]), chain, clamp);
    }

    /// One least-squares step in the lanes of `lanes.stepping`, as `Solver::step` takes it for
    /// damped least squares, with each lane's rest-pose pull. Returns the bitmask of the lanes
    /// that moved (the others could not) and, per lane, the largest angle change due to the pull
    /// alone (0 without one).
    fn step(&mut self, solver: &Solver, lanes: &StepLanes, settings: &SolveSettings) -> (u32, Vec4) {
        let use_limits = settings.use_limits;
        solver.kin.columns_lanes(&self.kin, &mut self.cols);
        let e = lanes.e;
        let (mut diag, mut off) = (V3x4::ZERO, V3x4::ZERO);
        let mut any = BVec4A::FALSE;
        // The lanes with a rest-pose pull, and `J·z` with `z = −β·θ` over the angles that take
        // part (added angle by angle in order, as `Solver::step` does).
        let pulling = lanes.beta.cmpgt(Vec4::ZERO) & lane_mask(lanes.stepping);
        let any_pull = pulling.any();
        let mut jz = V3x4::ZERO;
        let n = solver.dofs.len();
        let (cols, active, theta, clamped) =
            (&self.cols[..n], &mut self.active[..n], &self.kin.theta[..n], &self.clamped[..n]);
        for (k, d) in solver.dofs.iter().enumerate() {
            let (c, theta, clamped) = (&cols[k], theta[k], clamped[k]);
            let mut w = Vec4::splat(d.weight);
            if use_limits {
                let at_max = theta.cmpge(Vec4::splat(d.max - LIMIT_TOLERANCE));
                let at_min = theta.cmple(Vec4::splat(d.min + LIMIT_TOLERANCE));
                // Only an angle on a limit needs the gradient test.
                if (at_max | at_min).any() {
                    let g = c.dot(e);
                    let out_max = at_max & (clamped.cmpgt(Vec4::ZERO) | g.cmpgt(Vec4::ZERO));
                    let out_min = at_min & (clamped.cmplt(Vec4::ZERO) | g.cmplt(Vec4::ZERO));
                    w = Vec4::select(out_max | out_min, Vec4::ZERO, w);
                }
            }
            active[k] = w;
            any |= w.cmpgt(Vec4::ZERO);
            let wc = c.scale(w);
            diag = diag.add(wc.mul(*c));
            off = off.add(wc.mul(c.yzx()));
            if any_pull {
                let pulled = jz.add(c.scale(-lanes.beta * theta));
                let moving = w.cmpgt(Vec4::ZERO);
                jz = V3x4 {
                    x: Vec4::select(moving, pulled.x, jz.x),
                    y: Vec4::select(moving, pulled.y, jz.y),
                    z: Vec4::select(moving, pulled.z, jz.z),
                };
            }
        }
        // The damping of each lane as `damped_solve` picks it; lanes whose `A` it would solve in
        // f64 are solved one by one below.
        let stepping = lanes.stepping & any.bitmask();
        let (dx, dy, dz) = (diag.x.to_array(), diag.y.to_array(), diag.z.to_array());
        let mut damping = [0.0f32; LANES];
        let mut wide = 0;
        for i in (0..LANES).filter(|&i| stepping & 1 << i != 0) {
            // `Sym3::trace` of the lane's `A`.
            let trace = f64::from(dx[i]) + f64::from(dy[i]) + f64::from(dz[i]);
            match f32_damping(trace, lanes.lambda[i]) {
                Some(d) => damping[i] = d,
                None => wide |= 1 << i,
            }
        }
        // `solve_damped_f32` in four lanes. (The off-diagonal sums are never −0, so leaving out
        // glam's `+ 0` there changes no bit.)
        let damping = Vec4::from_array(damping);
        let c0 = V3x4 { x: diag.x + damping, y: off.x, z: off.z };
        let c1 = V3x4 { x: off.x, y: diag.y + damping, z: off.y };
        let c2 = V3x4 { x: off.z, y: off.y, z: diag.z + damping };
        let (r0, r1, r2) = (c1.cross(c2), c2.cross(c0), c0.cross(c1));
        let det = c0.dot(r0);
        let mut y = V3x4 { x: r0.dot(e) / det, y: r1.dot(e) / det, z: r2.dot(e) / det };
        let finite = y.x.is_finite_mask() & y.y.is_finite_mask() & y.z.is_finite_mask();
        let mut ok = stepping & !wide & (det.cmpgt(Vec4::ZERO) & finite).bitmask();
        for i in (0..LANES).filter(|&i| wide & 1 << i != 0) {
            if let Some(v) = damped_solve(diag.lane(i), off.lane(i), lanes.lambda[i], e.lane(i))
                && v.is_finite()
            {
                y.set_lane(i, v);
                ok |= 1 << i;
            }
        }
        // The null-space part of each pulling lane, as `Solver::step` solves it (a lane whose
        // result is not finite does not move, as there).
        let mut y_null = V3x4::ZERO;
        let pulled = ok & pulling.bitmask();
        for i in (0..LANES).filter(|&i| pulled & 1 << i != 0) {
            let [ax, ay, az] = sym_columns(diag.lane(i), off.lane(i));
            let a = Sym3::from_cols_f32(ax, ay, az);
            let v = null_space_solve(&a, Method::DEFAULT_THRESHOLD, jz.lane(i), || a.eigen_closed_form());
            if v.is_finite() {
                y_null.set_lane(i, v);
            } else {
                ok &= !(1 << i);
            }
        }
        let mut largest = Vec4::ZERO;
        let mut null_largest = Vec4::ZERO;
        let lanes_theta = &self.kin.theta;
        for (((&w, c), out), &theta) in
            self.active.iter().zip(&self.cols).zip(&mut self.delta).zip(lanes_theta)
        {
            let mut delta = w * c.dot(y);
            if any_pull {
                let moving = w.cmpgt(Vec4::ZERO) & pulling;
                let null = -lanes.beta * theta - w * c.dot(y_null);
                let null_size = Vec4::select(moving, null.abs(), Vec4::ZERO);
                null_largest = Vec4::select(null_size.cmpgt(null_largest), null_size, null_largest);
                delta = Vec4::select(moving, delta + null, delta);
            }
            *out = delta;
            let size = delta.abs();
            largest = Vec4::select(size.cmpgt(largest), size, largest);
        }
        let (cap, step) = (Vec4::splat(settings.max_angle_step), Vec4::splat(settings.step));
        let scale = Vec4::select((largest * step).cmpgt(cap), cap / largest, step);
        let taken = ok & largest.cmpgt(Vec4::ZERO).bitmask();
        let update = lane_mask(taken);
        let keep = lane_mask(taken & lanes.keep);
        // Usually every lane moves: then the selects on `update` fall away.
        let all = taken == (1 << LANES) - 1;
        let any_keep = taken & lanes.keep != 0;
        let n = solver.dofs.len();
        let (delta, theta) = (&self.delta[..n], &mut self.kin.theta[..n]);
        let (saved, clamped) = (&mut self.saved[..n], &mut self.clamped[..n]);
        for (k, d) in solver.dofs.iter().enumerate() {
            let old = theta[k];
            let mut new = old + scale * delta[k];
            let mut flag = Vec4::ZERO;
            if use_limits {
                let (min, max) = (Vec4::splat(d.min), Vec4::splat(d.max));
                let above = new.cmpgt(max);
                let below = !above & new.cmplt(min);
                if (above | below).any() {
                    flag = Vec4::select(above, Vec4::ONE, Vec4::select(below, Vec4::NEG_ONE, Vec4::ZERO));
                    new = Vec4::select(above, max, Vec4::select(below, min, new));
                }
            }
            if any_keep {
                saved[k] = Vec4::select(keep, old, saved[k]);
            }
            if all {
                (theta[k], clamped[k]) = (new, flag);
            } else {
                theta[k] = Vec4::select(update, new, old);
                clamped[k] = Vec4::select(update, flag, clamped[k]);
            }
        }
        (taken, null_largest * scale)
    }
}
