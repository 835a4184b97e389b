//! Chains: the joints on the path from a base frame to the end bone, and their kinematics.

use glam::{Affine3A, Mat3A, Vec3, Vec3A};

use super::joint::Joint;

/// How a link is walked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum LinkDirection {
    /// From the joint's parent down to the joint: the frame after the link is the joint's frame,
    /// `frame = previous · joint.local_transform()`. The usual case.
    #[default]
    Forward,
    /// From the joint up to its parent: the frame after the link is the joint's parent,
    /// `frame = previous · joint.local_transform()⁻¹`. Used for the part of a pinned chain between
    /// the start bone and the lowest common ancestor: the joint still bends, but the rest of
    /// the body pivots about it.
    Reversed,
}

/// One step of a chain: a joint and the direction it is walked in.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Link {
    /// The joint, with its current angles.
    pub joint: Joint,
    /// Whether the step goes down to the joint or up from it.
    pub direction: LinkDirection,
}

/// A kinematic chain: a fixed base frame, a list of links walked from it, and the effector.
///
/// Frame 0 is [`base`](Self::base) (world ← frame). Frame `i + 1` is frame `i` times the
/// transform of link `i` (its local transform, or its inverse for a
/// [`Reversed`](LinkDirection::Reversed) link). The effector is a point fixed in the last frame.
///
/// A chain that starts at an ancestor of the end bone has the start bone's parent (world
/// transform) as its base and only forward links. A *pinned* chain, whose start bone is not an
/// ancestor of the end bone, has the start bone's own world transform as its base, reversed links
/// from the start up to (not including) the lowest common ancestor, then forward links down to
/// the end bone; [`Skeleton::chain`](super::Skeleton::chain) builds both.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Chain {
    /// World transform of frame 0.
    pub base: Affine3A,
    /// The links, from the base outward.
    pub links: Vec<Link>,
    /// The effector, in the last frame's coordinates (the end bone's origin by default).
    #[doc(alias = "end_effector")]
    pub effector: Vec3,
}

impl Chain {
    /// An empty chain on `base`.
    #[must_use]
    pub fn new(base: Affine3A) -> Self {
        Self { base, links: Vec::new(), effector: Vec3::ZERO }
    }

    /// Appends a forward link.
    #[must_use]
    pub fn with_joint(mut self, joint: Joint) -> Self {
        self.push(joint, LinkDirection::Forward);
        self
    }

    /// Appends a reversed link.
    #[must_use]
    pub fn with_reversed_joint(mut self, joint: Joint) -> Self {
        self.push(joint, LinkDirection::Reversed);
        self
    }

    /// Sets the effector offset (in the last frame).
    #[must_use]
    pub fn with_effector(mut self, effector: Vec3) -> Self {
        self.effector = effector;
        self
    }

    /// Appends a link.
    pub fn push(&mut self, joint: Joint, direction: LinkDirection) {
        self.links.push(Link { joint, direction });
    }

    /// Number of free angles over all links.
    #[must_use]
    pub fn dof_count(&self) -> usize {
        self.links.iter().map(|l| l.joint.dof.count()).sum()
    }

    /// The current angles of every link, in order.
    pub fn angles(&self) -> impl Iterator<Item = Vec3> + '_ {
        self.links.iter().map(|l| l.joint.angles)
    }

    /// Sets the angles of every link from `angles` (extra values are ignored).
    pub fn set_angles(&mut self, angles: &[Vec3]) {
        for (link, a) in self.links.iter_mut().zip(angles) {
            link.joint.angles = *a;
        }
    }

    /// World transforms of frames `0..=links.len()`, written to `out` (cleared first).
    pub fn frames(&self, out: &mut Vec<Affine3A>) {
        out.clear();
        let mut frame = self.base;
        out.push(frame);
        for link in &self.links {
            frame *= link_transform(link);
            out.push(frame);
        }
    }

    /// World transform of the last frame (the end bone).
    #[must_use]
    pub fn end_frame(&self) -> Affine3A {
        self.links.iter().fold(self.base, |f, l| f * link_transform(l))
    }

    /// World position of the effector.
    #[must_use]
    pub fn effector_position(&self) -> Vec3 {
        self.end_frame().transform_point3(self.effector)
    }

    /// The Jacobian: one column per free angle, in link order then angle order, each the
    /// derivative of the effector's world position with respect to that angle (world units per
    /// radian). Allocates; the solver uses the same code on its own buffers.
    #[must_use]
    pub fn jacobian(&self) -> Vec<Vec3> {
        let mut kin = Kinematics::default();
        kin.prepare(self);
        kin.forward(self);
        kin.backward(self);
        let mut out = Vec::with_capacity(self.dof_count());
        for (i, link) in self.links.iter().enumerate() {
            for axis in 0..3 {
                if link.joint.dof.has(axis) {
                    out.push(Vec3::from(kin.column(i, axis)));
                }
            }
        }
        out
    }

    /// World length of each link and of the effector offset, in the current pose.
    ///
    /// Entry `i` is the distance between the origins of frames `i` and `i + 1`; the last entry
    /// is the effector's distance from the last frame's origin.
    #[must_use]
    pub fn link_lengths(&self) -> Vec<f32> {
        let mut kin = Kinematics::default();
        kin.prepare(self);
        kin.forward(self);
        let mut out: Vec<f32> = (0..self.links.len()).map(|i| kin.link_length(self, i)).collect();
        out.push(kin.effector_offset_length(self));
        out
    }

    /// The reach: how far the effector can get from the pivot of the first joint that has a
    /// free angle (the sum of the world lengths of the links after it, plus the effector
    /// offset). Zero when no joint is free.
    #[must_use]
    pub fn reach(&self) -> f32 {
        let mut kin = Kinematics::default();
        kin.prepare(self);
        kin.forward(self);
        kin.reach(self, &mut Vec::new()).0
    }
}

