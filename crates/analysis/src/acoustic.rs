//! Acoustic tensor and the localization (shear-band) condition, SPEC section 7
//! and paper eqs. (1)-(9).
//!
//! Index convention: indices 0, 1, 2 are the axes y1, y2, y3; y1 (index 0) is
//! the compression axis. A_ijpq (Pa) relates dSigma_ij = A_ijpq dEps_pq
//! (eq. 2), tension positive. A band normal n(psi) = (cos psi, 0, sin psi)
//! makes the angle psi with the compression axis; the band is possible where
//! det Q(n) = 0 with Q_jp = n_i A_ijpq n_q (eq. 1).
//!
//! For the transversely isotropic tensor about y1 the SPEC's symbolic result is
//! det Q = (eta3 + eta6 c^2) (T1 c^4 + T2 c^2 + T3), c = cos psi, with T1..T3
//! built from five moduli (see [`Coefficients`]). With the out-of-plane factor
//! positive, a band is possible exactly where P(x) = T1 x^2 + T2 x + T3 takes
//! a value <= 0 for some x = cos^2 psi in [0, 1]: the roots of P in [0, 1]
//! decide, not the sign of the discriminant D = T2^2 - 4 T1 T3 (with T1 < 0,
//! D > 0 whatever the roots do) nor the vertex -T2/(2 T1) alone (with T1 > 0
//! and D > 0 a root can lie in [0, 1] while the vertex does not). The state's
//! margin is min over [0, 1] of P: positive means no band, and the onset is
//! where it reaches 0, through a double root (D = 0, the paper's reading) or
//! through an end (P(0) = A1212 A3333, P(1) = A1111 A1212).

use super::AnalysisError;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::ops::{Index, IndexMut};

/// Particle shear modulus of the paper's glass (Pa), the default Gs of the
/// discriminant normalization (SPEC section 3).
pub const GLASS_SHEAR_MODULUS: f64 = 29e9;

/// Default relative tolerance under which T1 and T2 count as zero (isotropic
/// degeneracy): |T1|, |T2| <= 1e-9 * s^2, s = the largest of the five moduli in
/// absolute value. Rounding of T1, T2 for an exactly isotropic tensor is a few
/// 1e-16 s^2, and a measured stressed state has |T1|, |T2| of order 1e-2 s^2 or
/// more, so 1e-9 separates the two by many orders of magnitude.
pub const DEFAULT_ISOTROPY_REL_TOL: f64 = 1e-9;

/// Default relative tolerance for calling the discriminant zero (a double root):
/// |D| <= 1e-9 * (T2^2 + 4 |T1 T3|), i.e. relative to the size of the two terms
/// that cancel, so rounding at an exact double root is not read as a sign.
pub const DEFAULT_DOUBLE_ROOT_REL_TOL: f64 = 1e-9;

/// A full fourth-order stiffness tensor A_ijpq (Pa), indices 0..3 for y1..y3.
/// No symmetry is assumed: the inelastic (second-plateau) tensor need not have
/// major symmetry (A1133 != A3311 in general, SPEC section 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StiffnessTensor {
    /// Components `c[i][j][p][q]` = A_ijpq (Pa).
    pub c: [[[[f64; 3]; 3]; 3]; 3],
}

fn kron(a: usize, b: usize) -> f64 {
    if a == b { 1.0 } else { 0.0 }
}

impl StiffnessTensor {
    /// All components zero.
    pub fn zeros() -> Self {
        Self {
            c: [[[[0.0; 3]; 3]; 3]; 3],
        }
    }

    /// Tensor with A_ijpq = f(i, j, p, q).
    pub fn from_fn(mut f: impl FnMut(usize, usize, usize, usize) -> f64) -> Self {
        let mut t = Self::zeros();
        for i in 0..3 {
            for j in 0..3 {
                for p in 0..3 {
                    for q in 0..3 {
                        t.c[i][j][p][q] = f(i, j, p, q);
                    }
                }
            }
        }
        t
    }

