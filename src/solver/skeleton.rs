//! Skeletons as plain data, and the path between a start and an end bone.

use core::fmt;

use glam::{Affine3A, Vec3};

use super::chain::{Chain, LinkDirection};
use super::joint::Joint;

/// Why no chain could be built between two joints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum PathError {
    /// Start and end are the same joint: a chain needs at least one bone between them.
    StartIsEnd,
    /// Start and end are in different hierarchies (no common ancestor).
    Disconnected,
    /// Walking up the parents did not reach a top within the depth limit: the hierarchy has a
    /// cycle or is deeper than [`MAX_DEPTH`].
    TooDeep,
    /// A joint index or entity does not exist.
    UnknownJoint,
}

impl fmt::Display for PathError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::StartIsEnd => {
                write!(f, "start and end are the same bone: start the chain at one of its ancestors")
            }
            Self::Disconnected => write!(f, "start and end bones are in different hierarchies"),
            Self::TooDeep => write!(f, "the hierarchy is cyclic or deeper than {MAX_DEPTH} levels"),
            Self::UnknownJoint => write!(f, "a bone of the chain does not exist"),
        }
    }
}

impl core::error::Error for PathError {}

/// Deepest hierarchy walked before giving up with [`PathError::TooDeep`].
pub const MAX_DEPTH: usize = 1024;

/// The path from a start joint to an end joint through their lowest common ancestor.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct JointPath<N> {
    /// From the start up to, not including, the common ancestor. Empty when the start is an
    /// ancestor of the end (then the start is the common ancestor).
    pub up: Vec<N>,
    /// The lowest common ancestor.
    pub common_ancestor: N,
    /// From the common ancestor's child down to the end, in that order. Empty when the end is an
    /// ancestor of the start.
    pub down: Vec<N>,
}

impl<N: Copy + Eq> JointPath<N> {
    /// Whether the start is not an ancestor of the end, so the chain is pinned at the start.
    #[must_use]
    pub fn is_pinned(&self) -> bool {
        !self.up.is_empty()
    }

    /// The joints in link order with their directions: for an unpinned path the common ancestor
    /// (the start) then `down`, all forward; for a pinned one `up` reversed, then `down` forward.
    pub fn links(&self) -> impl Iterator<Item = (N, LinkDirection)> + '_ {
        let head = (!self.is_pinned()).then_some((self.common_ancestor, LinkDirection::Forward));
        head.into_iter()
            .chain(self.up.iter().map(|&n| (n, LinkDirection::Reversed)))
            .chain(self.down.iter().map(|&n| (n, LinkDirection::Forward)))
    }
}

/// Finds the path from `start` to `end` in any hierarchy given by a `parent` function.
///
/// Never walks past a node without parent, and gives up after [`MAX_DEPTH`] steps, so a cyclic
/// hierarchy is an error rather than a hang.
pub fn find_path<N: Copy + Eq>(
    start: N,
    end: N,
    parent: impl FnMut(N) -> Option<N>,
) -> Result<JointPath<N>, PathError> {
    let mut path = JointPath { up: Vec::new(), common_ancestor: start, down: Vec::new() };
    find_path_into(start, end, parent, &mut path)?;
    Ok(path)
}

/// [`find_path`] into an existing [`JointPath`], reusing its buffers (no allocation once they
/// are large enough).
pub fn find_path_into<N: Copy + Eq>(
    start: N,
    end: N,
    mut parent: impl FnMut(N) -> Option<N>,
    path: &mut JointPath<N>,
) -> Result<(), PathError> {
    path.up.clear();
    path.down.clear();
    if start == end {
        return Err(PathError::StartIsEnd);
    }
    // Ancestors of end, end first (in `down`, reversed at the end).
    let end_line = &mut path.down;
    end_line.push(end);
    let mut node = end;
    while let Some(p) = parent(node) {
        if end_line.len() > MAX_DEPTH {
            return Err(PathError::TooDeep);
        }
        end_line.push(p);
        node = p;
    }
    let mut node = start;
    loop {
        if let Some(pos) = path.down.iter().position(|&n| n == node) {
            path.down.truncate(pos);
            path.down.reverse();
            path.common_ancestor = node;
            return Ok(());
        }
        if path.up.len() > MAX_DEPTH {
            return Err(PathError::TooDeep);
        }
        path.up.push(node);
        match parent(node) {
            Some(p) => node = p,
            None => return Err(PathError::Disconnected),
        }
    }
}