/// Transform of one link: the joint's local transform, or its inverse for a reversed link.
#[must_use]
pub(crate) fn link_transform(link: &Link) -> Affine3A {
    let local = link.joint.local_transform();
    match link.direction {
        LinkDirection::Forward => local,
        LinkDirection::Reversed => local.inverse(),
    }
}

/// Per-link kinematic state of one evaluation, reused across iterations.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct LinkState {
    /// `rest · frame` as a matrix, where the Euler factors start (set by [`Kinematics::prepare`]).
    pub rest: Mat3A,
    /// Whether `rest · frame` is the identity.
    pub rest_identity: bool,
    /// `frame⁻¹` as a matrix, applied after the Euler factors (`None`: identity frame).
    pub post: Option<Mat3A>,
    /// The Euler factors of the joint's order (set by [`Kinematics::prepare`]).
    pub factors: [super::joint::EulerFactor; 3],
    /// General path: world linear map of the frame the joint's axes live in (its parent frame).
    pub axis_frame: Mat3A,
    /// The joint's Euler axes: in the axis frame (general path) or as world unit vectors
    /// (similarity path).
    pub axes: [Vec3A; 3],
    /// General path: linear part of the link transform.
    pub lin: Mat3A,
    /// General path: vector from the joint's pivot to the effector, in the axis frame.
    pub to_effector: Vec3A,
    /// World position of the joint's pivot.
    pub pivot: Vec3A,
    /// World position of the origin of the frame after this link.
    pub origin: Vec3A,
    /// +1 for a forward link, -1 for a reversed one (the body turns the other way about it).
    pub sign: f32,
}

/// Forward and backward kinematics of a chain into reusable buffers.
///
/// Two paths compute the same Jacobian. When every frame is a similarity (rotation and positive
/// uniform scale, the usual case even for a glTF armature scaled ×0.01) the columns are the
/// textbook `â_world × (p − p_pivot)`, with the Euler axes read off as columns of the partial
/// rotation products and no backward pass. Otherwise (non-uniform scale, mirroring) the general
/// `L·(a × d)` form with a backward pass is used.
#[derive(Clone, Debug, Default)]
pub(crate) struct Kinematics {
    pub links: Vec<LinkState>,
    /// Whether the similarity path is used.
    pub similarity: bool,
    /// Inverse of the base's uniform scale (similarity path).
    base_inv_scale: f32,
    /// World transform of the last frame.
    pub end: Affine3A,
    /// World position of the effector.
    pub effector: Vec3A,
}

/// Right-multiplies `m` by the rotation of `angle` about coordinate axis `axis`: only the two
/// other columns change.
#[inline]
fn rotate_columns(m: &mut Mat3A, axis: usize, s: f32, c: f32) {
    let (u, v) = match axis {
        0 => (m.y_axis, m.z_axis),
        1 => (m.z_axis, m.x_axis),
        _ => (m.x_axis, m.y_axis),
    };
    let (nu, nv) = (u * c + v * s, v * c - u * s);
    match axis {
        0 => (m.y_axis, m.z_axis) = (nu, nv),
        1 => (m.z_axis, m.x_axis) = (nu, nv),
        _ => (m.x_axis, m.y_axis) = (nu, nv),
    }
}