    /// A_ijpq (Pa), zero-based indices.
    pub fn get(&self, i: usize, j: usize, p: usize, q: usize) -> f64 {
        self.c[i][j][p][q]
    }

    /// Sets A_ijpq (Pa), zero-based indices.
    pub fn set(&mut self, i: usize, j: usize, p: usize, q: usize, value: f64) {
        self.c[i][j][p][q] = value;
    }

    /// Isotropic elastic tensor with Lame constants lambda, mu (Pa):
    /// A = lambda d_ij d_pq + mu (d_ip d_jq + d_iq d_jp).
    /// Then A1111 = lambda + 2 mu, A1133 = lambda, A1212 = mu.
    pub fn isotropic(lambda: f64, mu: f64) -> Self {
        Self::from_fn(|i, j, p, q| {
            lambda * kron(i, j) * kron(p, q)
                + mu * (kron(i, p) * kron(j, q) + kron(i, q) * kron(j, p))
        })
    }

    /// Transversely isotropic tensor about y1 (h = e_1), six coefficients
    /// eta1..eta6 (Pa), in the SPEC's form of paper eq. (3):
    /// eta1 h_i h_j h_p h_q + eta2 d_ij d_pq + eta3 (d_iq d_jp + d_ip d_jq)
    /// + eta4 d_pq h_i h_j + eta5 d_ij h_p h_q
    /// + eta6 (d_iq h_j h_p + d_ip h_j h_q + d_jq h_i h_p + d_jp h_i h_q).
    ///
    /// Its moduli: A1111 = eta1 + eta2 + 2 eta3 + eta4 + eta5 + 4 eta6,
    /// A3333 = eta2 + 2 eta3, A1133 = eta2 + eta4, A3311 = eta2 + eta5,
    /// A1212 = A1313 = eta3 + eta6, A2323 = eta3. With eta4 != eta5 the tensor
    /// lacks major symmetry (allowed); it always has both minor symmetries.
    pub fn transversely_isotropic(eta: [f64; 6]) -> Self {
        let [e1, e2, e3, e4, e5, e6] = eta;
        let h = |k: usize| kron(k, 0);
        Self::from_fn(|i, j, p, q| {
            let d = kron;
            e1 * h(i) * h(j) * h(p) * h(q)
                + e2 * d(i, j) * d(p, q)
                + e3 * (d(i, q) * d(j, p) + d(i, p) * d(j, q))
                + e4 * d(p, q) * h(i) * h(j)
                + e5 * d(i, j) * h(p) * h(q)
                + e6 * (d(i, q) * h(j) * h(p)
                    + d(i, p) * h(j) * h(q)
                    + d(j, q) * h(i) * h(p)
                    + d(j, p) * h(i) * h(q))
        })
    }

    /// The transversely isotropic tensor with the five moduli `m` and the
    /// out-of-plane shear modulus A2323 (inverting the relations above).
    pub fn transversely_isotropic_from_moduli(m: &Moduli, a2323: f64) -> Self {
        let e3 = a2323;
        let e6 = m.a1212 - e3;
        let e2 = m.a3333 - 2.0 * e3;
        let e4 = m.a1133 - e2;
        let e5 = m.a3311 - e2;
        let e1 = m.a1111 - e2 - 2.0 * e3 - e4 - e5 - 4.0 * e6;
        Self::transversely_isotropic([e1, e2, e3, e4, e5, e6])
    }

    /// Largest |A_ijpq| (Pa): a scale for tolerances.
    pub fn max_abs(&self) -> f64 {
        self.c
            .iter()
            .flatten()
            .flatten()
            .flatten()
            .fold(0.0_f64, |m, v| m.max(v.abs()))
    }
}

impl Index<(usize, usize, usize, usize)> for StiffnessTensor {
    type Output = f64;
    fn index(&self, (i, j, p, q): (usize, usize, usize, usize)) -> &f64 {
        &self.c[i][j][p][q]
    }
}