/// A tree of joints with a world placement: the solver's view of a whole character, without ECS.
///
/// Joints are added parent first, so index order is a valid evaluation order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Skeleton {
    /// World transform of the frame the top joints are relative to (the character's root).
    pub placement: Affine3A,
    joints: Vec<Joint>,
    parents: Vec<Option<usize>>,
}

/// A chain built from a [`Skeleton`], with the joint index of each link.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkeletonChain {
    /// The chain, ready for [`Solver::solve`](super::Solver::solve).
    pub chain: Chain,
    /// Skeleton joint index of each link.
    pub joints: Vec<usize>,
    /// The path it was built from.
    pub path: JointPath<usize>,
    /// The base the skeleton's placement already keeps: the start's world pose as
    /// [`chain_into`](Skeleton::chain_into) read it. [`Skeleton::apply`] re-places a pinned
    /// chain when an angle changed or `chain.base` differs from this. To hold the start where
    /// it was held before (a pose the placement keeps to rounding) without re-placing a chain
    /// that did not move, set both to that pose.
    pub placed_base: Affine3A,
}

impl Skeleton {
    /// An empty skeleton placed at `placement`.
    #[must_use]
    pub fn new(placement: Affine3A) -> Self {
        Self { placement, joints: Vec::new(), parents: Vec::new() }
    }

    /// Adds a joint under `parent` (`None` for a top joint) and returns its index.
    pub fn add(&mut self, parent: Option<usize>, joint: Joint) -> Result<usize, PathError> {
        if parent.is_some_and(|p| p >= self.joints.len()) {
            return Err(PathError::UnknownJoint);
        }
        self.joints.push(joint);
        self.parents.push(parent);
        Ok(self.joints.len() - 1)
    }

    /// Removes every joint and sets the placement, keeping the buffers.
    pub fn clear(&mut self, placement: Affine3A) {
        self.placement = placement;
        self.joints.clear();
        self.parents.clear();
    }

    /// Number of joints.
    #[must_use]
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    /// Whether there are no joints.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// The joints, in index order.
    #[must_use]
    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    /// Mutable access to the joints.
    pub fn joints_mut(&mut self) -> &mut [Joint] {
        &mut self.joints
    }

    /// The parent of joint `i`.
    #[must_use]
    pub fn parent(&self, i: usize) -> Option<usize> {
        self.parents.get(i).copied().flatten()
    }

    /// Whether a point fixed to `node` moves when the pinned chain from `start` to `end` changes
    /// its angles (`start` not an ancestor of `end`). The start keeps its world pose, so its own
    /// subtree never moves. A joint `a` above the start (up to the common ancestor) is placed by
    /// the reversed joints below it, from the start up to `a` itself left out, and so are its
    /// other subtrees; everything hanging from or above the common ancestor (the root's
    /// placement included) by all the reversed joints; a node on the end's side by those and by
    /// the joints of the path above it. False when the two have no common ancestor.
    fn pinned_moves(&self, start: usize, end: usize, node: usize) -> bool {
        let n = self.joints.len();
        let free = |i: usize| !self.joints[i].dof.is_none();
        // The lowest common ancestor.
        let mut common = None;
        let mut at = Some(end);
        for _ in 0..=n {
            let Some(i) = at else { break };
            if self.is_ancestor_or_self(i, start) {
                common = Some(i);
                break;
            }
            at = self.parent(i);
        }
        let Some(common) = common else { return false };
        if self.is_ancestor_or_self(start, node) {
            return false;
        }
        // Whether a reversed joint from the start up to `top` (left out, and never past the
        // common ancestor) has a free angle.
        let up_free = |top: usize| {
            let mut at = Some(start);
            for _ in 0..=n {
                match at {
                    Some(i) if i != top && i != common => {
                        if free(i) {
                            return true;
                        }
                        at = self.parent(i);
                    }
                    _ => break,
                }
            }
            false
        };
        let mut at = Some(node);
        for _ in 0..=n {
            let Some(i) = at else { break };
            if self.is_ancestor_or_self(i, start) {
                return up_free(i);
            }
            if self.is_ancestor_or_self(i, end) && free(i) {
                return true;
            }
            at = self.parent(i);
        }
        // Another tree: placed by the root's placement, which the reversed joints move.
        up_free(common)
    }

