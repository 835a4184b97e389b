//! The 3×3 linear algebra behind every least-squares step.
//!
//! A position task has three rows, so `A = J·W·Jᵀ` is a symmetric positive semi-definite 3×3
//! matrix whatever the number of joints. Its eigen-decomposition `A = U·diag(σ²)·Uᵀ` gives the
//! singular values `σ` and left singular vectors `U` of `J·W^½`; the right singular vectors are
//! never formed, they are `W^½·Jᵀ·uᵢ / σᵢ`. The chain solver sums `A` in `f32` (its columns are
//! f32; an eigenvalue below about 10⁻⁷ of the largest is then rounding, which the
//! pseudo-inverse's threshold and SDLS's damping keep out of the step) and hands it over with
//! [`Sym3::from_cols_f32`]; everything here works in `f64` from there on, except
//! [`solve_damped_f32`]: the damped solve of
//! a well-conditioned system, on the path of every damped least-squares iteration, where the
//! conversions and the wider arithmetic were a tenth of the iteration on a short chain.

use glam::{DMat3, DVec3, Vec3A};

/// Solves `(A + damping·I)·y = r` in `f32` SIMD lanes, for a symmetric `A` given by its columns,
/// through the adjugate (the inverse's rows are cross products of the columns).
///
/// Only for well-conditioned systems: the caller keeps `damping` at least 1e-4 of `A`'s trace
/// (the condition number is then below 10⁴, and `f32` loses at most about 1e-3 of `y`), and uses
/// [`Sym3`] in `f64` otherwise. Returns `None` when the determinant is not positive or `y` is not
/// finite.
#[must_use]
#[inline]
pub fn solve_damped_f32(cols: [Vec3A; 3], damping: f32, r: Vec3A) -> Option<Vec3A> {
    let c0 = cols[0] + Vec3A::X * damping;
    let c1 = cols[1] + Vec3A::Y * damping;
    let c2 = cols[2] + Vec3A::Z * damping;
    let (r0, r1, r2) = (c1.cross(c2), c2.cross(c0), c0.cross(c1));
    let det = c0.dot(r0);
    if !(det > 0.0) {
        return None;
    }
    let y = Vec3A::new(r0.dot(r), r1.dot(r), r2.dot(r)) / det;
    y.is_finite().then_some(y)
}

/// What [`Sym3::sdls_split`] tells of a selectively damped least-squares step.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum SdlsSplit {
    /// No direction is clamped: the step is this, `A⁻¹·e`.
    Unclamped(DVec3),
    /// No direction but the lowest is clamped: the step is `rest + u·s`, `s` being `along`
    /// clamped as SDLS clamps the direction `u` of eigenvalue `lambda`.
    Lowest {
        /// `A⁻¹·e` less its part along `u`: the other directions' part of the step, unclamped.
        rest: DVec3,
        /// The lowest unit eigenvector of `A`.
        u: DVec3,
        /// The lowest eigenvalue of `A`.
        lambda: f64,
        /// `u·A⁻¹·e = (u·e)/lambda`: the step along `u` before the clamp.
        along: f64,
    },
    /// The bounds cannot tell: SDLS needs the full eigen-decomposition.
    Unknown,
}

/// Symmetric 3×3 matrix stored as its six distinct entries.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sym3 {
    /// Entry (0, 0).
    pub xx: f64,
    /// Entry (0, 1) = (1, 0).
    pub xy: f64,
    /// Entry (0, 2) = (2, 0).
    pub xz: f64,
    /// Entry (1, 1).
    pub yy: f64,
    /// Entry (1, 2) = (2, 1).
    pub yz: f64,
    /// Entry (2, 2).
    pub zz: f64,
}

impl Sym3 {
    /// The zero matrix.
    pub const ZERO: Self = Self { xx: 0.0, xy: 0.0, xz: 0.0, yy: 0.0, yz: 0.0, zz: 0.0 };

    /// Adds `w · c·cᵀ`.
    #[inline]
    pub fn add_outer(&mut self, c: [f32; 3], w: f32) {
        let (x, y, z) = (c[0] * w, c[1] * w, c[2] * w);
        self.xx += f64::from(x * c[0]);
        self.xy += f64::from(x * c[1]);
        self.xz += f64::from(x * c[2]);
        self.yy += f64::from(y * c[1]);
        self.yz += f64::from(y * c[2]);
        self.zz += f64::from(z * c[2]);
    }

    /// From the three columns of a symmetric matrix accumulated in `f32` (only the upper
    /// triangle is read).
    #[must_use]
    pub fn from_cols_f32(x: Vec3A, y: Vec3A, z: Vec3A) -> Self {
        Self {
            xx: x.x.into(),
            xy: y.x.into(),
            xz: z.x.into(),
            yy: y.y.into(),
            yz: z.y.into(),
            zz: z.z.into(),
        }
    }

    /// As a full matrix.
    #[must_use]
    pub fn to_mat(self) -> DMat3 {
        DMat3::from_cols(
            DVec3::new(self.xx, self.xy, self.xz),
            DVec3::new(self.xy, self.yy, self.yz),
            DVec3::new(self.xz, self.yz, self.zz),
        )
    }

    /// Matrix-vector product.
    #[must_use]
    pub fn mul_vec(self, v: DVec3) -> DVec3 {
        DVec3::new(
            self.xx * v.x + self.xy * v.y + self.xz * v.z,
            self.xy * v.x + self.yy * v.y + self.yz * v.z,
            self.xz * v.x + self.yz * v.y + self.zz * v.z,
        )
    }

    /// Trace.
    #[must_use]
    pub fn trace(self) -> f64 {
        self.xx + self.yy + self.zz
    }

    /// Solves `(self + damping·I)·y = r` by Cholesky factorisation.
    ///
    /// Returns `None` when the damped matrix is not positive definite (a zero matrix with no
    /// damping, or non-finite input).
    #[must_use]
    pub fn solve_damped(self, damping: f64, r: DVec3) -> Option<DVec3> {
        let a00 = self.xx + damping;
        let a11 = self.yy + damping;
        let a22 = self.zz + damping;
        let l00 = a00.sqrt();
        if !(l00 > 0.0) {
            return None;
        }
        let l10 = self.xy / l00;
        let l20 = self.xz / l00;
        let d11 = a11 - l10 * l10;
        if !(d11 > 0.0) {
            return None;
        }
        let l11 = d11.sqrt();
        let l21 = (self.yz - l20 * l10) / l11;
        let d22 = a22 - l20 * l20 - l21 * l21;
        if !(d22 > 0.0) {
            return None;
        }
        let l22 = d22.sqrt();
        // Forward then back substitution.
        let z0 = r.x / l00;
        let z1 = (r.y - l10 * z0) / l11;
        let z2 = (r.z - l20 * z0 - l21 * z1) / l22;
        let y2 = z2 / l22;
        let y1 = (z1 - l21 * y2) / l11;
        let y0 = (z0 - l10 * y1 - l20 * y2) / l00;
        let y = DVec3::new(y0, y1, y2);
        y.is_finite().then_some(y)
    }