impl IndexMut<(usize, usize, usize, usize)> for StiffnessTensor {
    fn index_mut(&mut self, (i, j, p, q): (usize, usize, usize, usize)) -> &mut f64 {
        &mut self.c[i][j][p][q]
    }
}

/// Band normal n(psi) = (cos psi, 0, sin psi), psi in degrees: the angle between
/// the band normal and the compression axis y1, in the y1-y3 plane (SPEC 7).
pub fn band_normal(psi_deg: f64) -> Vector3<f64> {
    let psi = psi_deg.to_radians();
    Vector3::new(psi.cos(), 0.0, psi.sin())
}

/// Acoustic tensor Q_jp = n_i A_ijpq n_q (Pa) for a unit normal n (eq. 1).
/// The contraction is on the first and last indices, so Q is not symmetric when
/// A lacks major symmetry.
pub fn acoustic(a: &StiffnessTensor, n: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|j, p| {
        let mut s = 0.0;
        for i in 0..3 {
            for q in 0..3 {
                s += n[i] * a.c[i][j][p][q] * n[q];
            }
        }
        s
    })
}

/// det Q(psi) (Pa^3) from the full tensor, psi in degrees.
pub fn det_q(a: &StiffnessTensor, psi_deg: f64) -> f64 {
    acoustic(a, &band_normal(psi_deg)).determinant()
}

/// The five moduli (Pa) that enter T1..T3 (SPEC 7). A1212 follows the shear
/// convention of SPEC 2: for dEps12 = dEps21 = e, dSigma12 = 2 A1212 e, i.e. it
/// is the single (0,1,0,1) component, not A1212 + A1221.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moduli {
    pub a1111: f64,
    pub a3333: f64,
    pub a1133: f64,
    pub a3311: f64,
    pub a1212: f64,
}

impl Moduli {
    /// Reads A1111 = (0,0,0,0), A3333 = (2,2,2,2), A1133 = (0,0,2,2),
    /// A3311 = (2,2,0,0) and A1212 = (0,1,0,1) from the tensor.
    pub fn from_tensor(a: &StiffnessTensor) -> Self {
        Self {
            a1111: a.c[0][0][0][0],
            a3333: a.c[2][2][2][2],
            a1133: a.c[0][0][2][2],
            a3311: a.c[2][2][0][0],
            a1212: a.c[0][1][0][1],
        }
    }

    /// Largest modulus in absolute value (Pa): the scale of the tolerances.
    pub fn scale(&self) -> f64 {
        [self.a1111, self.a3333, self.a1133, self.a3311, self.a1212]
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()))
    }

    fn is_finite(&self) -> bool {
        [self.a1111, self.a3333, self.a1133, self.a3311, self.a1212]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// Coefficients (Pa^2) of the quadratic in c^2 = cos^2 psi, paper eqs. (6)-(8):
/// T1 = (A1111 - A1212)(A1212 - A3333) + (A1212 + A1133)(A1212 + A3311),
/// T2 = (A1111 - A1212) A3333 + (A1212 - A3333) A1212
///      - (A1212 + A1133)(A1212 + A3311),
/// T3 = A1212 A3333.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coefficients {
    pub t1: f64,
    pub t2: f64,
    pub t3: f64,
}

impl Coefficients {
    /// T1..T3 from the moduli (SPEC 7).
    pub fn from_moduli(m: &Moduli) -> Self {
        let b = (m.a1212 + m.a1133) * (m.a1212 + m.a3311);
        Self {
            t1: (m.a1111 - m.a1212) * (m.a1212 - m.a3333) + b,
            t2: (m.a1111 - m.a1212) * m.a3333 + (m.a1212 - m.a3333) * m.a1212 - b,
            t3: m.a1212 * m.a3333,
        }
    }