    /// Whether `solved` is a chain of this skeleton: its links, joint indices and path agree, and
    /// the path follows this skeleton's parents (see [`try_apply`](Self::try_apply)).
    fn fits(&self, solved: &SkeletonChain) -> bool {
        let path = &solved.path;
        let links = &solved.chain.links;
        let known = |i: usize| i < self.len();
        if !(solved.joints.len() == links.len() && known(path.common_ancestor)) {
            return false;
        }
        // The links are the path's, in its order and directions.
        let mut listed = path.links();
        let same =
            solved.joints.iter().zip(links).all(|(&i, link)| listed.next() == Some((i, link.direction)));
        if !(same && listed.next().is_none() && solved.joints.iter().all(|&i| known(i))) {
            return false;
        }
        // Up from the start to the common ancestor, and down from it to the end, parent by parent.
        let mut above = path.up.iter().skip(1).copied().chain(core::iter::once(path.common_ancestor));
        let up = path.up.iter().all(|&i| self.parent(i) == above.next());
        let mut before = core::iter::once(path.common_ancestor).chain(path.down.iter().copied());
        let down = path.down.iter().all(|&i| self.parent(i) == before.next());
        up && down
    }

    /// Whether `ancestor` is `node` or one of its ancestors (`false` for an index that is not a
    /// joint).
    #[must_use]
    pub fn is_ancestor_or_self(&self, ancestor: usize, node: usize) -> bool {
        if ancestor >= self.len() || node >= self.len() {
            return false;
        }
        let mut at = Some(node);
        for _ in 0..=self.joints.len() {
            match at {
                Some(i) if i == ancestor => return true,
                Some(i) => at = self.parent(i),
                None => return false,
            }
        }
        false
    }

    /// Whether a point fixed to joint `node` moves when the chain from `start` to `end` (as
    /// [`chain`](Self::chain) builds it) changes its angles: a target attached there would move
    /// with the solve that chases it.
    ///
    /// For a chain whose start is an ancestor of its end, that is when a joint on the path with
    /// a free angle is `node` or one of its ancestors. A pinned chain keeps its start's world
    /// pose and moves the rest of the skeleton: the start's own subtree stays; a node hanging
    /// from the reversed joints (start up to the common ancestor) moves when one of those below
    /// its attachment has a free angle; one on the end's side also when a joint of the path
    /// above it has one. False when there is no such chain: an index that is not a joint's,
    /// `start == end`, or joints with no common ancestor.
    #[must_use]
    pub fn moves_with_chain(&self, start: usize, end: usize, node: usize) -> bool {
        let n = self.joints.len();
        if start >= n || end >= n || node >= n || start == end {
            return false;
        }
        if !self.is_ancestor_or_self(start, end) {
            return self.pinned_moves(start, end, node);
        }
        if !self.is_ancestor_or_self(start, node) {
            return false;
        }
        // Walking up from `node` to `start`, every joint is below the start: it is on the path
        // when it is also above the end.
        let mut at = Some(node);
        for _ in 0..=self.joints.len() {
            let Some(i) = at else { return false };
            if !self.joints[i].dof.is_none() && self.is_ancestor_or_self(i, end) {
                return true;
            }
            if i == start {
                return false;
            }
            at = self.parent(i);
        }
        false
    }

    /// World transform of every joint.
    #[must_use]
    pub fn world_transforms(&self) -> Vec<Affine3A> {
        let mut out = Vec::with_capacity(self.joints.len());
        self.world_transforms_into(&mut out);
        out
    }

    /// [`world_transforms`](Self::world_transforms) into an existing vector, reusing its buffer.
    pub fn world_transforms_into(&self, out: &mut Vec<Affine3A>) {
        out.clear();
        for (joint, parent) in self.joints.iter().zip(&self.parents) {
            let base = parent.map_or(self.placement, |p| out[p]);
            out.push(base * joint.local_transform());
        }
    }

    /// World transform of joint `i`, walking up its ancestors only.
    ///
    /// # Panics
    /// If `i` is not a joint index (`i >= len()`), like indexing a slice.
    #[must_use]
    pub fn world_transform(&self, i: usize) -> Affine3A {
        // (An index past the end panics in the fold, as `self.joints[i]`.)
        // The ancestors listed first (a deep hierarchy must not overflow the stack, as a
        // recursion would), the nearest 64 without allocating, then multiplied from the top down
        // in the order of `world_transforms`, so that both round alike.
        let (mut near, mut n, mut far) = ([0usize; 64], 0, Vec::new());
        let mut at = Some(i);
        while let Some(j) = at {
            if n < near.len() {
                near[n] = j;
                n += 1;
            } else {
                far.push(j);
            }
            at = self.parent(j);
        }
        far.iter()
            .rev()
            .chain(near[..n].iter().rev())
            .fold(self.placement, |world, &j| world * self.joints[j].local_transform())
    }