    /// Solves `(self + damping·I)·y = r` by the adjugate: one division, no square root.
    ///
    /// Accurate in `f64` for the damped (well-conditioned) systems of damped least squares;
    /// returns `None` when the determinant is not clearly positive.
    #[must_use]
    pub fn solve_damped_adjugate(self, damping: f64, r: DVec3) -> Option<DVec3> {
        let adjugate = Adjugate::of(self, damping);
        let scale = adjugate.trace;
        if !(adjugate.det > 1e-13 * scale * scale * scale) {
            return self.solve_damped(damping, r);
        }
        adjugate.solve(r)
    }

    /// `A⁻¹·r` when every eigenvalue of `A` is above `cut` times the largest, as a bound shows
    /// without the eigen-decomposition: `A` positive definite (its leading principal minors
    /// positive), and then `λ_min ≥ det / trace²` (the other two are at most the trace) and
    /// `λ_max ≤ trace`. The pseudo-inverse that drops eigenvalues below `cut · λ_max` (and any
    /// not positive) then drops none, and is the inverse. `None` when the bound cannot tell
    /// (the matrix may have an eigenvalue to drop: a negative one from rounding too), or for
    /// input that is not finite.
    #[must_use]
    pub fn solve_if_conditioned(self, cut: f64, r: DVec3) -> Option<DVec3> {
        let adjugate = Adjugate::of(self, 0.0);
        // `c22` is the second leading minor. (A determinant below 1e-13 of the trace cubed,
        // which only a cut below that lets through, is left to the eigen-decomposition, as
        // `solve_damped_adjugate` leaves it to Cholesky.)
        let trace = adjugate.trace;
        let floor = cut.max(1e-13) * trace * trace * trace;
        if !(adjugate.definite_above(self, floor) && cut >= 0.0) {
            return None;
        }
        adjugate.solve(r)
    }

    /// What can be said of selectively damped least squares with `gamma_max` on `A = Ĵ·Ĵᵀ`
    /// (any `Ĵ`) without the full eigen-decomposition: that it clamps no direction, so that its
    /// step is `A⁻¹·e`; or none but the lowest, whose eigenpair this then computes alone;
    /// [`SdlsSplit::Unknown`] when its bounds cannot tell, or for input that is not finite.
    ///
    /// Direction `i` (eigenvalue `σᵢ²`, eigenvector `uᵢ`) is clamped when
    /// `|uᵢ·e|/σᵢ² · maxₖ |ĉₖ·uᵢ|` exceeds `γᵢ = γ_max · min(1, 1/Mᵢ)`, with
    /// `Mᵢ = Σₖ |ĉₖ·uᵢ|·‖ĉₖ‖ / σᵢ²` over the columns `ĉₖ` of `Ĵ`. Since `Σₖ (ĉₖ·uᵢ)² = σᵢ²` and
    /// `Σₖ ‖ĉₖ‖² = tr A`, the largest `|ĉₖ·uᵢ|` is at most `σᵢ` (so at most `√(tr A)`) and
    /// (Cauchy-Schwarz) `Mᵢ ≤ √(tr A)/σᵢ`, so that either way the clamp needs
    /// `|uᵢ·e|/σᵢ² · √(tr A) > γ_max`. With `y = A⁻¹·e`, `uᵢ·e/σᵢ² = uᵢ·y`: no direction is
    /// clamped when `‖y‖·√(tr A) ≤ γ_max` (`Unclamped`: the inverse's step is small). Otherwise,
    /// with `u` the lowest unit eigenvector and `y⊥ = y − u·(u·y)`, the other two directions have
    /// `uᵢ·y = uᵢ·y⊥`, and are unclamped when `‖y⊥‖·√(tr A) ≤ γ_max` (`Lowest`): SDLS's step is
    /// then `y⊥ + u·s`, with `s = u·y` clamped as SDLS clamps that direction (which needs the
    /// columns, so it is the caller's). The lowest eigenvalue is the smallest root of the
    /// characteristic polynomial, by Newton's method from 0 (monotone from below: the
    /// polynomial is convex up to that root), and its eigenvector the longest cross product of
    /// two rows of `A − λ·I`. `Unknown` where `A` is not positive definite (leading minors) with
    /// `det A` above `10⁻⁹·(tr A)³` (which keeps every eigenvalue above `10⁻⁹` of the largest,
    /// where SDLS keeps those above `10⁻¹²`, and the rounding of `y` below the bound's margin of
    /// 0.1%), where the lowest eigenvalue may be within `10⁻³·tr A` of the middle one (the
    /// polynomial's slope there, `(λ₁ − λ)·(λ₂ − λ)`, below `10⁻³·(tr A)²`: its eigenvector is
    /// then not accurate), or where the other directions may be clamped.
    #[must_use]
    pub fn sdls_split(self, e: DVec3, gamma_max: f64) -> SdlsSplit {
        let adjugate = Adjugate::of(self, 0.0);
        let trace = adjugate.trace;
        if !adjugate.definite_above(self, 1e-9 * trace * trace * trace) {
            return SdlsSplit::Unknown;
        }
        let Some(y) = adjugate.solve(e) else {
            return SdlsSplit::Unknown;
        };
        // (A margin of 0.1% for the rounding of the bound.)
        let bound = 0.999 * gamma_max;
        let bound2 = bound * bound;
        if y.length_squared() * trace <= bound2 {
            return SdlsSplit::Unclamped(y);
        }
        // c(λ) = det − minors·λ + tr·λ² − λ³ is decreasing and convex on [0, λ_min] (its slope
        // is −(minors − 2·tr·λ + 3·λ²)): Newton's method from 0 climbs to λ_min, its first step
        // to det/minors. It converges quadratically, with an error after a step of δ below
        // δ²·tr/((λ₂ − λ)·(λ₁ − λ)) (λ₁, λ₂ the others): once δ is 10⁻⁹·λ, with the gap checked
        // below, what is left is under 10⁻¹²·λ.
        let (det, minors) = (adjugate.det, adjugate.cof[0] + adjugate.cof[3] + adjugate.cof[5]);
        let (mut lambda, mut slope) = (0.0, minors);
        let mut converged = false;
        for _ in 0..16 {
            let c = det - lambda * (minors - lambda * (trace - lambda));
            slope = minors - lambda * (2.0 * trace - 3.0 * lambda);
            let step = c / slope;
            lambda += step;
            if !(step > 1e-9 * lambda) {
                converged = true;
                break;
            }
        }
        // The slope there is (λ₁ − λ)·(λ₂ − λ), with λ₁ − λ ≤ tr A: at least 10⁻³·(tr A)² keeps
        // the middle eigenvalue 10⁻³·tr A away.
        if !(converged && lambda > 0.0 && slope >= 1e-3 * trace * trace) {
            return SdlsSplit::Unknown;
        }
        let Some(u) = self.simple_eigenvector(lambda) else {
            return SdlsSplit::Unknown;
        };
        let along = u.dot(y);
        let rest = y - u * along;
        if !(rest.length_squared() * trace <= bound2) {
            return SdlsSplit::Unknown;
        }
        SdlsSplit::Lowest { rest, u, lambda, along }
    }