    /// T1 c2^2 + T2 c2 + T3 (Pa^2) at c2 = cos^2 psi: det Q divided by the
    /// out-of-plane factor (eta3 + eta6 c^2) for a transversely isotropic tensor.
    pub fn quadratic(&self, c2: f64) -> f64 {
        (self.t1 * c2 + self.t2) * c2 + self.t3
    }

    /// Discriminant T2^2 - 4 T1 T3 (Pa^4) of the quadratic in c^2 (eq. 5).
    pub fn discriminant(&self) -> f64 {
        self.t2 * self.t2 - 4.0 * self.t1 * self.t3
    }
}

/// Parameters of the localization evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalizationParams {
    /// Particle shear modulus Gs (Pa). The discriminant (Pa^4) is reported as
    /// D / Gs^4, dimensionless, as in the paper's Fig. 4. Default: glass, 29 GPa.
    pub shear_modulus_gs: f64,
    /// |T1|, |T2| <= isotropy_rel_tol * s^2 (s = [`Moduli::scale`]) means the
    /// isotropic degeneracy (see [`DEFAULT_ISOTROPY_REL_TOL`]).
    pub isotropy_rel_tol: f64,
    /// |D| <= double_root_rel_tol * (T2^2 + 4 |T1 T3|) counts as D = 0.
    pub double_root_rel_tol: f64,
}

impl Default for LocalizationParams {
    fn default() -> Self {
        Self {
            shear_modulus_gs: GLASS_SHEAR_MODULUS,
            isotropy_rel_tol: DEFAULT_ISOTROPY_REL_TOL,
            double_root_rel_tol: DEFAULT_DOUBLE_ROOT_REL_TOL,
        }
    }
}

/// What the roots of P(cos^2 psi) say about a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Verdict {
    /// T1 and T2 vanish within tolerance: det Q = (eta3 + eta6 c^2) T3 has no
    /// root in psi, so no band; the discriminant is reported as exactly 0 and
    /// -T2/(2 T1) (0/0) is not evaluated.
    Isotropic,
    /// P > 0 on all of [0, 1]: det Q keeps its sign for every normal in the
    /// y1-y3 plane, no band.
    Stable,
    /// min over [0, 1] of P <= 0 (zero within tolerance counts): a band is
    /// possible, with normals at the angles where P <= 0.
    Band,
}

/// Result of the localization test for one state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Localization {
    pub moduli: Moduli,
    pub coefficients: Coefficients,
    /// T2^2 - 4 T1 T3 (Pa^4); exactly 0 in the isotropic case. Its sign is
    /// the paper's reading, not the verdict (see the module doc).
    pub discriminant: f64,
    /// discriminant / Gs^4 (dimensionless).
    pub discriminant_over_gs4: f64,
    /// min over c2 in [0, 1] of P(c2) (Pa^2): the state's distance from a
    /// band, <= 0 where one is possible; exactly T3 in the isotropic case.
    pub margin: f64,
    /// margin / Gs^2 (dimensionless).
    pub margin_over_gs2: f64,
    /// The c2 = cos^2 psi where P is smallest on [0, 1] (the critical
    /// normal; at onset the double root), None when isotropic.
    pub critical_c2: Option<f64>,
    /// psi = acos(sqrt(critical_c2)) in degrees.
    pub psi_deg: Option<f64>,
    /// The real roots of P in [0, 1], ascending (a double root once).
    pub roots_c2: Vec<f64>,
    /// The band normals: the ranges of psi (degrees, ascending) where
    /// P <= 0; empty without a band.
    pub band_psi_deg: Vec<[f64; 2]>,
    /// The paper's reading: D >= 0 with the vertex -T2/(2 T1) in [0, 1].
    /// Right at a double root only; kept for comparison.
    pub paper_band: bool,
    pub verdict: Verdict,
}

impl Localization {
    /// Whether this state admits a band (P <= 0 somewhere on [0, 1]).
    pub fn band_possible(&self) -> bool {
        self.verdict == Verdict::Band
    }
}

