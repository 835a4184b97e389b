//! Joints: degrees of freedom, Euler orders, limits and the local transform.

use core::ops::{BitAnd, BitOr, BitOrAssign, Not};

use glam::{Affine3A, EulerRot, Mat3A, Quat, Vec3, Vec3A};

/// Which of a joint's three Euler angles the solver may change.
///
/// Bit `i` frees angle `i` of the joint's [`EulerRot`] (the `x`, `y`, `z` fields of
/// [`Joint::angles`]). With the default [`EulerRot::XYZ`] order and no axis
/// [`frame`](Joint::frame) these are rotations about the joint's rest-frame X, Y and Z axes,
/// hence the names (with a frame, about the frame's axes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Dof(u8);

impl Dof {
    /// No free angle: the joint is rigid.
    pub const NONE: Self = Self(0);
    /// The first angle (`angles.x`).
    pub const X: Self = Self(1);
    /// The second angle (`angles.y`).
    pub const Y: Self = Self(2);
    /// The third angle (`angles.z`).
    pub const Z: Self = Self(4);
    /// First and second angles.
    pub const XY: Self = Self(3);
    /// First and third angles.
    pub const XZ: Self = Self(5);
    /// Second and third angles.
    pub const YZ: Self = Self(6);
    /// All three angles: a ball joint.
    pub const XYZ: Self = Self(7);

    /// Builds a mask from three flags, one per Euler angle.
    #[must_use]
    pub const fn from_flags(x: bool, y: bool, z: bool) -> Self {
        Self(x as u8 | (y as u8) << 1 | (z as u8) << 2)
    }

    /// The raw bits (bit 0 = first angle).
    #[must_use]
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// Builds a mask from raw bits; bits above the third are ignored.
    #[must_use]
    pub const fn from_bits(bits: u8) -> Self {
        Self(bits & 7)
    }

    /// Whether Euler angle `axis` (0, 1 or 2) is free.
    #[must_use]
    pub const fn has(self, axis: usize) -> bool {
        axis < 3 && self.0 & (1 << axis) != 0
    }

    /// Number of free angles (0 to 3).
    #[must_use]
    pub const fn count(self) -> usize {
        self.0.count_ones() as usize
    }

    /// Whether no angle is free.
    #[must_use]
    pub const fn is_none(self) -> bool {
        self.0 == 0
    }
}

impl BitOr for Dof {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

impl BitOrAssign for Dof {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}

impl BitAnd for Dof {
    type Output = Self;
    fn bitand(self, rhs: Self) -> Self {
        Self(self.0 & rhs.0)
    }
}

impl Not for Dof {
    type Output = Self;
    fn not(self) -> Self {
        Self(!self.0 & 7)
    }
}

/// All 24 of glam's Euler orders: the six Tait-Bryan and six proper orders, intrinsic then
/// extrinsic.
pub const ALL_EULER_ORDERS: [EulerRot; 24] = [
    EulerRot::XYZ,
    EulerRot::XZY,
    EulerRot::YXZ,
    EulerRot::YZX,
    EulerRot::ZXY,
    EulerRot::ZYX,
    EulerRot::XYX,
    EulerRot::XZX,
    EulerRot::YXY,
    EulerRot::YZY,
    EulerRot::ZXZ,
    EulerRot::ZYZ,
    EulerRot::XYZEx,
    EulerRot::XZYEx,
    EulerRot::YXZEx,
    EulerRot::YZXEx,
    EulerRot::ZXYEx,
    EulerRot::ZYXEx,
    EulerRot::XYXEx,
    EulerRot::XZXEx,
    EulerRot::YXYEx,
    EulerRot::YZYEx,
    EulerRot::ZXZEx,
    EulerRot::ZYZEx,
];

/// One factor of an Euler product: rotation about unit axis `axis` (0 = X, 1 = Y, 2 = Z) by
/// angle number `angle` (an index into [`Joint::angles`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EulerFactor {
    /// The coordinate axis the factor rotates about: 0 = X, 1 = Y, 2 = Z.
    pub axis: usize,
    /// Which of the three angles drives it.
    pub angle: usize,
}

