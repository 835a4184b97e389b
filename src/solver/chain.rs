//! Chains: the joints on the path from a base frame to the end bone, and their kinematics.

use glam::{Affine3A, BVec3A, Mat3A, Vec3, Vec3A, Vec4};

use super::batch::{LaneKinematics, M3x4, V3x4};
use super::joint::{Dof, Joint};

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
    /// A previous result of this chain, per link its angles (as [`angles`](Self::angles) gives
    /// them), typically last frame's: where a solve stalls short of the target, its first
    /// restart ([`SolveSettings::restarts`](super::SolveSettings::restarts)) starts from this pose
    /// (taken as the start pose is: clamped into the limits where they are used, an angle wound
    /// beyond ±[`WOUND`](super::WOUND) unwound) instead of a pseudo-random one, unless it is the
    /// start pose.
    /// Under animation, where each frame starts from the animated pose, a limb its limits keep
    /// from its target then finds last frame's pose again rather than jumping between the poses
    /// the restarts find (see the README). Empty (the default) for none; not used by the
    /// full-body solver. A length other than the links' count, or a non-finite angle, is
    /// [`SolveError::InvalidPrevious`](super::SolveError::InvalidPrevious).
    pub previous: Vec<Vec3>,
}

impl Chain {
    /// An empty chain on `base`.
    #[must_use]
    pub fn new(base: Affine3A) -> Self {
        Self { base, links: Vec::new(), effector: Vec3::ZERO, previous: Vec::new() }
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

    /// Sets the angles of the links from `angles`, in order: extra values are ignored, and with
    /// fewer values than links the links past them keep their angles.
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
        let kin = self.kinematics(false);
        (0..kin.dof_count()).map(|k| Vec3::from(kin.column(k))).collect()
    }

    /// World length of each link and of the effector offset, in the current pose.
    ///
    /// Entry `i` is the distance between the origins of frames `i` and `i + 1`; the last entry
    /// is the effector's distance from the last frame's origin.
    #[must_use]
    pub fn link_lengths(&self) -> Vec<f32> {
        let kin = self.kinematics(false);
        let mut out: Vec<f32> = (0..self.links.len()).map(|i| kin.link_length(i)).collect();
        out.push(kin.effector_offset_length());
        out
    }

    /// The reach: how far the effector can get from the pivot of the first joint that has a
    /// free angle that can move (not locked by an infinite stiffness): the sum of the world
    /// lengths of the links after it, plus the effector offset. Zero when no joint is free. It
    /// is the reach a solve reports and scales its defaults by.
    #[must_use]
    pub fn reach(&self) -> f32 {
        self.kinematics(true).reach(self, &mut Vec::new()).0
    }