/// psi (degrees) of the normal with cos^2 psi = c2.
pub fn psi_of_c2(c2: f64) -> f64 {
    c2.clamp(0.0, 1.0).sqrt().acos().to_degrees()
}

/// The real roots of T1 x^2 + T2 x + T3 that lie in [0, 1], ascending, with
/// the numerically stable form of the quadratic formula (no cancellation),
/// and a double root (|D| within `double_root_tol`) once.
pub fn roots_in_unit(c: &Coefficients, double_root_tol: f64) -> Vec<f64> {
    let Coefficients { t1, t2, t3 } = *c;
    let mut roots = Vec::new();
    if t1 == 0.0 {
        if t2 != 0.0 {
            roots.push(-t3 / t2);
        }
    } else {
        let d = c.discriminant();
        if d.abs() <= double_root_tol {
            roots.push(-t2 / (2.0 * t1));
        } else if d > 0.0 {
            let q = -0.5 * (t2 + t2.signum() * d.sqrt());
            if q != 0.0 {
                roots.push(q / t1);
                roots.push(t3 / q);
            } else {
                // t2 = 0 and d = -4 t1 t3 > 0
                let r = (-t3 / t1).sqrt();
                roots.extend([-r, r]);
            }
        }
    }
    roots.retain(|x| (0.0..=1.0).contains(x));
    roots.sort_by(f64::total_cmp);
    roots
}

/// (c2, P(c2)) where P is smallest on [0, 1]: an end, or the vertex when
/// T1 > 0 and it lies inside.
pub fn min_on_unit(c: &Coefficients) -> (f64, f64) {
    let mut best = (0.0, c.quadratic(0.0));
    let mut consider = |x: f64| {
        let v = c.quadratic(x);
        if v < best.1 {
            best = (x, v);
        }
    };
    consider(1.0);
    if c.t1 > 0.0 {
        let vertex = -c.t2 / (2.0 * c.t1);
        if vertex > 0.0 && vertex < 1.0 {
            consider(vertex);
        }
    }
    best
}

/// The ranges of c2 in [0, 1] where P <= `tol` (tol >= 0 a rounding
/// allowance), from its roots; as psi ranges in degrees, ascending.
fn band_ranges(c: &Coefficients, roots: &[f64], tol: f64) -> Vec<[f64; 2]> {
    let mut cuts = vec![0.0];
    cuts.extend_from_slice(roots);
    cuts.push(1.0);
    let mut ranges: Vec<[f64; 2]> = Vec::new();
    for w in cuts.windows(2) {
        let (lo, hi) = (w[0], w[1]);
        let mid = 0.5 * (lo + hi);
        let inside = if hi > lo {
            c.quadratic(mid) <= tol
        } else {
            c.quadratic(lo) <= tol
        };
        if !inside {
            continue;
        }
        match ranges.last_mut() {
            Some(last) if last[1] == lo => last[1] = hi,
            _ => ranges.push([lo, hi]),
        }
    }
    // an isolated root (a double root, or P touching 0 at an end) is a
    // range of one angle
    for &r in roots {
        if !ranges.iter().any(|g| g[0] <= r && r <= g[1]) {
            ranges.push([r, r]);
        }
    }
    ranges.sort_by(|a, b| a[0].total_cmp(&b[0]));
    // psi decreases as c2 grows: [c2 lo, hi] -> [psi(hi), psi(lo)]
    let mut psi: Vec<[f64; 2]> = ranges
        .iter()
        .map(|g| [psi_of_c2(g[1]), psi_of_c2(g[0])])
        .collect();
    psi.sort_by(|a, b| a[0].total_cmp(&b[0]));
    psi
}

fn check_param(
    name: &'static str,
    value: f64,
    ok: bool,
    reason: &'static str,
) -> Result<(), AnalysisError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(shearband_params::ParamError::new(name, value, reason).into())
    }
}