    /// Symmetric eigen-decomposition by cyclic Jacobi rotations.
    ///
    /// Returns eigenvalues in decreasing order and the matching orthonormal eigenvectors.
    /// Jacobi is slower than [`eigen_closed_form`](Self::eigen_closed_form) (which the solver
    /// uses, and which is tested against this); both are accurate to about 10⁻¹⁵ of the
    /// largest eigenvalue.
    #[must_use]
    pub fn eigen(self) -> ([f64; 3], [DVec3; 3]) {
        self.eigen_near([DVec3::X, DVec3::Y, DVec3::Z])
    }

    /// Symmetric eigen-decomposition in closed form, with no loop: the eigenvalue farthest
    /// from the other two by the trigonometric formula for the characteristic cubic (Eberly's
    /// robust non-iterative solver), its eigenvector as the longest cross product of two rows of
    /// `A − λ·I`, and the other two from one Jacobi rotation of `A` in the plane orthogonal to
    /// it.
    ///
    /// Same contract as [`eigen`](Self::eigen): eigenvalues in decreasing order, orthonormal
    /// eigenvectors (a right-handed set). The eigenvalues are accurate to about 10⁻¹⁵ of the
    /// largest in magnitude, repeated ones too (the trigonometric formula alone splits a
    /// repeated pair by about 10⁻⁸: only the far eigenvalue, which it gives to rounding, is
    /// taken from it), so, as with Jacobi, an eigenvalue below about 10⁻¹⁵ of the largest is
    /// rounding. About a third of the time of [`eigen_near`](Self::eigen_near) from a nearby
    /// guess (`cargo bench --bench solver` prints both). A matrix that is not finite gives NaN.
    #[must_use]
    pub fn eigen_closed_form(self) -> ([f64; 3], [DVec3; 3]) {
        let largest = self.xx.abs().max(self.xy.abs()).max(self.xz.abs()).max(self.yy.abs());
        let largest = largest.max(self.yz.abs()).max(self.zz.abs());
        // (`max` passes over a NaN: x·0 is 0 only for a finite x.)
        let finite =
            self.xx * 0.0 + self.xy * 0.0 + self.xz * 0.0 + self.yy * 0.0 + self.yz * 0.0 + self.zz * 0.0
                == 0.0;
        if !(largest > 0.0 && finite) {
            let nan = if finite { 0.0 } else { f64::NAN };
            return ([nan; 3], [DVec3::X, DVec3::Y, DVec3::Z].map(|v| v + nan));
        }
        // Scaled by a power of two so that the largest entry is about 1 (exact, no division):
        // nothing below overflows or underflows.
        let exponent = ((largest.max(f64::MIN_POSITIVE).to_bits() >> 52) as i64 - 1023).clamp(-1022, 1022);
        let pow2 = |k: i64| f64::from_bits(((k + 1023) as u64) << 52);
        let (scale, unscale) = (pow2(-exponent), pow2(exponent));
        let m = Self {
            xx: self.xx * scale,
            xy: self.xy * scale,
            xz: self.xz * scale,
            yy: self.yy * scale,
            yz: self.yz * scale,
            zz: self.zz * scale,
        };
        let off = m.xy * m.xy + m.xz * m.xz + m.yz * m.yz;
        let (far, u_far) = if off == 0.0 {
            // Diagonal: the first axis will do, the plane below holds the other two.
            (m.xx, DVec3::X)
        } else {
            // B = (A − q·I)/p has the eigenvalues 2·cos(φ + 2πk/3), with cos(3φ) = det(B)/2.
            let q = m.trace() / 3.0;
            let (b00, b11, b22) = (m.xx - q, m.yy - q, m.zz - q);
            let p = ((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0).sqrt();
            let c00 = b11 * b22 - m.yz * m.yz;
            let c01 = m.xy * b22 - m.yz * m.xz;
            let c02 = m.xy * m.yz - b11 * m.xz;
            let half_det = ((b00 * c00 - m.xy * c01 + m.xz * c02) / (2.0 * p * p * p)).clamp(-1.0, 1.0);
            let (sin, cos) = (half_det.acos() / 3.0).sin_cos();
            // With det(B) ≥ 0 the highest eigenvalue is the far one, else the lowest, at
            // 2·cos(φ + 2π/3) = −cos φ − √3·sin φ: at least √3·p from the other two either way.
            let beta = if half_det >= 0.0 { 2.0 * cos } else { -cos - SQRT_3 * sin };
            let far = q + p * beta;
            match m.simple_eigenvector(far) {
                Some(u) => (far, u),
                // Only for a matrix within about 10⁻⁵⁰ (relative) of a multiple of I, whose rows of
                // A − λ·I are all too small (or whose p³ underflows, making `far` NaN and the
                // cross products NaN too): Jacobi is accurate there.
                None => return self.eigen(),
            }
        };
        // The other two eigenvectors lie in the plane orthogonal to u_far, spanned by u and
        // v = u_far × u (orthogonal, of the same length n, n² between 1/2 and 1: left
        // unnormalized, the 2×2 matrix of A in that plane is n²·M).
        let (u, n2) = if u_far.x.abs() > u_far.y.abs() {
            (DVec3::new(-u_far.z, 0.0, u_far.x), u_far.x * u_far.x + u_far.z * u_far.z)
        } else {
            (DVec3::new(0.0, u_far.z, -u_far.y), u_far.y * u_far.y + u_far.z * u_far.z)
        };
        let v = u_far.cross(u);
        let (au, av) = (m.mul_vec(u), m.mul_vec(v));
        let (m00, m01, m11) = (u.dot(au), u.dot(av), v.dot(av));
        // M's eigenvalues are mean ± r; the higher one's eigenvector (x, y) in the basis (u, v)
        // from the row of M − (mean + r)·I that has no cancellation.
        let (half, mean) = ((m00 - m11) * 0.5, (m00 + m11) * 0.5);
        let square = half * half + m01 * m01;
        // Where M is within about 10⁻¹⁴⁵ of a multiple of I (its squares underflow, or it is
        // one), any direction of the plane is an eigenvector to far better than rounding.
        // Otherwise x² + y² ≥ r² = `square`: the normalization below cannot underflow.
        let r = square.sqrt();
        let (x, y) = if half >= 0.0 { (half + r, m01) } else { (m01, r - half) };
        let (r, x, y) = if square > 1e-290 { (r, x, y) } else { (0.0, 1.0, 0.0) };
        let u_high = (u * x + v * y) / ((x * x + y * y) * n2).sqrt();
        let inv_n2 = 1.0 / n2;
        let mut pairs = [
            (far * unscale, u_far),
            ((mean + r) * inv_n2 * unscale, u_high),
            ((mean - r) * inv_n2 * unscale, u_far.cross(u_high)),
        ];
        // Sorted by three compare-and-swaps, then made right-handed.
        let swap_if = |pairs: &mut [(f64, DVec3); 3], i: usize, j: usize| {
            if pairs[j].0 > pairs[i].0 {
                pairs.swap(i, j);
            }
        };
        swap_if(&mut pairs, 0, 1);
        swap_if(&mut pairs, 1, 2);
        swap_if(&mut pairs, 0, 1);
        pairs[2].1 = pairs[0].1.cross(pairs[1].1);
        (pairs.map(|p| p.0), pairs.map(|p| p.1))
    }

    /// The unit eigenvector of an eigenvalue `lambda` of multiplicity one: the longest cross
    /// product of two rows of `A − λ·I` (`None` if it is too short to normalize accurately).
    fn simple_eigenvector(self, lambda: f64) -> Option<DVec3> {
        let r0 = DVec3::new(self.xx - lambda, self.xy, self.xz);
        let r1 = DVec3::new(self.xy, self.yy - lambda, self.yz);
        let r2 = DVec3::new(self.xz, self.yz, self.zz - lambda);
        let (c01, c02, c12) = (r0.cross(r1), r0.cross(r2), r1.cross(r2));
        let (d01, d02, d12) = (c01.length_squared(), c02.length_squared(), c12.length_squared());
        let (c, d) = if d01 >= d02 && d01 >= d12 {
            (c01, d01)
        } else if d02 >= d12 {
            (c02, d02)
        } else {
            (c12, d12)
        };
        (d > 1e-200).then(|| c / d.sqrt())
    }

    /// [`eigen`](Self::eigen) started from a guess of the eigenvectors (orthonormal columns),
    /// typically the previous iteration's: the matrix is rotated into that basis first, where it
    /// is nearly diagonal, so one or two Jacobi sweeps usually finish the job.
    #[must_use]
    pub fn eigen_near(self, guess: [DVec3; 3]) -> ([f64; 3], [DVec3; 3]) {
        let m = self.to_mat();
        let mut a = [[0.0; 3]; 3];
        let mv = guess.map(|g| m * g);
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] = guess[i].dot(mv[j]);
            }
        }
        // v[row][col]: column i is eigenvector i.
        let mut v = [[0.0; 3]; 3];
        for i in 0..3 {
            for r in 0..3 {
                v[r][i] = guess[i][r];
            }
        }
        let scale = self.xx.abs() + self.yy.abs() + self.zz.abs();
        for _sweep in 0..16 {
            let off = a[0][1].abs() + a[0][2].abs() + a[1][2].abs();
            if !(off > 1e-15 * scale) {
                break;
            }
            // Each rotation zeroes a[p][q]; `r` is the third index. Only the entries it changes
            // are updated, kept symmetric (the rotation of the whole rows and columns does the
            // same arithmetic three times over).
            for (p, q, r) in [(0, 1, 2), (0, 2, 1), (1, 2, 0)] {
                let apq = a[p][q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                a[p][p] -= t * apq;
                a[q][q] += t * apq;
                a[p][q] = 0.0;
                a[q][p] = 0.0;
                let (arp, arq) = (a[r][p], a[r][q]);
                a[r][p] = c * arp - s * arq;
                a[r][q] = s * arp + c * arq;
                a[p][r] = a[r][p];
                a[q][r] = a[r][q];
                for row in &mut v {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
        let mut order = [0, 1, 2];
        order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
        let values = order.map(|i| a[i][i]);
        let vectors = order.map(|i| DVec3::new(v[0][i], v[1][i], v[2][i]));
        (values, vectors)
    }
}

/// √3.
const SQRT_3: f64 = 1.732_050_807_568_877_2;

/// The adjugate of a symmetric 3×3 matrix `[[a b c] [b d e] [c e f]]` plus `damping·I`: its
/// cofactors (00, 01, 02, 11, 12, 22), determinant and trace.
struct Adjugate {
    cof: [f64; 6],
    det: f64,
    trace: f64,
}

impl Adjugate {
    fn of(m: Sym3, damping: f64) -> Self {
        let (a, b, c) = (m.xx + damping, m.xy, m.xz);
        let (d, e, f) = (m.yy + damping, m.yz, m.zz + damping);
        let cof = [d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b];
        Self { cof, det: a * cof[0] + b * cof[1] + c * cof[2], trace: a + d + f }
    }

    /// Whether `m` (the matrix this is the adjugate of, undamped) is positive definite by its
    /// leading principal minors, with a determinant above `floor`.
    fn definite_above(&self, m: Sym3, floor: f64) -> bool {
        m.xx > 0.0 && self.cof[5] > 0.0 && self.det > floor
    }

    /// `M⁻¹·r`, `None` when not finite.
    fn solve(&self, r: DVec3) -> Option<DVec3> {
        let [c00, c01, c02, c11, c12, c22] = self.cof;
        let inv = 1.0 / self.det;
        let y = DVec3::new(
            (c00 * r.x + c01 * r.y + c02 * r.z) * inv,
            (c01 * r.x + c11 * r.y + c12 * r.z) * inv,
            (c02 * r.x + c12 * r.y + c22 * r.z) * inv,
        );
        y.is_finite().then_some(y)
    }
}

/// Cholesky factorisation `A = L·Lᵀ` of a symmetric positive definite `n×n` matrix stored row
/// major in `a`, in place (the lower triangle receives `L`; the upper triangle is not read).
///
/// Returns `false` when `A` is not positive definite (or not finite). Used by the full-body
/// solver for its `(3m×3m)` systems, `m` the number of goals: a few dozen rows at most.
///
/// # Panics
/// If `a` holds fewer than `n·n` values.
#[must_use]
pub fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    cholesky_columns(a, n, n) == n
}

/// The first `columns` columns of the Cholesky factor of the symmetric `n×n` matrix `a` (row
/// major), in place: every row of `L` in those columns, so that the leading `c×c` block is the
/// factor of `A`'s leading block, and rows `c..n` hold `L₂₁ = A₂₁·L₁₁⁻ᵀ` (the Schur
/// complement of the leading block is `A₂₂ − L₂₁·L₂₁ᵀ`). Only the lower triangle of those
/// columns is read and written: `A₂₂` and the upper triangle are left as they are.
///
/// Returns how many columns were factored: fewer than `columns` when the pivot of the next one
/// is not positive or is NaN, i.e. when that leading block is not positive definite. A NaN in
/// the leading block ends in such a pivot; an infinite pivot, and non-finite values in rows
/// `columns..n`, are not detected (check the results where that matters).
///
/// # Panics
/// If `a` holds fewer than `n·n` values or `columns > n`.
#[must_use]
pub fn cholesky_columns(a: &mut [f64], n: usize, columns: usize) -> usize {
    assert!(a.len() >= n * n, "matrix buffer too small");
    assert!(columns <= n, "more columns than the matrix has");
    for j in 0..columns {
        let (row_j, below) = a[j * n..n * n].split_at_mut(n);
        let d = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if !(d > 0.0) {
            return j;
        }
        let l = d.sqrt();
        row_j[j] = l;
        let inv = 1.0 / l;
        let lj = &row_j[..j];
        for row in below.chunks_exact_mut(n) {
            row[j] = (row[j] - dot(&row[..j], lj)) * inv;
        }
    }
    columns
}

/// Solves `L·Lᵀ·x = b` in place (`b` becomes `x`) with the factor from [`cholesky_in_place`].
///
/// # Panics
/// If `l` holds fewer than `n·n` values or `b` fewer than `n`.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    solve_lower(l, n, n, b);
    solve_lower_transposed(l, n, n, b);
}