/// Whether `m` is a rotation times a positive uniform scale; returns that scale.
fn similarity_scale(m: Mat3A) -> Option<f32> {
    let (x, y, z) = (m.x_axis, m.y_axis, m.z_axis);
    let s2 = x.length_squared();
    let tol = 1e-5 * s2;
    let uniform = (y.length_squared() - s2).abs() <= tol && (z.length_squared() - s2).abs() <= tol;
    let orthogonal = x.dot(y).abs() <= tol && x.dot(z).abs() <= tol && y.dot(z).abs() <= tol;
    (s2 > 0.0 && uniform && orthogonal && m.determinant() > 0.0).then(|| s2.sqrt())
}

fn uniform_scale(s: Vec3) -> bool {
    s.x > 0.0 && (s.y - s.x).abs() <= 1e-6 * s.x && (s.z - s.x).abs() <= 1e-6 * s.x
}

impl Kinematics {
    /// Sizes the buffers, converts rest rotations and picks the path. Call once per solve,
    /// before [`forward`](Self::forward).
    pub fn prepare(&mut self, chain: &Chain) {
        self.links.resize(chain.links.len(), LinkState::default());
        for (state, link) in self.links.iter_mut().zip(&chain.links) {
            let j = &link.joint;
            let identity_frame = j.frame == glam::Quat::IDENTITY;
            state.rest = Mat3A::from_quat(j.rest * j.frame);
            state.rest_identity = j.rest * j.frame == glam::Quat::IDENTITY;
            state.post = (!identity_frame).then(|| Mat3A::from_quat(j.frame.conjugate()));
            state.factors = super::joint::euler_factors(link.joint.euler);
        }
        let base_scale = similarity_scale(chain.base.matrix3);
        self.base_inv_scale = base_scale.map_or(1.0, f32::recip);
        self.similarity = base_scale.is_some() && chain.links.iter().all(|l| uniform_scale(l.joint.scale));
    }

    /// Forward pass: frames, pivots, axes and the effector's world position.
    pub fn forward(&mut self, chain: &Chain) {
        if self.similarity {
            self.forward_similarity(chain);
        } else {
            self.forward_general(chain);
        }
    }

    fn forward_similarity(&mut self, chain: &Chain) {
        let mut m = chain.base.matrix3;
        let mut t = chain.base.translation;
        let mut inv_s = self.base_inv_scale;
        for (state, link) in self.links.iter_mut().zip(&chain.links) {
            let j = &link.joint;
            let factors = state.factors;
            let s = j.scale.x;
            match link.direction {
                LinkDirection::Forward => {
                    t += m * Vec3A::from(j.translation);
                    state.pivot = t;
                    state.sign = 1.0;
                    let mut p = if state.rest_identity { m } else { m * state.rest };
                    let (sin, cos) = super::joint::fast_sin_cos3(j.angles);
                    for f in factors {
                        state.axes[f.angle] = p.col(f.axis) * inv_s;
                        if j.angles[f.angle] != 0.0 {
                            rotate_columns(&mut p, f.axis, sin[f.angle], cos[f.angle]);
                        }
                    }
                    if let Some(post) = state.post {
                        p *= post;
                    }
                    if s != 1.0 {
                        p *= s;
                        inv_s /= s;
                    }
                    m = p;
                }
                LinkDirection::Reversed => {
                    // frame' = frame · S⁻¹ · F · E₃ᵀ·E₂ᵀ·E₁ᵀ · (rest·F)ᵀ · T(−t)
                    state.pivot = t;
                    state.sign = -1.0;
                    let mut p = if s != 1.0 { m * s.recip() } else { m };
                    inv_s *= s;
                    if let Some(post) = state.post {
                        p *= post.transpose();
                    }
                    let (sin, cos) = super::joint::fast_sin_cos3(j.angles);
                    for f in factors.into_iter().rev() {
                        if j.angles[f.angle] != 0.0 {
                            // Rotation by −θ.
                            rotate_columns(&mut p, f.axis, -sin[f.angle], cos[f.angle]);
                        }
                        state.axes[f.angle] = p.col(f.axis) * inv_s;
                    }
                    if !state.rest_identity {
                        p *= state.rest.transpose();
                    }
                    t -= p * Vec3A::from(j.translation);
                    m = p;
                }
            }
            state.origin = t;
        }
        self.end = Affine3A { matrix3: m, translation: t };
        self.effector = self.end.transform_point3a(Vec3A::from(chain.effector));
    }