/// The three factors of `Quat::from_euler(order, a, b, c)` as a left-to-right product.
///
/// glam's intrinsic orders (`XYZ`, `XYX`, ...) multiply the factors in the order they are named,
/// each driven by the angle in the same position; the extrinsic ones (`XYZEx`, ...) multiply
/// them in reverse. A unit test checks this table against glam for all 24 orders.
#[must_use]
pub const fn euler_factors(order: EulerRot) -> [EulerFactor; 3] {
    use EulerRot as E;
    const X: usize = 0;
    const Y: usize = 1;
    const Z: usize = 2;
    let (axes, extrinsic) = match order {
        E::XYZ => ([X, Y, Z], false),
        E::XZY => ([X, Z, Y], false),
        E::YXZ => ([Y, X, Z], false),
        E::YZX => ([Y, Z, X], false),
        E::ZXY => ([Z, X, Y], false),
        E::ZYX => ([Z, Y, X], false),
        E::XYX => ([X, Y, X], false),
        E::XZX => ([X, Z, X], false),
        E::YXY => ([Y, X, Y], false),
        E::YZY => ([Y, Z, Y], false),
        E::ZXZ => ([Z, X, Z], false),
        E::ZYZ => ([Z, Y, Z], false),
        E::XYZEx => ([X, Y, Z], true),
        E::XZYEx => ([X, Z, Y], true),
        E::YXZEx => ([Y, X, Z], true),
        E::YZXEx => ([Y, Z, X], true),
        E::ZXYEx => ([Z, X, Y], true),
        E::ZYXEx => ([Z, Y, X], true),
        E::XYXEx => ([X, Y, X], true),
        E::XZXEx => ([X, Z, X], true),
        E::YXYEx => ([Y, X, Y], true),
        E::YZYEx => ([Y, Z, Y], true),
        E::ZXZEx => ([Z, X, Z], true),
        E::ZYZEx => ([Z, Y, Z], true),
    };
    if extrinsic {
        [
            EulerFactor { axis: axes[2], angle: 2 },
            EulerFactor { axis: axes[1], angle: 1 },
            EulerFactor { axis: axes[0], angle: 0 },
        ]
    } else {
        [
            EulerFactor { axis: axes[0], angle: 0 },
            EulerFactor { axis: axes[1], angle: 1 },
            EulerFactor { axis: axes[2], angle: 2 },
        ]
    }
}

/// π/2 split into parts with trailing zero bits, so `q·PIO2_A` is exact (Cephes' DP1..DP3).
const PIO2_A: f32 = 1.570_312_5;
const PIO2_B: f32 = 4.837_513e-4;
const PIO2_C: f32 = 7.549_79e-8;
/// Cephes' minimax coefficients of `sin r = r + r·z·(S0 + z·(S1 + z·S2))` and
/// `cos r = 1 − z/2 + z²·(C0 + z·(C1 + z·C2))`, `z = r²`, on [-π/4, π/4].
const S0: f32 = -1.666_665_5e-1;
const S1: f32 = 8.332_161e-3;
const S2: f32 = -1.951_529_6e-4;
const C0: f32 = 4.166_664_6e-2;
const C1: f32 = -1.388_731_6e-3;
const C2: f32 = 2.443_315_7e-5;