    /// The chain from `start` to `end` with the effector at `effector` in the end joint's frame.
    ///
    /// When `start` is an ancestor of `end` the chain is based on the start's parent. Otherwise
    /// it is pinned: based on the start's world transform, reversed up to the lowest common
    /// ancestor, forward down to the end; [`apply`](Self::apply) then moves the placement so that
    /// the start keeps its world pose.
    pub fn chain(&self, start: usize, end: usize, effector: Vec3) -> Result<SkeletonChain, PathError> {
        let mut out = SkeletonChain::default();
        self.chain_into(start, end, effector, &mut out)?;
        Ok(out)
    }

    /// [`chain`](Self::chain) into an existing [`SkeletonChain`], reusing its buffers. On `Err`
    /// what `out` holds is unspecified (its path may be cleared): it is not a chain to solve or
    /// apply.
    pub fn chain_into(
        &self,
        start: usize,
        end: usize,
        effector: Vec3,
        out: &mut SkeletonChain,
    ) -> Result<(), PathError> {
        if start >= self.len() || end >= self.len() {
            return Err(PathError::UnknownJoint);
        }
        find_path_into(start, end, |i| self.parent(i), &mut out.path)?;
        out.chain.base = if out.path.is_pinned() {
            self.world_transform(start)
        } else {
            self.parent(start).map_or(self.placement, |p| self.world_transform(p))
        };
        out.placed_base = out.chain.base;
        out.chain.effector = effector;
        out.chain.links.clear();
        out.chain.previous.clear();
        out.joints.clear();
        for (i, direction) in out.path.links() {
            out.chain.links.push(super::chain::Link { joint: self.joints[i], direction });
            out.joints.push(i);
        }
        Ok(())
    }

    /// Writes a solved chain's angles back and, for a pinned chain, re-places the skeleton so
    /// the start joint keeps the world pose the chain was based on. A pinned chain whose angles
    /// all came back as they were (bit for bit), on the base it was built with, leaves the
    /// placement as it is: computed again, it would differ by rounding, and a still scene would
    /// creep by that every frame. A base set after the chain was built (to move the character:
    /// the start is put there) re-places it whether or not an angle changed.
    ///
    /// # Panics
    /// If `solved` does not fit this skeleton (see [`try_apply`](Self::try_apply), which returns
    /// an error instead).
    pub fn apply(&mut self, solved: &SkeletonChain) {
        if let Err(error) = self.try_apply(solved) {
            panic!("Skeleton::apply: {error}: the chain does not fit this skeleton (see `try_apply`)");
        }
    }

    /// [`apply`](Self::apply), with an error instead of a panic for a chain that does not fit
    /// this skeleton: built on another skeleton (or on this one before its joints changed
    /// parents or were cleared), or edited by hand so that its links, joint indices and path no
    /// longer agree. Then nothing is written. The check is the path's own: each joint's parent
    /// here is the next one up the path, in O(links). (A copy of the skeleton it was built on,
    /// placed or posed differently, fits; so does another skeleton with the same parents along
    /// that path.)
    ///
    /// # Errors
    /// [`PathError::UnknownJoint`] if the chain does not fit (as above).
    pub fn try_apply(&mut self, solved: &SkeletonChain) -> Result<(), PathError> {
        if !self.fits(solved) {
            return Err(PathError::UnknownJoint);
        }
        self.apply_fitted(solved);
        Ok(())
    }

    /// [`try_apply`](Self::try_apply) without its check, for a chain this crate has just built on
    /// this skeleton (the plugin's write-back: the check cost 1.3% of a crowd's instructions).
    pub(crate) fn apply_fitted(&mut self, solved: &SkeletonChain) {
        debug_assert!(self.fits(solved), "a chain built on this skeleton");
        let mut moved = false;
        for (&i, link) in solved.joints.iter().zip(&solved.chain.links) {
            let angles = &mut self.joints[i].angles;
            moved |= angles.to_array().map(f32::to_bits) != link.joint.angles.to_array().map(f32::to_bits);
            *angles = link.joint.angles;
        }
        if !(solved.path.is_pinned() && (moved || solved.chain.base != solved.placed_base)) {
            return;
        }
        // The frame after the reversed links is the common ancestor's new world transform.
        let mut world = solved.chain.base;
        for link in &solved.chain.links[..solved.path.up.len()] {
            world *= super::chain::link_transform(link);
        }
        // Walk from the common ancestor to the top, undoing each local transform exactly once.
        let mut node = Some(solved.path.common_ancestor);
        while let Some(i) = node {
            world *= self.joints[i].local_transform().inverse();
            node = self.parent(i);
        }
        self.placement = world;
    }
}