    fn forward_general(&mut self, chain: &Chain) {
        let mut frame = chain.base;
        for (state, link) in self.links.iter_mut().zip(&chain.links) {
            let joint = &link.joint;
            let (rotation, axes) = joint.rotation_and_axes();
            state.axes = axes;
            let t = Vec3A::from(joint.translation);
            match link.direction {
                LinkDirection::Forward => {
                    let lin = Joint::linear(rotation, joint.scale);
                    state.axis_frame = frame.matrix3;
                    state.lin = lin;
                    frame.translation += frame.matrix3 * t;
                    frame.matrix3 *= lin;
                    state.pivot = frame.translation;
                    state.sign = 1.0;
                }
                LinkDirection::Reversed => {
                    // (T·R·S)⁻¹ = S⁻¹·Rᵀ·T(-t)
                    let rt = Mat3A::from_quat(rotation.conjugate());
                    let inv_s = Vec3A::from(joint.scale).recip();
                    let lin = Mat3A::from_cols(rt.x_axis * inv_s, rt.y_axis * inv_s, rt.z_axis * inv_s);
                    state.pivot = frame.translation;
                    state.lin = lin;
                    frame.translation -= frame.matrix3 * (lin * t);
                    frame.matrix3 *= lin;
                    state.axis_frame = frame.matrix3;
                    state.sign = -1.0;
                }
            }
            state.origin = frame.translation;
        }
        self.end = frame;
        self.effector = frame.transform_point3a(Vec3A::from(chain.effector));
    }

    /// Backward pass (general path only): the vector from each joint's pivot to the effector,
    /// in the joint's axis frame.
    pub fn backward(&mut self, chain: &Chain) {
        if self.similarity {
            return;
        }
        let mut e = Vec3A::from(chain.effector);
        for (state, link) in self.links.iter_mut().zip(&chain.links).rev() {
            let t = Vec3A::from(link.joint.translation);
            match link.direction {
                LinkDirection::Forward => {
                    let u = state.lin * e;
                    state.to_effector = u;
                    e = t + u;
                }
                LinkDirection::Reversed => {
                    let d = e - t;
                    state.to_effector = d;
                    e = state.lin * d;
                }
            }
        }
    }

    /// Jacobian column of angle `axis` of link `i` (after [`forward`](Self::forward) and
    /// [`backward`](Self::backward)).
    #[inline]
    pub fn column(&self, i: usize, axis: usize) -> Vec3A {
        let s = &self.links[i];
        if self.similarity {
            s.axes[axis].cross(self.effector - s.pivot) * s.sign
        } else {
            s.axis_frame * (s.axes[axis].cross(s.to_effector) * s.sign)
        }
    }

    /// World length of link `i`: the distance between the origins of frames `i` and `i + 1`.
    pub fn link_length(&self, chain: &Chain, i: usize) -> f32 {
        let before = if i == 0 { chain.base.translation } else { self.links[i - 1].origin };
        self.links[i].origin.distance(before)
    }

    /// World length of the effector offset.
    pub fn effector_offset_length(&self, chain: &Chain) -> f32 {
        (self.end.matrix3 * Vec3A::from(chain.effector)).length()
    }

    /// Reach: the length of the chain between the first free joint's pivot and the effector.
    ///
    /// Returns `(reach, index of the first link with a free angle)`. `below` receives, for each
    /// frame `f` in `0..=links.len()`, the length of the chain from the origin of frame `f` to the
    /// effector; [`pivot_frame`] says which frame a link's pivot is.
    pub fn reach(&self, chain: &Chain, below: &mut Vec<f32>) -> (f32, Option<usize>) {
        let n = chain.links.len();
        below.clear();
        below.resize(n + 1, 0.0);
        let mut acc = self.effector_offset_length(chain);
        below[n] = acc;
        for i in (0..n).rev() {
            acc += self.link_length(chain, i);
            below[i] = acc;
        }
        let first = chain.links.iter().position(|l| !l.joint.dof.is_none());
        let reach = first.map_or(0.0, |i| below[pivot_frame(&chain.links[i], i)]);
        (reach, first)
    }
}

/// The frame whose origin is link `i`'s pivot: frame `i + 1` for a forward link (the joint's own
/// frame), frame `i` for a reversed one.
#[must_use]
pub(crate) fn pivot_frame(link: &Link, i: usize) -> usize {
    match link.direction {
        LinkDirection::Forward => i + 1,
        LinkDirection::Reversed => i,
    }
}