/// `(sin x, cos x)` to within 2.5e-7 for `|x| ≤ 10⁴`, several times faster than the libm
/// calls (largest error against f64 over 2·10⁶ points: 7.7e-8). Beyond 10⁴ the reduction by
/// π/2 alone would lose its exactness, so such angles are unwound first (below).
///
/// Cody-Waite reduction by multiples of π/2, then the Cephes minimax polynomials on
/// [-π/4, π/4]. The solver evaluates three of these per joint per iteration, which made
/// trigonometry the largest single cost of an iteration with `f32::sin_cos`.
///
/// An angle beyond ±[`WOUND`] has its whole turns taken off first (in f64), so any finite angle
/// gives a finite sine and cosine, within 2.5e-7 of the exact ones (of the f32 angle) up to
/// 1e9 rad, as the tests check (beyond about 1e16 f64's rounded 2π makes them meaningless; see
/// `unwind`).
#[inline]
#[must_use]
pub fn fast_sin_cos(x: f32) -> (f32, f32) {
    const FRAC_2_PI: f32 = core::f32::consts::FRAC_2_PI;
    let x = if x.abs() > WOUND { unwind(x) } else { x };
    // Round to nearest without `f32::round` (a libm call on baseline x86-64).
    let q = (x * FRAC_2_PI + 0.5f32.copysign(x)) as i32 as f32;
    let r = ((x - q * PIO2_A) - q * PIO2_B) - q * PIO2_C;
    let z = r * r;
    let s = ((S2 * z + S1) * z + S0) * z * r + r;
    let c = ((C2 * z + C1) * z + C0) * z * z - 0.5 * z + 1.0;
    match (q as i32) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// [`fast_sin_cos`] of three angles at once: the reduction and both polynomials run as SIMD
/// lanes; only the quadrant fix-up is per lane.
#[inline]
#[must_use]
pub fn fast_sin_cos3(x: Vec3) -> (Vec3, Vec3) {
    use glam::Vec4;
    // (Turns taken off beyond ±WOUND, as in `fast_sin_cos`.)
    let x = if x.abs().cmpgt(Vec3::splat(WOUND)).any() { unwound(x.into()).into() } else { x };
    let v = Vec4::from((x, 0.0));
    let half = Vec4::splat(0.5).copysign(v);
    let scaled = v * core::f32::consts::FRAC_2_PI + half;
    let qi = [scaled.x as i32, scaled.y as i32, scaled.z as i32];
    let q = Vec4::new(qi[0] as f32, qi[1] as f32, qi[2] as f32, 0.0);
    let (sp, cp) = sin_cos_reduced4(v, q);
    let mut sin = Vec3::ZERO;
    let mut cos = Vec3::ZERO;
    for i in 0..3 {
        let (s, c) = (sp[i], cp[i]);
        (sin[i], cos[i]) = match qi[i] & 3 {
            0 => (s, c),
            1 => (c, -s),
            2 => (-s, -c),
            _ => (-c, s),
        };
    }
    (sin, cos)
}

/// The SIMD core shared by [`fast_sin_cos3`] and [`fast_sin_cos4`]: with `q` the nearest whole
/// number of quarter turns in `x`, the Cody-Waite reduction `r = x − q·π/2` and the Cephes
/// polynomials `(sin r, cos r)` (the quadrant fix-up is the caller's).
#[inline]
fn sin_cos_reduced4(x: glam::Vec4, q: glam::Vec4) -> (glam::Vec4, glam::Vec4) {
    // The same reduction and polynomials as `fast_sin_cos`, four lanes at a time.
    let r = ((x - q * PIO2_A) - q * PIO2_B) - q * PIO2_C;
    let z = r * r;
    let sp = ((z * S2 + S1) * z + S0) * z * r + r;
    let cp = ((z * C2 + C1) * z + C0) * z * z - z * 0.5 + 1.0;
    (sp, cp)
}

/// Beyond this many radians (about 1,600 turns) an angle has its whole turns taken off before
/// its sine and cosine are taken ([`fast_sin_cos`], [`fast_sin_cos3`]; a solve's start angles
/// likewise): the reduction by π/2 is exact only within about ±10⁴, and an f32 that large has
/// lost most of its fraction of a turn anyway.
pub const WOUND: f32 = 1.0e4;

/// What [`Joint::axis_fault`] finds wrong with a free angle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum AxisFault {
    /// Its limits leave no angle to solve for.
    Limits,
    /// Its stiffness is not positive.
    Stiffness,
}

/// `x` less its whole turns, computed in f64, within a turn of zero (`[−π, π]` before the
/// rounding to f32); NaN for an infinite `x`. The remainder by f64's 2π is exact (an f64 `%`),
/// so any finite `x` comes out within a turn; as a rotation it is `x`'s to about `|x|·4e-17`
/// rad (f64's 2π is off by 2.4e-16): within 1e-7 up to 1e9 (the remainder's rounding to f32
/// adds up to 1.2e-7), but meaningless by 1e16, where an f32 angle keeps no fraction of a turn
/// anyway.
#[cold]
pub(crate) fn unwind(x: f32) -> f32 {
    use core::f64::consts::{PI, TAU};
    let r = f64::from(x) % TAU;
    let r = if r > PI {
        r - TAU
    } else if r < -PI {
        r + TAU
    } else {
        r
    };
    r as f32
}

/// [`unwind`] of each angle beyond ±[`WOUND`].
pub(crate) fn unwound(a: Vec3A) -> Vec3A {
    let one = |x: f32| if x.abs() > WOUND { unwind(x) } else { x };
    Vec3A::new(one(a.x), one(a.y), one(a.z))
}