/// Localization test of one state from its five moduli (SPEC 7, eqs. 5-9).
/// Errors on non-finite moduli or invalid parameters; never returns NaN.
pub fn evaluate(m: &Moduli, params: &LocalizationParams) -> Result<Localization, AnalysisError> {
    check_param(
        "shear_modulus_gs",
        params.shear_modulus_gs,
        params.shear_modulus_gs > 0.0,
        "must be a finite shear modulus > 0 Pa",
    )?;
    check_param(
        "isotropy_rel_tol",
        params.isotropy_rel_tol,
        params.isotropy_rel_tol >= 0.0,
        "must be >= 0",
    )?;
    check_param(
        "double_root_rel_tol",
        params.double_root_rel_tol,
        params.double_root_rel_tol >= 0.0,
        "must be >= 0",
    )?;
    if !m.is_finite() {
        return Err(AnalysisError::InvalidInput(format!(
            "non-finite moduli {m:?}"
        )));
    }
    let coefficients = Coefficients::from_moduli(m);
    let Coefficients { t1, t2, t3 } = coefficients;
    let s2 = m.scale() * m.scale();
    let gs2 = params.shear_modulus_gs.powi(2);
    let gs4 = gs2 * gs2;
    let tol_iso = params.isotropy_rel_tol * s2;
    if t1.abs() <= tol_iso && t2.abs() <= tol_iso {
        return Ok(Localization {
            moduli: *m,
            coefficients,
            discriminant: 0.0,
            discriminant_over_gs4: 0.0,
            margin: t3,
            margin_over_gs2: t3 / gs2,
            critical_c2: None,
            psi_deg: None,
            roots_c2: Vec::new(),
            // T3 <= 0 (A1212 or A3333 <= 0): det Q <= 0 for every normal
            band_psi_deg: if t3 > 0.0 {
                Vec::new()
            } else {
                vec![[0.0, 90.0]]
            },
            paper_band: false,
            verdict: if t3 > 0.0 {
                Verdict::Isotropic
            } else {
                Verdict::Band
            },
        });
    }
    let mut d = coefficients.discriminant();
    let d_tol = params.double_root_rel_tol * (t2 * t2 + 4.0 * (t1 * t3).abs());
    if d.abs() <= d_tol {
        d = 0.0;
    }
    let roots_c2 = roots_in_unit(&coefficients, d_tol);
    let (critical_c2, mut margin) = min_on_unit(&coefficients);
    // P's rounding: a few ulp of its largest term; a margin within a
    // relative 1e-9 of it (the double-root tolerance's scale) is a root
    let p_tol = params.double_root_rel_tol * (t1.abs() + t2.abs() + t3.abs());
    if margin.abs() <= p_tol || (d == 0.0 && !roots_c2.is_empty()) {
        margin = 0.0;
    }
    let verdict = if margin <= 0.0 {
        Verdict::Band
    } else {
        Verdict::Stable
    };
    let band_psi_deg = if verdict == Verdict::Band {
        band_ranges(&coefficients, &roots_c2, p_tol)
    } else {
        Vec::new()
    };
    let vertex = (t1 != 0.0).then(|| -t2 / (2.0 * t1));
    let paper_band = d >= 0.0 && vertex.is_some_and(|c2| (0.0..=1.0).contains(&c2));
    Ok(Localization {
        moduli: *m,
        coefficients,
        discriminant: d,
        discriminant_over_gs4: d / gs4,
        margin,
        margin_over_gs2: margin / gs2,
        critical_c2: Some(critical_c2),
        psi_deg: Some(psi_of_c2(critical_c2)),
        roots_c2,
        band_psi_deg,
        paper_band,
        verdict,
    })
}