/// Solves `L·y = b` in place for the leading `size×size` block of a factor stored row major
/// with `stride` values per row (from [`cholesky_columns`]).
///
/// # Panics
/// If `l` or `b` is too short for `size` rows, or `stride < size`.
pub fn solve_lower(l: &[f64], stride: usize, size: usize, b: &mut [f64]) {
    assert!(stride >= size, "rows overlap: stride {stride} < size {size}");
    for i in 0..size {
        let row = &l[i * stride..i * stride + i + 1];
        b[i] = (b[i] - dot(&row[..i], &b[..i])) / row[i];
    }
}

/// [`solve_lower`] for six right-hand sides at once: `b` holds `size` rows of six values (row
/// major), each column a right-hand side; the six run side by side in every row.
///
/// # Panics
/// If `l` is too short for `size` rows, `b` holds fewer than `6·size` values, or
/// `stride < size`.
pub fn solve_lower_6(l: &[f64], stride: usize, size: usize, b: &mut [f64]) {
    assert!(stride >= size, "rows overlap: stride {stride} < size {size}");
    let rows = &mut b.as_chunks_mut::<6>().0[..size];
    for i in 0..size {
        let (done, rest) = rows.split_at_mut(i);
        let l_row = &l[i * stride..i * stride + i + 1];
        let mut acc = rest[0];
        for (x, &lk) in done.iter().zip(&l_row[..i]) {
            for (a, x) in acc.iter_mut().zip(x) {
                *a -= lk * x;
            }
        }
        let inv = 1.0 / l_row[i];
        rest[0] = acc.map(|a| a * inv);
    }
}