/// `x` (within `[lo, hi]`) less whole turns when it is beyond ±[`WOUND`]: the same rotation
/// within the same limits, as near zero as they allow (limits that lie wholly beyond `WOUND`
/// keep it out there; a one-sided `[0, ∞)` takes `unwind(x)` plus a turn if that is negative).
#[inline]
pub(crate) fn unwound_within(x: f32, lo: f32, hi: f32) -> f32 {
    if x.abs() > WOUND { unwind_within(x, lo, hi) } else { x }
}

#[cold]
fn unwind_within(x: f32, lo: f32, hi: f32) -> f32 {
    use core::f64::consts::TAU;
    let u = f64::from(unwind(x));
    let y = if u < f64::from(lo) {
        u + ((f64::from(lo) - u) / TAU).ceil() * TAU
    } else if u > f64::from(hi) {
        u - ((u - f64::from(hi)) / TAU).ceil() * TAU
    } else {
        u
    };
    let y = y as f32;
    if (lo..=hi).contains(&y) { y } else { x }
}

/// [`fast_sin_cos`] of four angles, entirely in SIMD lanes: the rounding and the quadrant
/// fix-up are done with float arithmetic and selects instead of a conversion and a branch per
/// lane (random angles make those branches unpredictable).
///
/// Rounds the quadrant to nearest even where [`fast_sin_cos`] rounds half away from zero, so
/// the two can differ by rounding at exact multiples of π/4; both are within 2.5e-7 of the exact
/// values (tested on [-1000, 1000]). NaN and infinities give NaN. Unlike the others it does
/// not unwind angles beyond ±[`WOUND`] (it is the solver's inner loop, whose angles start
/// unwound and move by capped steps): keep `|x|` below 10⁴.
#[inline]
#[must_use]
pub fn fast_sin_cos4(x: glam::Vec4) -> (glam::Vec4, glam::Vec4) {
    use glam::Vec4;
    // Adding and subtracting 1.5·2²³ rounds to a whole number (to nearest, for |v| < 2²²).
    const ROUND: f32 = 12_582_912.0;
    let q = (x * core::f32::consts::FRAC_2_PI + ROUND) - ROUND;
    let (sp, cp) = sin_cos_reduced4(x, q);
    // The quadrant q mod 4 from f = q/4 − round(q/4): 0, 0.25, ±0.5, −0.25 for q ≡ 0, 1, 2, 3.
    let quarter = q * 0.25;
    let f = quarter - ((quarter + ROUND) - ROUND);
    let a = f.abs();
    // f is exactly 0, ±0.25 or ±0.5 (NaN for a non-finite x).
    let odd = a.cmpeq(Vec4::splat(0.25));
    let (s, c) = (Vec4::select(odd, cp, sp), Vec4::select(odd, sp, cp));
    let sin = Vec4::select(f.cmplt(Vec4::splat(-0.125)) | f.cmpgt(Vec4::splat(0.375)), -s, s);
    let cos = Vec4::select(f.cmpgt(Vec4::splat(0.125)) | f.cmplt(Vec4::splat(-0.375)), -c, c);
    (sin, cos)
}

/// [`fast_sin_cos4`] over a slice, four angles at a time: `sin[i], cos[i]` of `x[i]`.
///
/// # Panics
/// If `sin` or `cos` is shorter than `x`.
#[inline]
pub fn sin_cos_slices(x: &[f32], sin: &mut [f32], cos: &mut [f32]) {
    use glam::Vec4;
    let n = x.len();
    let (sin, cos) = (&mut sin[..n], &mut cos[..n]);
    let mut xs = x.chunks_exact(4);
    let mut ss = sin.chunks_exact_mut(4);
    let mut cs = cos.chunks_exact_mut(4);
    for ((x, s), c) in (&mut xs).zip(&mut ss).zip(&mut cs) {
        let (sv, cv) = fast_sin_cos4(Vec4::from_slice(x));
        sv.write_to_slice(s);
        cv.write_to_slice(c);
    }
    let rest = xs.remainder();
    if !rest.is_empty() {
        let k = rest.len();
        let mut buf = [0.0; 4];
        buf[..k].copy_from_slice(rest);
        let (sv, cv) = fast_sin_cos4(Vec4::from_array(buf));
        ss.into_remainder().copy_from_slice(&sv.to_array()[..k]);
        cs.into_remainder().copy_from_slice(&cv.to_array()[..k]);
    }
}