/// Onset of localization along a loading path: `states` are
/// (gamma/Delta0, D/Gs^4) in loading order. Returns the gamma/Delta0 of the first
/// change from D < 0 to D >= 0 between consecutive states, linearly interpolated
/// (the zero crossing of the chord). A state with D = 0 that is not preceded by
/// a negative one (the isotropic baseline at gamma = 0) is not an onset; pairs
/// with a non-finite entry are skipped.
pub fn onset(states: &[(f64, f64)]) -> Option<f64> {
    states.windows(2).find_map(|w| {
        let (g0, d0) = w[0];
        let (g1, d1) = w[1];
        if !(g0.is_finite() && d0.is_finite() && g1.is_finite() && d1.is_finite()) {
            return None;
        }
        if d0 < 0.0 && d1 >= 0.0 {
            Some(g0 + (g1 - g0) * (-d0) / (d1 - d0))
        } else {
            None
        }
    })
}

/// det Q(psi) (Pa^3) of the full tensor at `n_angles` equally spaced angles
/// psi in [0, 90] degrees, ends included: the numerical cross-check of the
/// closed form (SPEC 7). Returns (psi_deg, det Q).
pub fn scan_det_q(a: &StiffnessTensor, n_angles: usize) -> Vec<(f64, f64)> {
    match n_angles {
        0 => Vec::new(),
        1 => vec![(0.0, det_q(a, 0.0))],
        n => (0..n)
            .map(|k| {
                let psi = 90.0 * k as f64 / (n - 1) as f64;
                (psi, det_q(a, psi))
            })
            .collect(),
    }
}

/// Points of the dense scan in [`scan_min`] (0.1 degree spacing).
pub const SCAN_MIN_POINTS: usize = 901;