/// Solves `Lᵀ·x = b` in place for the leading `size×size` block of a factor stored row major
/// with `stride` values per row: row by row from the last, each one subtracted from the
/// entries above it (contiguous reads of `L`).
///
/// # Panics
/// If `l` or `b` is too short for `size` rows, or `stride < size`.
pub fn solve_lower_transposed(l: &[f64], stride: usize, size: usize, b: &mut [f64]) {
    assert!(stride >= size, "rows overlap: stride {stride} < size {size}");
    for i in (0..size).rev() {
        let row = &l[i * stride..i * stride + i + 1];
        let x = b[i] / row[i];
        b[i] = x;
        for (bk, lk) in b[..i].iter_mut().zip(&row[..i]) {
            *bk -= lk * x;
        }
    }
}

/// Dot product of two equally long slices, in two independent sums (one SSE2 register of
/// f64: the slices here are short, so a wider unrolling costs more in its tail than it saves).
///
/// # Panics
/// If the lengths differ.
#[must_use]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "dot product of slices of different lengths");
    let mut acc = [0.0f64; 2];
    let (ca, ra) = a.as_chunks::<2>();
    let (cb, rb) = b.as_chunks::<2>();
    for (x, y) in ca.iter().zip(cb) {
        for i in 0..2 {
            acc[i] += x[i] * y[i];
        }
    }
    let tail = ra.first().zip(rb.first()).map_or(0.0, |(x, y)| x * y);
    acc[0] + acc[1] + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_sym(seed: u64) -> Sym3 {
        let mut s = seed;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
        };
        let mut m = Sym3::ZERO;
        for _ in 0..4 {
            let c = [next() as f32, next() as f32, next() as f32];
            m.add_outer(c, 1.0);
        }
        m
    }

    #[test]
    fn eigen_reconstructs_matrix() {
        for seed in 0..200 {
            let m = random_sym(seed);
            let (vals, vecs) = m.eigen();
            assert!(vals[0] >= vals[1] && vals[1] >= vals[2], "eigenvalues must be sorted");
            let mut r = DMat3::ZERO;
            for i in 0..3 {
                let u = vecs[i];
                r += DMat3::from_cols(u * u.x, u * u.y, u * u.z) * vals[i];
                assert!((u.length() - 1.0).abs() < 1e-12, "eigenvector {i} not unit");
            }
            let diff = (r - m.to_mat()).abs().to_cols_array().into_iter().fold(0.0, f64::max);
            assert!(diff < 1e-9 * m.trace().max(1.0), "reconstruction error {diff} at seed {seed}");
        }
    }

    /// The inverse taken when a bound shows no eigenvalue below the cut: it is the
    /// pseudo-inverse from the eigen-decomposition, and it is never taken for a matrix with an
    /// eigenvalue to drop.
    #[test]
    fn the_direct_solve_is_the_pseudo_inverse_where_nothing_is_dropped() {
        let from_eigen = |m: Sym3, cut: f64, r: DVec3| {
            let (vals, vecs) = m.eigen();
            let mut y = DVec3::ZERO;
            for (s2, u) in vals.into_iter().zip(vecs) {
                if s2 > vals[0] * cut && s2 > 0.0 {
                    y += u * (u.dot(r) / s2);
                }
            }
            (y, vals[2] > vals[0] * cut)
        };
        let r = DVec3::new(0.3, -0.7, 0.5);
        let mut taken = 0;
        for seed in 0..300 {
            // Full rank, rank 2 and rank 1 (four, two and one outer products), and one with
            // eigenvalues 1, 1e-2 and 1e-7 of the largest in random directions.
            let mut m = random_sym(seed);
            if seed % 4 == 1 || seed % 4 == 2 {
                let rank = (seed % 4) as usize;
                let full = random_sym(seed + 7);
                m = Sym3::default();
                let (_, vecs) = full.eigen();
                for u in vecs.iter().take(rank) {
                    m.add_outer([u.x as f32, u.y as f32, u.z as f32], 2.0);
                }
            } else if seed % 4 == 3 {
                let (_, u) = random_sym(seed + 11).eigen();
                let mut d = DMat3::ZERO;
                for (u, l) in u.into_iter().zip([1.0, 1e-2, 1e-7]) {
                    d += DMat3::from_cols(u * u.x, u * u.y, u * u.z) * l;
                }
                m = Sym3 {
                    xx: d.x_axis.x,
                    xy: d.y_axis.x,
                    xz: d.z_axis.x,
                    yy: d.y_axis.y,
                    yz: d.z_axis.y,
                    zz: d.z_axis.z,
                };
            }
            for cut in [1e-6, 1e-3] {
                let (want, nothing_dropped) = from_eigen(m, cut, r);
                match m.solve_if_conditioned(cut, r) {
                    Some(y) => {
                        taken += 1;
                        assert!(nothing_dropped, "seed {seed}, cut {cut}: taken with an eigenvalue to drop");
                        let error = (y - want).length() / want.length();
                        assert!(error < 1e-9, "seed {seed}, cut {cut}: {y} vs {want} ({error:e})");
                    }
                    None => assert!(seed % 4 != 0 || cut > 1e-6, "seed {seed}: a random full-rank matrix"),
                }
            }
        }
        assert!(taken >= 75, "the direct solve is the usual case ({taken} of 600)");
        assert_eq!(Sym3::default().solve_if_conditioned(1e-6, r), None, "zero");
        // Indefinite, with a positive determinant (two negative rounding eigenvalues): the
        // pseudo-inverse drops them, even with no threshold.
        let indefinite = Sym3 { xx: 1.0, yy: -1e-6, zz: -1e-6, ..Sym3::default() };
        assert_eq!(indefinite.solve_if_conditioned(0.0, r), None, "indefinite");
        let negative = Sym3 { xx: -1.0, yy: -1.0, zz: 0.5, ..Sym3::default() };
        assert_eq!(negative.solve_if_conditioned(0.0, r), None, "negative definite part");
        let nan = Sym3 { xx: f64::NAN, ..random_sym(1) };
        assert_eq!(nan.solve_if_conditioned(1e-6, r), None, "NaN");
    }

    #[test]
    fn eigen_from_a_guess_agrees() {
        for seed in 0..100 {
            let m = random_sym(seed);
            let (vals, vecs) = m.eigen();
            let near = random_sym(seed + 1000);
            let (_, guess) = near.eigen();
            let (vals2, vecs2) = m.eigen_near(guess);
            for i in 0..3 {
                assert!((vals[i] - vals2[i]).abs() < 1e-9 * m.trace().max(1.0), "eigenvalue {i} differs");
                if vals[0] - vals[2] > 1e-6 {
                    // Distinct eigenvalues: the same vectors up to sign.
                    let gap = (0..3)
                        .filter(|&j| j != i)
                        .map(|j| (vals[i] - vals[j]).abs())
                        .fold(f64::MAX, f64::min);
                    if gap > 1e-3 {
                        assert!(
                            vecs[i].dot(vecs2[i]).abs() > 1.0 - 1e-6,
                            "eigenvector {i} differs at seed {seed}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn eigen_of_rank_one_and_zero() {
        let mut m = Sym3::ZERO;
        let (vals, _) = m.eigen();
        assert_eq!(vals, [0.0; 3], "zero matrix has zero eigenvalues");
        m.add_outer([0.0, 3.0, 4.0], 1.0);
        let (vals, vecs) = m.eigen();
        assert!((vals[0] - 25.0).abs() < 1e-9, "rank-one eigenvalue is |c|^2");
        assert!(vals[1].abs() < 1e-9 && vals[2].abs() < 1e-9, "other eigenvalues vanish");
        assert!((vecs[0].dot(DVec3::new(0.0, 0.6, 0.8)).abs() - 1.0).abs() < 1e-9, "direction of c");
    }

    /// The closed form against Jacobi on random matrices and on the hard cases: repeated and
    /// nearly repeated eigenvalues, rank one and two, graded, diagonal, negative, zero, and
    /// scales from 1e-300 to 1e300, and nearly multiples of I.
    #[test]
    fn the_closed_form_eigen_decomposition_agrees_with_jacobi() {
        let rotation = DMat3::from_quat(glam::DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -1.1, 0.7));
        let rotated = |d: [f64; 3]| {
            let m = rotation * DMat3::from_diagonal(DVec3::from_array(d)) * rotation.transpose();
            Sym3 {
                xx: m.x_axis.x,
                xy: m.y_axis.x,
                xz: m.z_axis.x,
                yy: m.y_axis.y,
                yz: m.z_axis.y,
                zz: m.z_axis.z,
            }
        };
        let mut cases: Vec<Sym3> = (0..2000).map(random_sym).collect();
        for d in [
            [1.0, 1.0, 2.0],
            [1.0, 2.0, 2.0],
            [1.0, 1.0 + 1e-9, 2.0],
            [1.0, 2.0 - 1e-12, 2.0],
            [3.0, 3.0, 3.0],
            [3.0, 3.0 + 1e-13, 3.0 - 1e-13],
            [5.0, 0.0, 0.0],
            [5.0, 2.0, 0.0],
            [1.0, 1e-6, 1e-12],
            [-1.0, 2.0, 0.5],
            [-4.0, -4.0, -1.0],
        ] {
            for scale in [1e-300, 1e-20, 1.0, 1e20, 1e300] {
                cases.push(rotated(d.map(|x| x * scale)));
            }
        }
        cases.push(Sym3 { xx: 2.0, yy: -1.0, zz: 7.0, ..Sym3::ZERO });
        cases.push(Sym3 { xx: 2.0, xy: 1e-200, yy: 2.0, zz: 7.0, ..Sym3::ZERO });
        // Within 1e-60 and 1e-110 of a multiple of I (where the closed form hands over to
        // Jacobi), and within 1e-30 (where it does not).
        for off in [1e-30, 1e-60, 1e-110] {
            cases.push(Sym3 { xx: 1.0, xy: off, xz: 0.3 * off, yy: 1.0, yz: -0.7 * off, zz: 1.0 });
        }
        // A pair within 1e-156 to 1e-170 of a multiple of I in its plane (squares that underflow;
        // a reviewer's cases).
        cases.push(Sym3 { xx: 1.0, yy: 1.0, zz: 1.0, yz: 1e-170, ..Sym3::ZERO });
        for off in [1e-156, 1e-158, 1e-160] {
            cases.push(Sym3 { xx: 1.0, xy: off, yy: 1.0, zz: 0.5, ..Sym3::ZERO });
        }
        cases.push(Sym3::ZERO);
        for (n, m) in cases.into_iter().enumerate() {
            let (vals, vecs) = m.eigen_closed_form();
            let (expected, _) = m.eigen();
            let size = expected[0].abs().max(expected[2].abs());
            assert!(vals[0] >= vals[1] && vals[1] >= vals[2], "case {n}: not sorted: {vals:?}");
            let mut r = DMat3::ZERO;
            for i in 0..3 {
                let u = vecs[i];
                assert!((u.length() - 1.0).abs() < 1e-12, "case {n}: eigenvector {i} not unit: {u}");
                assert!(u.dot(vecs[(i + 1) % 3]).abs() < 1e-12, "case {n}: eigenvectors not orthogonal");
                assert!(
                    (vals[i] - expected[i]).abs() <= 1e-14 * size,
                    "case {n}: {vals:?} against {expected:?}"
                );
                r += DMat3::from_cols(u * u.x, u * u.y, u * u.z) * vals[i];
            }
            assert!(vecs[0].cross(vecs[1]).dot(vecs[2]) > 0.0, "case {n}: not right-handed");
            let diff = (r - m.to_mat()).abs().to_cols_array().into_iter().fold(0.0, f64::max);
            assert!(diff <= 1e-14 * size, "case {n}: reconstruction error {diff} of {size}");
        }
        let (vals, vecs) = Sym3 { xx: f64::NAN, ..Sym3::ZERO }.eigen_closed_form();
        assert!(vals.iter().all(|v| v.is_nan()) && vecs.iter().all(|v| v.is_nan()), "NaN in, NaN out");
        let (vals, _) = Sym3 { xy: f64::INFINITY, ..Sym3::ZERO }.eigen_closed_form();
        assert!(vals.iter().all(|v| v.is_nan()), "an infinite entry is not an eigenvalue");
    }

    /// SDLS's clamp of direction `u` (eigenvalue `s2`, step `s` along it) computed from the
    /// columns, as `Solver::sdls` does it: the clamped step and whether it was cut.
    fn clamp_direction(columns: &[DVec3], u: DVec3, s2: f64, s: f64, gamma_max: f64) -> (f64, bool) {
        let p: Vec<f64> = columns.iter().map(|c| c.dot(u).abs()).collect();
        let m = p.iter().zip(columns).map(|(p, c)| p * c.length()).sum::<f64>() / s2;
        let gamma = if m > 1.0 { gamma_max / m } else { gamma_max };
        let largest = (s * p.iter().copied().fold(0.0, f64::max)).abs();
        if largest > gamma { (s * gamma / largest, true) } else { (s, false) }
    }

    /// Where `sdls_split` answers, selectively damped least squares computed in full
    /// (eigen-decomposition, per-direction clamps) agrees: `Unclamped` where it clamps nothing,
    /// with the same step; `Lowest` where it clamps no direction but the lowest, with that
    /// eigenpair and, once the caller clamps that direction, the same step. And it answers
    /// often: for most small errors (near a target, where SDLS spends its last iterations) and
    /// for most of the steps that clamp only the lowest direction. Columns at random, half of
    /// the sets flattened along a random direction (down to 10⁻³: small lowest eigenvalues),
    /// errors from 10⁻⁴ to 1 of the size, `γ_max` π/4 and π.
    #[test]
    fn the_sdls_split_is_sdls_where_it_answers() {
        let mut state = 0x5eed_u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64) * 2.0 - 1.0
        };
        let (mut unclamped, mut small) = (0, 0);
        let (mut lowest, mut lowest_only) = (0, 0);
        for case in 0..8000 {
            let gamma_max = if case % 4 < 2 { core::f64::consts::FRAC_PI_4 } else { core::f64::consts::PI };
            let count = 3 + case % 28;
            let flat = DVec3::new(next(), next(), next()).normalize_or(DVec3::Z);
            let keep = if case % 2 == 0 { 10f64.powf(-3.0 * next().abs()) } else { 1.0 };
            let columns: Vec<DVec3> = (0..count)
                .map(|_| {
                    let c = DVec3::new(next(), next(), next()) * (0.2 + next().abs()) * 0.3;
                    c - flat * (c.dot(flat) * (1.0 - keep))
                })
                .collect();
            let mut a = Sym3::ZERO;
            for c in &columns {
                a.xx += c.x * c.x;
                a.xy += c.x * c.y;
                a.xz += c.x * c.z;
                a.yy += c.y * c.y;
                a.yz += c.y * c.z;
                a.zz += c.z * c.z;
            }
            let size = 10f64.powf(-4.0 * next().abs());
            let e = DVec3::new(next(), next(), next()) * size * a.trace().sqrt();
            let (vals, vecs) = a.eigen();
            let (mut y, mut clamped) = (DVec3::ZERO, [false; 3]);
            for i in 0..3 {
                if !(vals[i] > vals[0] * 1e-12) {
                    clamped[i] = true; // (a direction SDLS leaves out: not the inverse)
                    continue;
                }
                let (step, cut) =
                    clamp_direction(&columns, vecs[i], vals[i], vecs[i].dot(e) / vals[i], gamma_max);
                clamped[i] = cut;
                y += vecs[i] * step;
            }
            small += usize::from(size < 1e-2);
            let conditioned = vals[2] > 1e-6 * vals[0] && vals[1] - vals[2] > 1e-2 * vals[0];
            lowest_only += usize::from(clamped == [false, false, true] && conditioned);
            match a.sdls_split(e, gamma_max) {
                SdlsSplit::Unclamped(direct) => {
                    unclamped += usize::from(size < 1e-2);
                    assert!(clamped == [false; 3], "case {case}: unclamped where SDLS clamps");
                    assert!(
                        (direct - y).length() <= 1e-9 * y.length(),
                        "case {case}: {direct} against SDLS's {y}"
                    );
                }
                SdlsSplit::Lowest { rest, u, lambda, along } => {
                    lowest += usize::from(clamped == [false, false, true] && conditioned);
                    assert!(
                        !clamped[0] && !clamped[1],
                        "case {case}: lowest only where SDLS clamps {clamped:?}"
                    );
                    assert!(
                        (lambda - vals[2]).abs() <= 1e-10 * vals[0],
                        "case {case}: λ {lambda} for {}",
                        vals[2]
                    );
                    assert!(u.dot(vecs[2]).abs() >= 1.0 - 1e-12, "case {case}: u {u} for {}", vecs[2]);
                    let direct = rest + u * clamp_direction(&columns, u, lambda, along, gamma_max).0;
                    // (The split takes the lowest direction's part out of `A⁻¹·e`, so it rounds
                    // relative to that, which a clamp can make far larger than the step; the
                    // solver rounds the step to f32 next.)
                    let unclamped = (rest + u * along).length();
                    assert!(
                        (direct - y).length() <= 1e-9 * unclamped,
                        "case {case}: {direct} against SDLS's {y}"
                    );
                }
                SdlsSplit::Unknown => {}
            }
        }
        assert!(unclamped * 3 >= small, "unclamped {unclamped} of {small} errors below 1% of the size");
        assert!(lowest * 10 >= lowest_only * 9, "lowest {lowest} of {lowest_only} steps clamping only it");
    }

    #[test]
    fn cholesky_solves() {
        for seed in 0..100 {
            let m = random_sym(seed);
            let r = DVec3::new(0.3, -1.0, 2.0);
            let y = m.solve_damped(0.01, r).expect("damped SPD matrix is solvable");
            let back = m.mul_vec(y) + y * 0.01;
            assert!((back - r).length() < 1e-8, "residual too large at seed {seed}");
            let y2 = m.solve_damped_adjugate(0.01, r).expect("damped SPD matrix is solvable");
            assert!((y2 - y).length() < 1e-8 * y.length().max(1.0), "adjugate and Cholesky agree");
        }
        assert!(Sym3::ZERO.solve_damped(0.0, DVec3::X).is_none(), "singular matrix is reported");
    }

    #[test]
    fn f32_adjugate_agrees_with_f64() {
        let cols = [Vec3A::new(0.5, 0.1, -0.2), Vec3A::new(0.1, 0.3, 0.05), Vec3A::new(-0.2, 0.05, 0.4)];
        let a = Sym3::from_cols_f32(cols[0], cols[1], cols[2]);
        let r = Vec3A::new(0.3, -0.7, 0.2);
        for damping in [1e-4f32, 1e-2, 1.0] {
            let y = solve_damped_f32(cols, damping, r).expect("damped SPD matrix is solvable");
            let y64 = a.solve_damped(f64::from(damping), DVec3::from(glam::Vec3::from(r))).expect("solvable");
            let diff = (DVec3::from(glam::Vec3::from(y)) - y64).length();
            assert!(diff < 1e-5 * y64.length(), "f32 and f64 differ by {diff} at damping {damping}");
        }
        assert!(solve_damped_f32([Vec3A::ZERO; 3], 0.0, r).is_none(), "singular matrix is reported");
        assert!(solve_damped_f32(cols, f32::NAN, r).is_none(), "NaN is reported");
    }

    #[test]
    fn dense_cholesky_solves() {
        // A = M·Mᵀ + I for a fixed M, 5×5.
        let n = 5;
        let m: Vec<f64> = (0..n * n).map(|i| ((i * 7 + 3) % 11) as f64 / 11.0 - 0.4).collect();
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] =
                    (0..n).map(|k| m[i * n + k] * m[j * n + k]).sum::<f64>() + f64::from(u8::from(i == j));
            }
        }
        let x: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
        let mut b: Vec<f64> = (0..n).map(|i| (0..n).map(|j| a[i * n + j] * x[j]).sum()).collect();
        let mut l = a.clone();
        assert!(cholesky_in_place(&mut l, n), "positive definite");
        cholesky_solve(&l, n, &mut b);
        for (got, want) in b.iter().zip(&x) {
            assert!((got - want).abs() < 1e-12, "solution {got} vs {want}");
        }
        let mut singular = vec![0.0; 4];
        assert!(!cholesky_in_place(&mut singular, 2), "zero matrix is rejected");
        // The first three columns: the leading 3×3 factor and L₂₁, which give the Schur
        // complement A₂₂ − L₂₁·L₂₁ᵀ; its factor completes the whole one.
        let mut part = a.clone();
        assert_eq!(cholesky_columns(&mut part, n, 3), 3);
        let mut schur = [0.0; 4];
        for i in 0..2 {
            for j in 0..2 {
                schur[i * 2 + j] = a[(3 + i) * n + 3 + j]
                    - dot(&part[(3 + i) * n..(3 + i) * n + 3], &part[(3 + j) * n..(3 + j) * n + 3]);
            }
        }
        assert!(cholesky_in_place(&mut schur, 2), "Schur complement of an SPD matrix is SPD");
        for i in 0..n {
            for j in 0..=i {
                let whole = l[i * n + j];
                let pieced = if j < 3 { part[i * n + j] } else { schur[(i - 3) * 2 + j - 3] };
                assert!((whole - pieced).abs() < 1e-12, "L[{i}][{j}]: {whole} vs {pieced}");
            }
        }
        // A singular leading block stops the factorisation there.
        let mut bad = [1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(cholesky_columns(&mut bad, 3, 3), 1, "column 1 repeats column 0");
        // Six right-hand sides at once, as six single solves.
        let mut six: Vec<f64> = (0..6 * n).map(|i| ((i * 5 + 1) % 7) as f64 - 3.0).collect();
        let mut single: Vec<Vec<f64>> = (0..6).map(|c| (0..n).map(|r| six[r * 6 + c]).collect()).collect();
        solve_lower_6(&l, n, n, &mut six);
        for (c, column) in single.iter_mut().enumerate() {
            solve_lower(&l, n, n, column);
            for (r, want) in column.iter().enumerate() {
                assert!(
                    (six[r * 6 + c] - want).abs() < 1e-12,
                    "column {c}, row {r}: {} vs {want}",
                    six[r * 6 + c]
                );
            }
        }
        // Lᵀ·x = b and L·y = b on a strided leading block.
        let mut y = vec![1.0, -2.0, 0.5];
        solve_lower(&l, n, 3, &mut y);
        solve_lower_transposed(&l, n, 3, &mut y);
        let lead: Vec<f64> = (0..3).map(|i| (0..3).map(|j| a[i * n + j] * y[j]).sum()).collect();
        for (got, want) in lead.iter().zip([1.0, -2.0, 0.5]) {
            assert!((got - want).abs() < 1e-12, "leading block solve: {got} vs {want}");
        }
    }
}