    /// Kinematics of the current pose, with every free angle as an unknown, or with
    /// `movable_only` those a solve takes (a finite stiffness).
    fn kinematics(&self, movable_only: bool) -> Kinematics {
        let mut kin = Kinematics::default();
        let unknowns = |_, link: &Link| {
            let j = &link.joint;
            let finite = Vec3A::from(j.stiffness).cmplt(Vec3A::INFINITY).bitmask() as u8;
            let mask = if movable_only { finite } else { 0b111 };
            Ok::<_, core::convert::Infallible>(Dof::from_bits(j.dof.bits() & mask))
        };
        let Ok(()) = kin.prepare(self, false, unknowns);
        // Relative to the base's origin, as a solve works: lengths and columns do not depend on
        // where the chain stands, and f32 keeps its precision there.
        kin.recenter();
        kin.forward();
        kin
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

/// One factor of a prepared link's Euler product.
#[derive(Clone, Copy, Debug, Default)]
struct Factor {
    /// The coordinate axis it turns about: 0 = X, 1 = Y, 2 = Z.
    axis: u8,
    /// Which of the joint's three angles drives it.
    angle: u8,
    /// Whether that angle is an unknown; `slot` is then its index in [`Kinematics::theta`].
    free: bool,
    /// Index into the sine and cosine tables.
    slot: u32,
}

/// Per-link data of a prepared chain: what the forward pass needs, copied out of the joint once
/// per solve.
#[derive(Clone, Copy, Debug, Default)]
struct LinkState {
    /// The joint's translation.
    translation: Vec3A,
    /// `rest · frame` as a matrix, where the Euler factors start.
    rest: Mat3A,
    /// `frame⁻¹`, applied after the Euler factors.
    post: Mat3A,
    /// The joint's uniform scale (similarity path).
    scale: f32,
    /// Whether `rest · frame` is the identity.
    rest_identity: bool,
    /// Whether `frame` is not the identity.
    has_post: bool,
    /// Whether the link is walked in reverse.
    reversed: bool,
    /// Number of factors in use: locked angles at zero are left out.
    factor_count: u8,
    /// Whether the factors are three unknowns about X, Y then Z in consecutive slots (a ball
    /// joint in the default order): the forward pass unrolls them.
    ball_xyz: bool,
    /// The Euler factors, in product order.
    factors: [Factor; 3],
}

/// Per-link state of the general path (any scale, mirroring).
#[derive(Clone, Copy, Debug, Default)]
struct GeneralLink {
    /// The joint; its free angles are filled in from `theta` on each forward pass.
    joint: Joint,
    /// World linear map of the frame the joint's axes live in (its parent frame).
    axis_frame: Mat3A,
    /// The joint's Euler axes in the axis frame.
    axes: [Vec3A; 3],
    /// Linear part of the link transform.
    lin: Mat3A,
    /// Vector from the joint's pivot to the effector, in the axis frame.
    to_effector: Vec3A,
    /// +1 for a forward link, -1 for a reversed one (the body turns the other way about it).
    sign: f32,
}

/// Forward kinematics and the Jacobian of a chain, over a flat vector of unknown angles.
///
/// [`prepare`](Self::prepare) copies what the passes need out of the chain once per solve: the
/// unknown angles go to [`theta`](Self::theta), every other angle becomes a constant (left out when
/// it is zero). Each forward pass then evaluates all sines and cosines in one SIMD sweep over
/// `theta` and walks the links without touching the chain; [`write_angles`](Self::write_angles)
/// puts the result back.
///
/// Two paths compute the same Jacobian. When every frame is a similarity (rotation and positive
/// uniform scale, the usual case even for a glTF armature scaled ×0.01) the columns are the
/// textbook `â_world × (p − p_pivot)`, with the Euler axes read off as columns of the partial
/// rotation products and no backward pass. Otherwise (non-uniform scale, mirroring) the general
/// `L·(a × d)` form with a backward pass is used.
#[derive(Clone, Debug, Default)]
pub(crate) struct Kinematics {
    /// The unknown angles, in link order then angle order, then zeros up to a multiple of 4.
    pub theta: Vec<f32>,
    /// Link of each unknown.
    dof_link: Vec<u32>,
    /// Angle index (0, 1, 2) of each unknown.
    dof_angle: Vec<u8>,
    /// `dof_link` padded with zeros like `theta`.
    pivot_of: Vec<u32>,
    /// Angles that are not unknowns and not zero (their factors are constant).
    constants: Vec<f32>,
    /// Whether `prepare` clamped a free angle that is not an unknown (locked by an infinite
    /// stiffness) into its limits: the chain's copy of it is then out of its limits.
    pub constants_clamped: bool,
    /// Sines and cosines: of `theta` (padded to a multiple of 4), then of `constants`.
    sin: Vec<f32>,
    cos: Vec<f32>,
    /// Similarity path: world axis of each unknown, times the link's sign, over the world scale.
    axes: Vec<Vec3A>,
    links: Vec<LinkState>,
    general: Vec<GeneralLink>,
    /// World position of each link's pivot.
    pivots: Vec<Vec3A>,
    /// World position of the origin of the frame after each link.
    origins: Vec<Vec3A>,
    /// Whether the similarity path is used.
    pub similarity: bool,
    /// Whether every joint's scale is uniform (the similarity path, given a similarity base).
    uniform_links: bool,
    /// The chain's base frame and effector offset.
    base: Affine3A,
    effector_local: Vec3A,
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
fn rotate_columns(m: &mut Mat3A, axis: u8, s: f32, c: f32) {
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

/// Whether `a` and `b` are the same matrix bit for bit.
#[inline]
fn same_bits(a: Mat3A, b: Mat3A) -> bool {
    let bits = |m: Mat3A| m.to_cols_array().map(f32::to_bits);
    bits(a) == bits(b)
}

/// Whether `m` is a rotation times a positive uniform scale; returns that scale.
pub(crate) fn similarity_scale(m: Mat3A) -> Option<f32> {
    let s2 = m.x_axis.length_squared();
    (s2 > 0.0 && is_similarity(m) && m.determinant() > 0.0).then(|| s2.sqrt())
}

/// Whether `m` is a rotation or a mirroring times a uniform scale (within 1e-5 relative).
pub(crate) fn is_similarity(m: Mat3A) -> bool {
    let (x, y, z) = (m.x_axis, m.y_axis, m.z_axis);
    let s2 = x.length_squared();
    let tol = 1e-5 * s2;
    let uniform = (y.length_squared() - s2).abs() <= tol && (z.length_squared() - s2).abs() <= tol;
    let orthogonal = x.dot(y).abs() <= tol && x.dot(z).abs() <= tol && y.dot(z).abs() <= tol;
    uniform && orthogonal
}

pub(crate) fn uniform_scale(s: Vec3) -> bool {
    s.x > 0.0 && (s.y - s.x).abs() <= 1e-6 * s.x && (s.z - s.x).abs() <= 1e-6 * s.x
}

impl Kinematics {
    /// Copies the chain in, once per solve. `unknowns(index, link)` says which of the link's
    /// angles are unknowns (in [`theta`](Self::theta), link order then angle order), or stops
    /// with an error; all other angles are constants. With `clamp`, free angles (unknown or not)
    /// start clamped to their limits.
    pub fn prepare<E>(
        &mut self,
        chain: &Chain,
        clamp: bool,
        mut unknowns: impl FnMut(usize, &Link) -> Result<Dof, E>,
    ) -> Result<(), E> {
        let base_scale = similarity_scale(chain.base.matrix3);
        self.base = chain.base;
        self.effector_local = Vec3A::from(chain.effector);
        self.base_inv_scale = base_scale.map_or(1.0, f32::recip);
        self.uniform_links = chain.links.iter().all(|l| uniform_scale(l.joint.scale));
        self.similarity = base_scale.is_some() && self.uniform_links;
        // Sized for the most unknowns there can be and written by index (cheaper than pushes);
        // cut to length below. `theta` past the last unknown stays zero.
        let most = 3 * chain.links.len() + 4;
        self.theta.clear();
        self.theta.resize(most, 0.0);
        self.dof_link.resize(most, 0);
        self.dof_angle.resize(most, 0);
        let mut n = 0;
        self.links.resize(chain.links.len(), LinkState::default());
        self.general.clear();
        self.constants.clear();
        self.constants_clamped = false;
        for (i, link) in chain.links.iter().enumerate() {
            let unknown = unknowns(i, link)?;
            let j = &link.joint;
            let mut angles = if Vec3A::from(j.angles).abs().cmpgt(Vec3A::splat(super::joint::WOUND)).any() {
                super::joint::unwound(Vec3A::from(j.angles)).into()
            } else {
                j.angles
            };
            if clamp && !j.dof.is_none() {
                let free = BVec3A::new(j.dof.has(0), j.dof.has(1), j.dof.has(2));
                let a = Vec3A::from(angles);
                let clamped = Vec3A::select(free, start_angles(j, true), a);
                self.constants_clamped |= clamped.cmpne(a).bitmask() & !u32::from(unknown.bits()) != 0;
                angles = clamped.into();
            }
            let identity_frame = j.frame == glam::Quat::IDENTITY;
            let rest = if identity_frame { j.rest } else { j.rest * j.frame };
            let rest_identity = rest == glam::Quat::IDENTITY;
            // Filled in place (the state is large: building it on the stack costs a copy).
            let state = &mut self.links[i];
            state.translation = Vec3A::from(j.translation);
            if !rest_identity {
                state.rest = Mat3A::from_quat(rest);
            }
            if !identity_frame {
                state.post = Mat3A::from_quat(j.frame.conjugate());
            }
            state.scale = j.scale.x;
            state.rest_identity = rest_identity;
            state.has_post = !identity_frame;
            state.reversed = link.direction == LinkDirection::Reversed;
            state.factor_count = 0;
            // Unknowns in angle order (the solver's order), whatever the factor order.
            let mut slots = [None; 3];
            for (angle, slot) in slots.iter_mut().enumerate() {
                if unknown.has(angle) {
                    *slot = Some(n as u32);
                    self.theta[n] = angles[angle];
                    self.dof_link[n] = i as u32;
                    self.dof_angle[n] = angle as u8;
                    n += 1;
                }
            }
            for f in super::joint::euler_factors(j.euler) {
                let (free, slot) = match slots[f.angle] {
                    Some(slot) => (true, slot),
                    // A constant angle: its slot is fixed up below, once the unknowns are counted.
                    None if angles[f.angle] != 0.0 => {
                        self.constants.push(angles[f.angle]);
                        (false, self.constants.len() as u32 - 1)
                    }
                    None => continue,
                };
                state.factors[usize::from(state.factor_count)] =
                    Factor { axis: f.axis as u8, angle: f.angle as u8, free, slot };
                state.factor_count += 1;
            }
            // Three unknowns about X, Y, Z in turn, in consecutive slots.
            state.ball_xyz = j.euler == glam::EulerRot::XYZ && unknown == Dof::XYZ;
            if !self.similarity {
                let mut joint = *j;
                joint.angles = angles;
                self.general.push(GeneralLink { joint, ..GeneralLink::default() });
            }
        }
        let padded = n.div_ceil(4) * 4;
        // Zeros up to a multiple of 4: the sine and cosine sweep runs on whole SIMD lanes.
        self.theta.truncate(padded);
        self.dof_link.truncate(n);
        self.dof_angle.truncate(n);
        let constants = self.constants.len();
        self.sin.clear();
        self.sin.resize(padded + constants, 0.0);
        self.cos.clear();
        self.cos.resize(padded + constants, 1.0);
        for (c, &angle) in self.constants.iter().enumerate() {
            (self.sin[padded + c], self.cos[padded + c]) = super::joint::fast_sin_cos(angle);
        }
        if constants > 0 {
            for state in &mut self.links {
                for f in &mut state.factors[..usize::from(state.factor_count)] {
                    if !f.free {
                        f.slot += padded as u32;
                    }
                }
            }
        }
        // Padded like `theta` for `columns_by_four`: zero axes, pivots of link 0.
        self.axes.clear();
        self.axes.resize(padded, Vec3A::ZERO);
        self.pivot_of.clear();
        self.pivot_of.extend_from_slice(&self.dof_link);
        self.pivot_of.resize(padded, 0);
        self.pivots.resize(chain.links.len(), Vec3A::ZERO);
        self.origins.resize(chain.links.len(), Vec3A::ZERO);
        Ok(())
    }

    /// Takes `base` as the base of the prepared chain, unless that would change the path (a
    /// base that is not a similarity on the similarity path, or the other way round): then
    /// returns `false` and changes nothing.
    pub fn rebase(&mut self, base: &Affine3A) -> bool {
        // The usual case: the base has only moved (or not at all), and the scale and path it
        // gave are still right.
        if same_bits(base.matrix3, self.base.matrix3) {
            self.base.translation = base.translation;
            return true;
        }
        let base_scale = similarity_scale(base.matrix3);
        if (base_scale.is_some() && self.uniform_links) != self.similarity {
            return false;
        }
        self.base = *base;
        self.base_inv_scale = base_scale.map_or(1.0, f32::recip);
        true
    }

    /// Moves the base's translation out of the kinematics and returns it: from here on the
    /// forward pass works relative to the base's origin, where f32 keeps its precision however
    /// far the chain stands from the world's origin (10 km away, f32 positions are 1 mm apart).
    pub fn recenter(&mut self) -> Vec3A {
        core::mem::replace(&mut self.base.translation, Vec3A::ZERO)
    }

    /// Copies the start pose of `chain`, a chain with the prepared joints (see
    /// [`same_joints`]), into [`theta`](Self::theta) as [`prepare`](Self::prepare) does
    /// (clamped into the limits with `clamp`). `unknown` is the bitmask of each link's unknowns.
    pub fn restart(&mut self, chain: &Chain, unknown: &[u8], clamp: bool) {
        let mut k = 0;
        for (link, &unknown) in chain.links.iter().zip(unknown) {
            if unknown == 0 {
                continue;
            }
            for (axis, start) in start_angles(&link.joint, clamp).to_array().into_iter().enumerate() {
                if unknown & 1 << axis != 0 {
                    self.theta[k] = start;
                    k += 1;
                }
            }
        }
    }

    /// Number of links.
    pub fn links_len(&self) -> usize {
        self.links.len()
    }

    /// Fills the lanes' sine and cosine tables with the constants (the same in every lane).
    pub fn lane_tables(&self, lanes: &mut LaneKinematics) {
        lanes.sin.clear();
        lanes.sin.extend(self.sin.iter().map(|&s| Vec4::splat(s)));
        lanes.cos.clear();
        lanes.cos.extend(self.cos.iter().map(|&c| Vec4::splat(c)));
        lanes.base = M3x4::splat(self.base.matrix3);
        lanes.base_translation = V3x4::splat(self.base.translation);
        lanes.base_inv_scale = Vec4::splat(self.base_inv_scale);
    }

    /// [`forward_similarity`](Self::forward_similarity) in four lanes, one solve each: the same
    /// operations in the same order, from the lanes' `theta`, to the lanes' axes, pivots and
    /// effector. Only for the similarity path.
    pub fn forward_lanes(&self, lanes: &mut LaneKinematics) {
        for ((&t, s), c) in lanes.theta.iter().zip(&mut lanes.sin).zip(&mut lanes.cos) {
            (*s, *c) = super::joint::fast_sin_cos4(t);
        }
        let (sin, cos) = (&lanes.sin, &lanes.cos);
        // Column by column: a copy of the whole matrix (144 bytes) becomes a call to `memcpy`.
        let [x, y, z] = &lanes.base.cols;
        let mut m = M3x4 {
            cols: [
                V3x4 { x: x.x, y: x.y, z: x.z },
                V3x4 { x: y.x, y: y.y, z: y.z },
                V3x4 { x: z.x, y: z.y, z: z.z },
            ],
        };
        let mut t = lanes.base_translation;
        let mut inv_s = lanes.base_inv_scale;
        for (state, pivot) in self.links.iter().zip(&mut lanes.pivots) {
            let factors = &state.factors[..usize::from(state.factor_count)];
            if state.reversed {
                *pivot = t;
                // The running frame is turned in place (it is large: copies cost).
                let p = &mut m;
                if state.scale != 1.0 {
                    *p = p.scale(state.scale.recip());
                }
                inv_s *= state.scale;
                if state.has_post {
                    *p = p.mul_mat(state.post.transpose());
                }
                for f in factors.iter().rev() {
                    let slot = f.slot as usize;
                    p.rotate_columns(f.axis, -sin[slot], cos[slot]);
                    if f.free {
                        lanes.axes[slot] = p.cols[usize::from(f.axis)].scale(-inv_s);
                    }
                }
                if !state.rest_identity {
                    *p = p.mul_mat(state.rest.transpose());
                }
                t = t.sub(p.mul_vec(state.translation));
            } else {
                t = t.add(m.mul_vec(state.translation));
                *pivot = t;
                let p = &mut m;
                if !state.rest_identity {
                    *p = p.mul_mat(state.rest);
                }
                let inv = inv_s;
                if state.ball_xyz {
                    // The common ball joint, unrolled as in the single pass.
                    let k = factors[0].slot as usize;
                    let (s, c, axes) = (&sin[k..k + 3], &cos[k..k + 3], &mut lanes.axes[k..k + 3]);
                    axes[0] = p.cols[0].scale(inv);
                    p.rotate_columns(0, s[0], c[0]);
                    axes[1] = p.cols[1].scale(inv);
                    p.rotate_columns(1, s[1], c[1]);
                    axes[2] = p.cols[2].scale(inv);
                    p.rotate_columns(2, s[2], c[2]);
                } else {
                    for f in factors {
                        let slot = f.slot as usize;
                        if f.free {
                            lanes.axes[slot] = p.cols[usize::from(f.axis)].scale(inv);
                        }
                        p.rotate_columns(f.axis, sin[slot], cos[slot]);
                    }
                }
                if state.has_post {
                    *p = p.mul_mat(state.post);
                }
                if state.scale != 1.0 {
                    *p = p.scale(state.scale);
                    inv_s /= state.scale;
                }
            }
        }
        lanes.effector = m.mul_vec(self.effector_local).add(t);
    }

    /// [`columns`](Self::columns) in four lanes, after [`forward_lanes`](Self::forward_lanes).
    pub fn columns_lanes(&self, lanes: &LaneKinematics, out: &mut [V3x4]) {
        let mut last_link = u32::MAX;
        let mut lever = V3x4::ZERO;
        for ((col, axis), &link) in out.iter_mut().zip(&lanes.axes).zip(&self.dof_link) {
            if link != last_link {
                last_link = link;
                lever = lanes.effector.sub(lanes.pivots[link as usize]);
            }
            *col = axis.cross(lever);
        }
    }

    /// Number of unknowns (`theta` is longer: padded with zeros to a multiple of 4).
    pub fn dof_count(&self) -> usize {
        self.dof_link.len()
    }

    /// Writes unknowns laid out like [`theta`](Self::theta) into the chain's joints. With
    /// `clamp` and a locked angle that `prepare` found out of its limits, every joint's free
    /// angles are first clamped into their limits (as the solve saw them).
    pub fn write_angles(&self, theta: impl IntoIterator<Item = f32>, chain: &mut Chain, clamp: bool) {
        if clamp && self.constants_clamped {
            for link in &mut chain.links {
                link.joint.clamp_to_limits();
            }
        }
        for ((&link, &angle), theta) in self.dof_link.iter().zip(&self.dof_angle).zip(theta) {
            chain.links[link as usize].joint.angles[usize::from(angle)] = theta;
        }
    }

    /// Forward pass from `theta`: frames, pivots, axes and the effector's world position.
    pub fn forward(&mut self) {
        if self.similarity {
            self.forward_similarity();
        } else {
            self.forward_general();
        }
    }

    fn forward_similarity(&mut self) {
        super::joint::sin_cos_slices(&self.theta, &mut self.sin, &mut self.cos);
        let (sin, cos) = (&self.sin, &self.cos);
        let mut m = self.base.matrix3;
        let mut t = self.base.translation;
        let mut inv_s = self.base_inv_scale;
        for ((state, pivot), origin) in self.links.iter().zip(&mut self.pivots).zip(&mut self.origins) {
            let factors = &state.factors[..usize::from(state.factor_count)];
            if state.reversed {
                // frame' = frame · S⁻¹ · F · E₃ᵀ·E₂ᵀ·E₁ᵀ · (rest·F)ᵀ · T(−t)
                *pivot = t;
                let mut p = if state.scale != 1.0 { m * state.scale.recip() } else { m };
                inv_s *= state.scale;
                if state.has_post {
                    p *= state.post.transpose();
                }
                for f in factors.iter().rev() {
                    let slot = f.slot as usize;
                    // Rotation by −θ.
                    rotate_columns(&mut p, f.axis, -sin[slot], cos[slot]);
                    if f.free {
                        self.axes[slot] = p.col(usize::from(f.axis)) * -inv_s;
                    }
                }
                if !state.rest_identity {
                    p *= state.rest.transpose();
                }
                t -= p * state.translation;
                m = p;
            } else {
                t += m * state.translation;
                *pivot = t;
                let mut p = if state.rest_identity { m } else { m * state.rest };
                if state.ball_xyz {
                    // The common ball joint, unrolled: three free angles about X, Y, Z in turn.
                    let k = factors[0].slot as usize;
                    let (s, c, axes) = (&sin[k..k + 3], &cos[k..k + 3], &mut self.axes[k..k + 3]);
                    axes[0] = p.x_axis * inv_s;
                    rotate_columns(&mut p, 0, s[0], c[0]);
                    axes[1] = p.y_axis * inv_s;
                    rotate_columns(&mut p, 1, s[1], c[1]);
                    axes[2] = p.z_axis * inv_s;
                    rotate_columns(&mut p, 2, s[2], c[2]);
                } else {
                    for f in factors {
                        let slot = f.slot as usize;
                        if f.free {
                            self.axes[slot] = p.col(usize::from(f.axis)) * inv_s;
                        }
                        rotate_columns(&mut p, f.axis, sin[slot], cos[slot]);
                    }
                }
                if state.has_post {
                    p *= state.post;
                }
                if state.scale != 1.0 {
                    p *= state.scale;
                    inv_s /= state.scale;
                }
                m = p;
            }
            *origin = t;
        }
        self.end = Affine3A { matrix3: m, translation: t };
        self.effector = self.end.transform_point3a(self.effector_local);
    }

    fn forward_general(&mut self) {
        let mut frame = self.base;
        for (((state, g), pivot), origin) in
            self.links.iter().zip(&mut self.general).zip(&mut self.pivots).zip(&mut self.origins)
        {
            for f in &state.factors[..usize::from(state.factor_count)] {
                if f.free {
                    g.joint.angles[usize::from(f.angle)] = self.theta[f.slot as usize];
                }
            }
            let joint = &g.joint;
            let (rotation, axes) = joint.rotation_and_axes();
            g.axes = axes;
            let t = state.translation;
            if state.reversed {
                // (T·R·S)⁻¹ = S⁻¹·Rᵀ·T(-t)
                let rt = Mat3A::from_quat(rotation.conjugate());
                let inv_s = Vec3A::from(joint.scale).recip();
                let lin = Mat3A::from_cols(rt.x_axis * inv_s, rt.y_axis * inv_s, rt.z_axis * inv_s);
                *pivot = frame.translation;
                g.lin = lin;
                frame.translation -= frame.matrix3 * (lin * t);
                frame.matrix3 *= lin;
                g.axis_frame = frame.matrix3;
                g.sign = -1.0;
            } else {
                let lin = Joint::linear(rotation, joint.scale);
                g.axis_frame = frame.matrix3;
                g.lin = lin;
                frame.translation += frame.matrix3 * t;
                frame.matrix3 *= lin;
                *pivot = frame.translation;
                g.sign = 1.0;
            }
            *origin = frame.translation;
        }
        self.end = frame;
        self.effector = frame.transform_point3a(self.effector_local);
        // The vector from each joint's pivot to the effector, in the joint's axis frame.
        let mut e = self.effector_local;
        for (state, g) in self.links.iter().zip(&mut self.general).rev() {
            let t = state.translation;
            if state.reversed {
                let d = e - t;
                g.to_effector = d;
                e = g.lin * d;
            } else {
                let u = g.lin * e;
                g.to_effector = u;
                e = t + u;
            }
        }
    }

    /// The Jacobian after [`forward`](Self::forward), four unknowns at a time: lane `l` of
    /// chunk `j` is the derivative of the effector's world position with respect to
    /// `theta[4j + l]` (zero past the last unknown).
    #[inline]
    pub fn columns_by_four<'a>(&self, out: impl Iterator<Item = &'a mut V3x4>) {
        if !self.similarity {
            for (j, out) in out.enumerate() {
                let column = |l: usize| self.column(4 * j + l);
                let n = self.dof_link.len().min(4 * j + 4) - 4 * j;
                *out =
                    V3x4::from_lanes(core::array::from_fn(|l| if l < n { column(l) } else { Vec3A::ZERO }));
            }
            return;
        }
        // `â × (p − pivot)`, four columns at a time. The padding has zero axes: zero columns.
        let column = |axis: &Vec3A, link: &u32| axis.cross(self.effector - self.pivots[*link as usize]);
        let (axes, links) = (self.axes.as_chunks::<4>().0, self.pivot_of.as_chunks::<4>().0);
        for ((axes, links), out) in axes.iter().zip(links).zip(out) {
            *out = V3x4::from_lanes(core::array::from_fn(|l| column(&axes[l], &links[l])));
        }
    }

    /// Jacobian column of unknown `k` (after [`forward`](Self::forward)).
    pub fn column(&self, k: usize) -> Vec3A {
        let link = self.dof_link[k] as usize;
        if self.similarity {
            self.axes[k].cross(self.effector - self.pivots[link])
        } else {
            let g = &self.general[link];
            g.axis_frame * (g.axes[usize::from(self.dof_angle[k])].cross(g.to_effector) * g.sign)
        }
    }

    /// World position of link `i`'s pivot.
    pub fn pivot(&self, i: usize) -> Vec3A {
        self.pivots[i]
    }

    /// World length of link `i`: the distance between the origins of frames `i` and `i + 1`.
    pub fn link_length(&self, i: usize) -> f32 {
        let before = if i == 0 { self.base.translation } else { self.origins[i - 1] };
        self.origins[i].distance(before)
    }

    /// World length of the effector offset.
    pub fn effector_offset_length(&self) -> f32 {
        (self.end.matrix3 * self.effector_local).length()
    }

    /// Reach: the length of the chain between the pivot of the first joint with an unknown and
    /// the effector.
    ///
    /// Returns `(reach, index of the first link with an unknown)`. `below` receives, for each
    /// frame `f` in `0..=links.len()`, the length of the chain from the origin of frame `f` to the
    /// effector; [`pivot_frame`] says which frame a link's pivot is.
    pub fn reach(&self, chain: &Chain, below: &mut Vec<f32>) -> (f32, Option<usize>) {
        let n = chain.links.len();
        // (Every entry is written below.)
        below.resize(n + 1, 0.0);
        let mut acc = self.effector_offset_length();
        below[n] = acc;
        for i in (0..n).rev() {
            acc += self.link_length(i);
            below[i] = acc;
        }
        // The first link with an unknown: a free angle locked by an infinite stiffness cannot
        // turn, so the chain above it is not part of the reach.
        let first = self.dof_link.first().map(|&link| link as usize);
        let reach = first.map_or(0.0, |i| below[pivot_frame(&chain.links[i], i)]);
        (reach, first)
    }
}

/// A joint's angles as a solve starts from them: clamped into its limits with `clamp` (only
/// the free angles are used), and whole turns taken off an angle beyond ±[`WOUND`](super::joint::WOUND).
#[inline]
pub(crate) fn start_angles(joint: &Joint, clamp: bool) -> Vec3A {
    use super::joint::{WOUND, unwound_within};
    let a = Vec3A::from(joint.angles);
    if !clamp {
        return if a.abs().cmpgt(Vec3A::splat(WOUND)).any() { super::joint::unwound(a) } else { a };
    }
    let (min, max) = (Vec3A::from(joint.min), Vec3A::from(joint.max));
    let a = a.max(min).min(max);
    if a.abs().cmpgt(Vec3A::splat(WOUND)).any() {
        // Unwound within the limits: the same rotation, still inside them.
        Vec3A::new(
            unwound_within(a.x, min.x, max.x),
            unwound_within(a.y, min.y, max.y),
            unwound_within(a.z, min.z, max.z),
        )
    } else {
        a
    }
}

/// Whether `chain` has the joints of `rig`, a chain prepared with `unknown` (the bitmask of each
/// link's unknowns): bit for bit the same links and effector and the same angles except the
/// unknowns, which must be finite. The bases are not compared.
pub(crate) fn same_joints(chain: &Chain, rig: &Chain, unknown: &[u8]) -> bool {
    // The bits that differ, or-ed together: one branch per link.
    let v = |a: Vec3, b: Vec3| {
        (a.x.to_bits() ^ b.x.to_bits()) | (a.y.to_bits() ^ b.y.to_bits()) | (a.z.to_bits() ^ b.z.to_bits())
    };
    let q = |a: glam::Quat, b: glam::Quat| {
        u32::from(a.to_array().map(f32::to_bits) != b.to_array().map(f32::to_bits))
    };
    chain.links.len() == rig.links.len()
        && chain.links.len() == unknown.len()
        && v(chain.effector, rig.effector) == 0
        // The bone lengths first: they tell most other rigs apart cheaply.
        && chain.links.iter().zip(&rig.links).all(|(a, b)| v(a.joint.translation, b.joint.translation) == 0)
        && chain.links.iter().zip(&rig.links).zip(unknown).all(|((a, b), &unknown)| {
            let (ja, jb) = (&a.joint, &b.joint);
            let mut differ = v(ja.scale, jb.scale)
                | v(ja.min, jb.min)
                | v(ja.max, jb.max)
                | v(ja.stiffness, jb.stiffness)
                | q(ja.rest, jb.rest)
                | q(ja.frame, jb.frame);
            let mut finite = true;
            for axis in 0..3 {
                let (x, y) = (ja.angles[axis].to_bits(), jb.angles[axis].to_bits());
                if unknown & 1 << axis != 0 {
                    finite &= x & 0x7f80_0000 != 0x7f80_0000;
                } else {
                    differ |= x ^ y;
                }
            }
            differ == 0 && finite && a.direction == b.direction && ja.euler == jb.euler && ja.dof == jb.dof
        })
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