/// Angle (degrees) and value (Pa^3) of the minimum of det Q(psi) over
/// psi in [0, 90]: a dense scan (0.1 degree) then golden-section refinement in
/// the bracket around the smallest sample. Where det Q touches zero (a double
/// root) this is the band angle, independent of the closed form.
pub fn scan_min(a: &StiffnessTensor) -> (f64, f64) {
    let scan = scan_det_q(a, SCAN_MIN_POINTS);
    let (k, _) =
        scan.iter().enumerate().fold(
            (0, f64::INFINITY),
            |(bk, bv), (k, &(_, v))| {
                if v < bv { (k, v) } else { (bk, bv) }
            },
        );
    let step = 90.0 / (SCAN_MIN_POINTS - 1) as f64;
    let mut lo = (scan[k].0 - step).max(0.0);
    let mut hi = (scan[k].0 + step).min(90.0);
    let f = |psi: f64| det_q(a, psi);
    let r = (5.0_f64.sqrt() - 1.0) / 2.0;
    let mut x1 = hi - r * (hi - lo);
    let mut x2 = lo + r * (hi - lo);
    let mut f1 = f(x1);
    let mut f2 = f(x2);
    for _ in 0..80 {
        if hi - lo < 1e-12 {
            break;
        }
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - r * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + r * (hi - lo);
            f2 = f(x2);
        }
    }
    let mut best = (scan[k].0, scan[k].1);
    for psi in [x1, x2, 0.5 * (lo + hi)] {
        let v = f(psi);
        if v < best.1 {
            best = (psi, v);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_moduli_and_symmetries() {
        let eta = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let a = StiffnessTensor::transversely_isotropic(eta);
        let m = Moduli::from_tensor(&a);
        assert_eq!(m.a1111, 1.0 + 2.0 + 6.0 + 4.0 + 5.0 + 24.0);
        assert_eq!(m.a3333, 2.0 + 6.0);
        assert_eq!(m.a1133, 2.0 + 4.0);
        assert_eq!(m.a3311, 2.0 + 5.0);
        assert_eq!(m.a1212, 3.0 + 6.0);
        assert_eq!(a[(0, 2, 0, 2)], 9.0);
        assert_eq!(a[(1, 2, 1, 2)], 3.0);
        assert_eq!(a[(1, 1, 1, 1)], a[(2, 2, 2, 2)]);
        for i in 0..3 {
            for j in 0..3 {
                for p in 0..3 {
                    for q in 0..3 {
                        assert_eq!(a[(i, j, p, q)], a[(i, j, q, p)]);
                        assert_eq!(a[(i, j, p, q)], a[(j, i, p, q)]);
                    }
                }
            }
        }
        assert_ne!(a[(0, 0, 2, 2)], a[(2, 2, 0, 0)]);
    }

    #[test]
    fn isotropic_moduli() {
        let m = Moduli::from_tensor(&StiffnessTensor::isotropic(2.0, 3.0));
        assert_eq!(
            (m.a1111, m.a3333, m.a1133, m.a3311, m.a1212),
            (8.0, 8.0, 2.0, 2.0, 3.0)
        );
    }

    #[test]
    fn verdicts_follow_the_roots() {
        let p = LocalizationParams::default();
        // Perturbed isotropic moduli: T1 = 1.6, T2 = -1.6, T3 = 3.6, D < 0,
        // the vertex at c2 = 0.5 is the critical normal.
        let m = Moduli {
            a1111: 3.0,
            a3333: 3.0,
            a1133: 1.0,
            a3311: 1.0,
            a1212: 1.2,
        };
        let l = evaluate(&m, &p).unwrap();
        assert_eq!(l.verdict, Verdict::Stable);
        assert!(l.discriminant < 0.0 && l.roots_c2.is_empty() && !l.paper_band);
        assert!((l.psi_deg.unwrap() - 45.0).abs() < 1e-12);
        assert!((l.margin - (3.6 - 1.6 * 1.6 / (4.0 * 1.6))).abs() < 1e-12);
        // T1 = 0.01, T2 = 8.99, D > 0, vertex < 0: P grows on [0, 1] from
        // T3 = 1, no band; the critical normal is psi = 90 deg.
        let m = Moduli {
            a1111: 10.0,
            a3333: 1.0,
            a1133: -0.9,
            a3311: -0.9,
            a1212: 1.0,
        };
        let l = evaluate(&m, &p).unwrap();
        assert!(l.discriminant > 0.0);
        assert_eq!(l.verdict, Verdict::Stable);
        assert!(l.roots_c2.is_empty() && l.band_psi_deg.is_empty());
        assert_eq!(l.critical_c2, Some(0.0));
        assert_eq!(l.psi_deg, Some(90.0));
        let bad = LocalizationParams {
            shear_modulus_gs: 0.0,
            ..p
        };
        assert!(evaluate(&m, &bad).is_err());
    }

    #[test]
    fn roots_are_found_without_cancellation() {
        // (x - 0.25)(x - 0.75) and 1e8 times it
        for k in [1.0, 1e8] {
            let c = Coefficients {
                t1: k,
                t2: -k,
                t3: 0.1875 * k,
            };
            let r = roots_in_unit(&c, 0.0);
            assert_eq!(r.len(), 2);
            assert!((r[0] - 0.25).abs() < 1e-15 && (r[1] - 0.75).abs() < 1e-15);
        }
        // a tiny root beside a huge one: 1e-12 and 1e12, T2 ~ -1e12
        let c = Coefficients {
            t1: 1.0,
            t2: -(1e12 + 1e-12),
            t3: 1.0,
        };
        let r = roots_in_unit(&c, 0.0);
        assert_eq!(r.len(), 1);
        assert!((r[0] - 1e-12).abs() < 1e-24, "{r:?}");
        // linear: T1 = 0
        let c = Coefficients {
            t1: 0.0,
            t2: -2.0,
            t3: 1.0,
        };
        assert_eq!(roots_in_unit(&c, 0.0), vec![0.5]);
    }

    #[test]
    fn onset_edge_cases() {
        assert_eq!(onset(&[]), None);
        assert_eq!(onset(&[(0.0, -1.0)]), None);
        assert_eq!(onset(&[(0.0, -1.0), (1.0, 0.0)]), Some(1.0));
        assert_eq!(onset(&[(0.0, 0.0), (1.0, 1.0)]), None);
        assert_eq!(onset(&[(0.0, -1.0), (0.5, f64::NAN), (1.0, 1.0)]), None);
    }
}