/// Rotation about coordinate axis `axis` by `angle` radians (the tests' reference for the
/// factor table).
#[cfg(test)]
fn axis_rotation(axis: usize, angle: f32) -> Quat {
    let (s, c) = fast_sin_cos(angle * 0.5);
    half_angle_rotation(axis, s, c)
}

/// Rotation about coordinate axis `axis` from the sine and cosine of half its angle.
#[inline]
fn half_angle_rotation(axis: usize, sin_half: f32, cos_half: f32) -> Quat {
    match axis {
        0 => Quat::from_xyzw(sin_half, 0.0, 0.0, cos_half),
        1 => Quat::from_xyzw(0.0, sin_half, 0.0, cos_half),
        _ => Quat::from_xyzw(0.0, 0.0, sin_half, cos_half),
    }
}

/// Column `axis` of the rotation matrix of unit quaternion `q`: `q * unit_axis`.
#[inline]
pub(crate) fn rotated_unit(q: Quat, axis: usize) -> Vec3A {
    let (x, y, z, w) = (q.x, q.y, q.z, q.w);
    match axis {
        0 => Vec3A::new(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        1 => Vec3A::new(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        _ => Vec3A::new(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    }
}

/// A joint of a kinematic chain, with its place in the parent's frame and its IK state.
///
/// Its local transform is, as for a Bevy `Transform`,
/// `translate(translation) · rotate(rest · F · Quat::from_euler(euler, a.x, a.y, a.z) · F⁻¹) · scale(scale)`
/// where `a` = [`angles`](Self::angles) and `F` = [`frame`](Self::frame) (the identity unless set).
/// Angles are radians, relative to the rest rotation.
///
/// The axis frame `F` says which directions the Euler angles turn about without changing the rest
/// pose: with `F` turning X onto a direction `h` (in the rest frame), angle `x` is a hinge about
/// `h`. This is the Acclaim ASF `C · R · C⁻¹` convention, and what rig presets use to put an elbow's
/// hinge on the limb's bend axis whatever the exporter's local axes are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Joint {
    /// Position of the joint's pivot in its parent's frame (the parent's local units).
    pub translation: Vec3,
    /// Rotation when every angle is zero, in the parent's frame.
    pub rest: Quat,
    /// Orientation of the frame the Euler angles turn about, relative to the rest frame
    /// (identity: the rest frame's own X, Y and Z axes).
    pub frame: Quat,
    /// Local scale, applied before the rotation (like `Transform::scale`).
    pub scale: Vec3,
    /// Order of the Euler product; angle `i` of [`angles`](Self::angles) is its `i`-th angle.
    pub euler: EulerRot,
    /// Which angles the solver may change. Angles that are not free are never changed.
    pub dof: Dof,
    /// Lower bound per angle, radians. `-inf` for none.
    pub min: Vec3,
    /// Upper bound per angle, radians. `+inf` for none.
    pub max: Vec3,
    /// Resistance per angle (default 1): the solver moves an angle of stiffness `s` as if it
    /// were `s` times as costly. Larger values make a spine move less than an arm.
    pub stiffness: Vec3,
    /// Current Euler angles, radians, relative to [`rest`](Self::rest).
    pub angles: Vec3,
}

impl Default for Joint {
    fn default() -> Self {
        Self::fixed(Vec3::ZERO)
    }
}

impl Joint {
    /// Default stiffness of every angle.
    pub const DEFAULT_STIFFNESS: Vec3 = Vec3::ONE;

    /// A joint with the given free angles, no limits, identity rest rotation and unit scale.
    #[must_use]
    pub const fn new(translation: Vec3, dof: Dof) -> Self {
        Self {
            translation,
            rest: Quat::IDENTITY,
            frame: Quat::IDENTITY,
            scale: Vec3::ONE,
            euler: EulerRot::XYZ,
            dof,
            min: Vec3::NEG_INFINITY,
            max: Vec3::INFINITY,
            stiffness: Self::DEFAULT_STIFFNESS,
            angles: Vec3::ZERO,
        }
    }

    /// A rigid joint (no free angle).
    #[must_use]
    pub const fn fixed(translation: Vec3) -> Self {
        Self::new(translation, Dof::NONE)
    }

    /// Sets the angle limits (radians, relative to the rest rotation).
    #[must_use]
    pub const fn with_limits(mut self, min: Vec3, max: Vec3) -> Self {
        self.min = min;
        self.max = max;
        self
    }

    /// Sets the rest rotation.
    #[must_use]
    pub const fn with_rest(mut self, rest: Quat) -> Self {
        self.rest = rest;
        self
    }

    /// Sets the axis frame (see the type's docs).
    #[must_use]
    pub const fn with_frame(mut self, frame: Quat) -> Self {
        self.frame = frame;
        self
    }

    /// Sets the local scale.
    #[must_use]
    pub const fn with_scale(mut self, scale: Vec3) -> Self {
        self.scale = scale;
        self
    }

    /// Sets the Euler order.
    #[must_use]
    pub const fn with_euler(mut self, euler: EulerRot) -> Self {
        self.euler = euler;
        self
    }

    /// Sets the per-angle stiffness.
    #[must_use]
    pub const fn with_stiffness(mut self, stiffness: Vec3) -> Self {
        self.stiffness = stiffness;
        self
    }

    /// Sets the current angles.
    #[must_use]
    pub const fn with_angles(mut self, angles: Vec3) -> Self {
        self.angles = angles;
        self
    }

    /// The local rotation `rest · frame · Quat::from_euler(euler, angles.x, angles.y, angles.z) · frame⁻¹`.
    ///
    /// Computed as the product of the three factors with [`fast_sin_cos`], exactly as the
    /// solver does, so it agrees with glam's `from_euler` to about 1e-7.
    #[must_use]
    pub fn rotation(&self) -> Quat {
        let identity_frame = self.frame == Quat::IDENTITY;
        let mut q = if identity_frame { self.rest } else { self.rest * self.frame };
        // Half angles, all three in one SIMD pass (lane for lane equal to `fast_sin_cos`).
        let (sin, cos) = fast_sin_cos3(self.angles * 0.5);
        for f in euler_factors(self.euler) {
            if self.angles[f.angle] != 0.0 {
                q *= half_angle_rotation(f.axis, sin[f.angle], cos[f.angle]);
            }
        }
        if identity_frame { q } else { q * self.frame.conjugate() }
    }

    /// The Euler rotation `Quat::from_euler(euler, a.x, a.y, a.z)` that gives the local rotation
    /// `local`: `frame⁻¹ · rest⁻¹ · local · frame`. Convert it to angles with `to_euler`.
    #[must_use]
    pub fn euler_part(&self, local: Quat) -> Quat {
        self.frame.conjugate() * self.rest.conjugate() * local * self.frame
    }

    /// The local transform (parent frame ← joint frame).
    #[must_use]
    pub fn local_transform(&self) -> Affine3A {
        Affine3A::from_scale_rotation_translation(self.scale, self.rotation(), self.translation)
    }

    /// Whether the translation, rest rotation, axis frame, scale and angles are finite (the
    /// limits and the stiffness may be infinite: they are checked per free angle when solved).
    #[must_use]
    pub fn is_finite(&self) -> bool {
        use glam::Vec4;
        // `x · 0` is 0 for a finite x and NaN otherwise: one SIMD test for all 16 values.
        let zero = |v: Vec4| v * 0.0;
        let sum = zero(Vec4::from((self.translation, 0.0)))
            + zero(Vec4::from(self.rest))
            + zero(Vec4::from(self.frame))
            + zero(Vec4::from((self.scale, 0.0)))
            + zero(Vec4::from((self.angles, 0.0)));
        sum.cmpeq(Vec4::ZERO).all()
    }

    /// What makes angle `axis`, if free, unfit to solve: its limits (NaN fails every comparison;
    /// `min > max`, `min = +∞` or `max = −∞` leave no angle, and limits wholly beyond
    /// ±[`WOUND`] none that f32 can step) or its stiffness (not positive). The full-body solver
    /// checks its movable joints with it, the plugin the bones a pin would make movable.
    pub(crate) fn axis_fault(&self, axis: usize) -> Option<AxisFault> {
        let (lo, hi) = (self.min[axis], self.max[axis]);
        if !(lo <= hi && lo <= WOUND && hi >= -WOUND) {
            Some(AxisFault::Limits)
        } else if !(self.stiffness[axis] > 0.0) {
            Some(AxisFault::Stiffness)
        } else {
            None
        }
    }

    /// Clamps `angles` to the limits on free angles; locked angles are left as they are, and so
    /// is an angle whose limits are invalid (`min > max` or NaN: the solvers report those).
    pub fn clamp_to_limits(&mut self) {
        for axis in 0..3 {
            let (min, max) = (self.min[axis], self.max[axis]);
            if self.dof.has(axis) && min <= max {
                self.angles[axis] = self.angles[axis].clamp(min, max);
            }
        }
    }

    /// The local rotation and the world-independent Euler axes, in one go.
    ///
    /// Returns the local rotation and, for each of the three angles, the unit axis it turns
    /// about, expressed in the parent's frame: the rest frame turned by the Euler factors that
    /// stand to its left in the product.
    #[inline]
    pub(crate) fn rotation_and_axes(&self) -> (Quat, [Vec3A; 3]) {
        // The arithmetic of `rotation`, step for step (the same rotation to the bit), with the
        // axes read off on the way.
        let identity_frame = self.frame == Quat::IDENTITY;
        let mut q = if identity_frame { self.rest } else { self.rest * self.frame };
        let (sin, cos) = fast_sin_cos3(self.angles * 0.5);
        let mut axes = [Vec3A::ZERO; 3];
        for f in euler_factors(self.euler) {
            axes[f.angle] = rotated_unit(q, f.axis);
            if self.angles[f.angle] != 0.0 {
                q *= half_angle_rotation(f.axis, sin[f.angle], cos[f.angle]);
            }
        }
        (if identity_frame { q } else { q * self.frame.conjugate() }, axes)
    }

    /// The linear part of the local transform: rotation matrix times scale.
    #[inline]
    pub(crate) fn linear(rotation: Quat, scale: Vec3) -> Mat3A {
        let m = Mat3A::from_quat(rotation);
        Mat3A::from_cols(m.x_axis * scale.x, m.y_axis * scale.y, m.z_axis * scale.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_table_matches_glam_for_all_orders() {
        let angles = [0.3_f32, -1.1, 0.7];
        for order in ALL_EULER_ORDERS {
            let expected = Quat::from_euler(order, angles[0], angles[1], angles[2]);
            let mut q = Quat::IDENTITY;
            for f in euler_factors(order) {
                q *= axis_rotation(f.axis, angles[f.angle]);
            }
            assert!(
                q.dot(expected).abs() > 1.0 - 1e-6,
                "factor table wrong for {order:?}: {q:?} vs {expected:?}"
            );
        }
    }

    #[test]
    fn fast_sin_cos_is_accurate() {
        let mut worst = 0.0f32;
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            let (s, c) = fast_sin_cos(x);
            let (s0, c0) = f64::from(x).sin_cos();
            worst = worst.max((f64::from(s) - s0).abs() as f32).max((f64::from(c) - c0).abs() as f32);
        }
        assert!(worst < 2.5e-7, "fast_sin_cos error {worst} on [-20, 20]");
        // Wound angles, up to 1e9: against the exact sine of the f32 angle itself.
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut wound = 0.0f32;
        for _ in 0..100_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 40) as f64 / (1u64 << 24) as f64;
            let x = 10f64.powf(4.0 + 5.0 * u) as f32 * if state & 1 == 0 { 1.0 } else { -1.0 };
            let (s, c) = fast_sin_cos(x);
            let (s0, c0) = f64::from(x).sin_cos();
            wound = wound.max((f64::from(s) - s0).abs() as f32).max((f64::from(c) - c0).abs() as f32);
        }
        assert!(wound < 2.5e-7, "fast_sin_cos error {wound} on ±[1e4, 1e9]");
        let (s, c) = fast_sin_cos(f32::NAN);
        assert!(s.is_nan() && c.is_nan(), "NaN stays NaN");
        for i in -2000..=2000 {
            let x = Vec3::new(i as f32 * 1e-2, i as f32 * -7e-3, i as f32 * 3e-3);
            let (s3, c3) = fast_sin_cos3(x);
            for k in 0..3 {
                let (s, c) = fast_sin_cos(x[k]);
                assert!(s3[k] == s && c3[k] == c, "fast_sin_cos3 lane {k} differs at {x}");
            }
        }
    }

    #[test]
    fn sin_cos_slices_match_fast_sin_cos() {
        let x: Vec<f32> = (0..=4003)
            .map(|i| -20.0 + i as f32 * 0.01)
            .chain((0..=2001).map(|i| -1000.0 + i as f32 * 0.999_7))
            .chain([0.0, -0.0, 1e-30])
            .collect();
        let mut sin = vec![0.0; x.len()];
        let mut cos = vec![0.0; x.len()];
        sin_cos_slices(&x, &mut sin, &mut cos);
        let mut worst = 0.0f32;
        for ((&x, &s), &c) in x.iter().zip(&sin).zip(&cos) {
            worst = worst.max((s - x.sin()).abs()).max((c - x.cos()).abs());
            let (s1, c1) = fast_sin_cos(x);
            worst = worst.max((s - s1).abs()).max((c - c1).abs());
        }
        assert!(worst < 2.5e-7, "sin_cos_slices error {worst} on [-1000, 1000]");
        let (s, c) = fast_sin_cos4(glam::Vec4::splat(f32::NAN));
        assert!(s.is_nan_mask().all() && c.is_nan_mask().all(), "NaN in, NaN out");
    }

    #[test]
    fn rotation_matches_glam_from_euler() {
        for order in ALL_EULER_ORDERS {
            let joint = Joint::new(Vec3::ZERO, Dof::XYZ)
                .with_rest(Quat::from_rotation_z(0.3))
                .with_euler(order)
                .with_angles(Vec3::new(1.2, -0.4, 2.9));
            let glam = joint.rest * Quat::from_euler(order, 1.2, -0.4, 2.9);
            assert!(joint.rotation().dot(glam).abs() > 1.0 - 1e-6, "{order:?} differs from glam");
        }
    }

    #[test]
    fn rotation_and_axes_agree_with_rotation() {
        // Each axis is the angular velocity (in the parent frame) of a unit rate of its angle:
        // checked against central differences of the rotation, for the six orders, with and
        // without an axis frame.
        let orders =
            [EulerRot::XYZ, EulerRot::XZY, EulerRot::YXZ, EulerRot::YZX, EulerRot::ZXY, EulerRot::ZYX];
        for order in orders {
            for frame in [Quat::IDENTITY, Quat::from_euler(EulerRot::XYZ, 0.3, -0.7, 0.2)] {
                let joint = Joint::new(Vec3::X, Dof::XYZ)
                    .with_rest(Quat::from_rotation_y(0.4))
                    .with_frame(frame)
                    .with_euler(order)
                    .with_angles(Vec3::new(0.2, -0.5, 1.3));
                let (q, axes) = joint.rotation_and_axes();
                assert_eq!(q, joint.rotation(), "{order:?}: the same rotation to the bit");
                for (i, axis) in axes.iter().enumerate() {
                    let h = 1e-3;
                    let mut plus = joint;
                    plus.angles[i] += h;
                    let mut minus = joint;
                    minus.angles[i] -= h;
                    let turn = plus.rotation() * minus.rotation().inverse();
                    let (fd_axis, angle) = turn.to_axis_angle();
                    let fd = fd_axis * (angle / (2.0 * h));
                    assert!(
                        (Vec3::from(*axis) - fd).length() < 1e-3,
                        "{order:?}, frame {frame}, angle {i}: axis {axis} vs finite difference {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn rotated_unit_is_matrix_column() {
        let q = Quat::from_euler(EulerRot::XYZ, 0.3, 0.9, -0.4);
        let m = Mat3A::from_quat(q);
        for axis in 0..3 {
            assert!((rotated_unit(q, axis) - m.col(axis)).length() < 1e-6, "column {axis} differs");
        }
    }

    #[test]
    fn dof_bits() {
        assert_eq!(Dof::X | Dof::Y, Dof::XY, "X | Y is XY");
        assert_eq!(Dof::XYZ.count(), 3, "XYZ frees three angles");
        assert!(Dof::XZ.has(2) && !Dof::XZ.has(1), "XZ frees x and z only");
        assert_eq!(!Dof::X, Dof::YZ, "complement of X is YZ");
        assert_eq!(Dof::from_flags(true, false, true), Dof::XZ, "flags build masks");
    }
}
