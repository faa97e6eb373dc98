//! Stability of the explicit integration. Velocity Verlet is stable while
//! omega_max dt < 2, with omega_max the highest vibration frequency of the
//! packing linearized about its current contacts: Hertz normal springs
//! k_n = 2 E* a and, when frictional, Mindlin tangential springs k_t = 8 G* a
//! acting through the lever arms on the rotations. The stiffest mode of a
//! frictional packing is a rotational one (the tangential spring sees
//! 1/m + R^2/I = 3.5/m per sphere), which is why friction lowers the limit.
//!
//! Above the limit a frictionless packing blows up within a few tens of steps
//! (the overlap check stops it), but a frictional one can stay bounded: the
//! unstable rotational mode saturates at the Coulomb limit, the contacts slide
//! every step and the energy grows by a few percent to tens of percent without
//! any overlap or non-finite value to flag it. FIRE relaxations above the limit
//! still converge, to states that differ from the stable ones by tens of
//! percent in q. Hence an explicit check against omega_max.
//!
//! omega_max^2 is the largest eigenvalue of M^-1/2 K M^-1/2, estimated by power
//! iteration from a fixed pseudo-random start (deterministic, sequential). The
//! Rayleigh quotients rise towards it from below; after 100 iterations the
//! limit 2/omega_max they give is within 0.1% of the converged one on dense
//! glass packings of 100 and 8000 spheres (after 50, 1% above it at N = 8000),
//! and it matches where runs start to grow energy (N = 100 at 200 kPa:
//! 1.155 t_R frictional, 2.08 t_R frictionless; 10 MPa: 0.591 and 1.093).
//! Sliding contacts are given their full k_t, which can only raise the
//! estimate (a conservative limit).

use super::rng::SplitMix64;
use nalgebra::Vector3;

/// Power iterations per estimate.
pub const ITERATIONS: usize = 100;

/// One touching contact, linearized.
#[derive(Debug, Clone, Copy)]
pub struct ModeContact {
    pub i: u32,
    pub j: u32,
    /// Unit normal from i to j.
    pub normal: Vector3<f64>,
    /// Overlap (m).
    pub delta: f64,
    /// Lever arms from the centres to the contact point (m).
    pub arm_i: f64,
    pub arm_j: f64,
    /// Normal and tangential stiffness (N/m); k_t = 0 for a frictionless contact.
    pub k_n: f64,
    pub k_t: f64,
}

/// What [`omega2_upper_bound`] needs of a touching contact: no normal, so
/// that the check that clears most steps can stream the contacts without
/// building them.
#[derive(Debug, Clone, Copy)]
pub struct BoundContact {
    pub i: u32,
    pub j: u32,
    /// Lever arms (m) and stiffnesses (N/m), as in [`ModeContact`].
    pub arm_i: f64,
    pub arm_j: f64,
    pub k_n: f64,
    pub k_t: f64,
}

impl From<&ModeContact> for BoundContact {
    fn from(c: &ModeContact) -> Self {
        BoundContact {
            i: c.i,
            j: c.j,
            arm_i: c.arm_i,
            arm_j: c.arm_j,
            k_n: c.k_n,
            k_t: c.k_t,
        }
    }
}

/// A rigorous upper bound on omega_max^2 (rad^2/s^2), one pass over the
/// contacts. Each contact's relative displacement is a sum of at most four
/// terms, one per degree-of-freedom block b (the translation and the rotation
/// of each sphere), each with a largest mass-weighted stiffness lambda_b
/// (k_n/m for a translation when k_n >= k_t, k_t arm^2/I for a rotation). By
/// Cauchy-Schwarz with weights sqrt(lambda_b), the contact's energy is at most
/// (1/2) S_c sum_b sqrt(lambda_b) |y_b|^2 with S_c = sum_b sqrt(lambda_b), so
/// omega_max^2 <= max over blocks of sum over their contacts of
/// S_c sqrt(lambda_b). On dense packings it is about 3 times omega_max^2 (the
/// limit it implies is about 1.8 times too small), which still clears the
/// default steps of the paper's scene without an estimate.
pub fn omega2_upper_bound(
    contacts: impl IntoIterator<Item = BoundContact>,
    inv_mass: &[f64],
    inv_inertia: &[f64],
    rotations: bool,
) -> f64 {
    let (translation, rotation) = omega2_bound_sums(contacts, inv_mass, inv_inertia, rotations);
    largest_sum(&translation, &rotation)
}

/// The bound from its sums ([`omega2_bound_sums`]): the largest of them, 0
/// with none (a NaN sum is passed over).
pub fn largest_sum(translation: &[f64], rotation: &[f64]) -> f64 {
    translation
        .iter()
        .chain(rotation)
        .cloned()
        .fold(0.0, f64::max)
}

/// The sums of [`omega2_upper_bound`] for each particle's translation and
/// rotation: sum over its contacts of S_c sqrt(lambda_b), in the contacts'
/// order.
pub fn omega2_bound_sums(
    contacts: impl IntoIterator<Item = BoundContact>,
    inv_mass: &[f64],
    inv_inertia: &[f64],
    rotations: bool,
) -> (Vec<f64>, Vec<f64>) {
    let n = inv_mass.len();
    let mut translation = vec![0.0f64; n];
    let mut rotation = vec![0.0f64; n];
    for c in contacts {
        let (i, j) = (c.i as usize, c.j as usize);
        let k = c.k_n.max(c.k_t);
        let (ti, tj) = ((k * inv_mass[i]).sqrt(), (k * inv_mass[j]).sqrt());
        let (ri, rj) = if rotations {
            (
                (c.k_t * inv_inertia[i]).sqrt() * c.arm_i,
                (c.k_t * inv_inertia[j]).sqrt() * c.arm_j,
            )
        } else {
            (0.0, 0.0)
        };
        let s = ti + tj + ri + rj;
        translation[i] += s * ti;
        translation[j] += s * tj;
        rotation[i] += s * ri;
        rotation[j] += s * rj;
    }
    (translation, rotation)
}

/// Largest omega^2 (rad^2/s^2) of the linearized packing: translations with
/// masses 1/`inv_mass`, and rotations with inertias 1/`inv_inertia` when
/// `rotations`. 0 without contacts.
pub fn max_omega2(
    contacts: &[ModeContact],
    inv_mass: &[f64],
    inv_inertia: &[f64],
    rotations: bool,
) -> f64 {
    if contacts.is_empty() {
        return 0.0;
    }
    let n = inv_mass.len();
    let sm: Vec<f64> = inv_mass.iter().map(|x| x.sqrt()).collect();
    let si: Vec<f64> = inv_inertia.iter().map(|x| x.sqrt()).collect();
    let mut rng = SplitMix64::new(0x5eed_0f57_ab1e);
    let mut r = || 2.0 * rng.uniform() - 1.0;
    let mut yu: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(r(), r(), r())).collect();
    let mut yw: Vec<Vector3<f64>> = (0..n)
        .map(|_| {
            if rotations {
                Vector3::new(r(), r(), r())
            } else {
                Vector3::zeros()
            }
        })
        .collect();
    let mut au = vec![Vector3::zeros(); n];
    let mut aw = vec![Vector3::zeros(); n];
    let mut best = 0.0f64;
    for _ in 0..ITERATIONS {
        let norm = yu
            .iter()
            .chain(&yw)
            .map(|v| v.norm_squared())
            .sum::<f64>()
            .sqrt();
        if norm == 0.0 || !norm.is_finite() {
            break;
        }
        yu.iter_mut().chain(yw.iter_mut()).for_each(|v| *v /= norm);
        au.iter_mut()
            .chain(aw.iter_mut())
            .for_each(|v| *v = Vector3::zeros());
        for c in contacts {
            let (i, j) = (c.i as usize, c.j as usize);
            let n = c.normal;
            // relative displacement of j's contact point from i's
            let mut d = yu[j] * sm[j] - yu[i] * sm[i];
            if rotations {
                d -= (yw[i] * (si[i] * c.arm_i) + yw[j] * (si[j] * c.arm_j)).cross(&n);
            }
            let dn = n * n.dot(&d);
            let f = dn * c.k_n + (d - dn) * c.k_t;
            // gradient of the energy (1/2) d.K d, mass-weighted
            au[i] -= f * sm[i];
            au[j] += f * sm[j];
            if rotations {
                let g = f.cross(&n);
                aw[i] += g * (si[i] * c.arm_i);
                aw[j] += g * (si[j] * c.arm_j);
            }
        }
        let rayleigh: f64 = yu
            .iter()
            .zip(&au)
            .chain(yw.iter().zip(&aw))
            .map(|(y, a)| y.dot(a))
            .sum();
        best = best.max(rayleigh);
        std::mem::swap(&mut yu, &mut au);
        std::mem::swap(&mut yw, &mut aw);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two equal spheres on one normal spring: omega^2 = 2 k / m; with a
    /// tangential spring the rolling-free sliding mode adds 2 k_t (1/m + R^2/I).
    #[test]
    fn two_spheres_have_the_analytic_frequencies() {
        let (m, r) = (2.0, 0.5);
        let inertia = 0.4 * m * r * r;
        let c = ModeContact {
            i: 0,
            j: 1,
            normal: Vector3::new(1.0, 0.0, 0.0),
            delta: 1e-3,
            arm_i: r,
            arm_j: r,
            k_n: 3.0,
            k_t: 0.0,
        };
        let inv_m = [1.0 / m; 2];
        let inv_i = [1.0 / inertia; 2];
        let w2 = max_omega2(&[c], &inv_m, &inv_i, false);
        assert!((w2 / (2.0 * 3.0 / m) - 1.0).abs() < 1e-12, "{w2}");
        // tangential: relative tangential displacement t = u_j - u_i - (R th_i + R th_j) x n
        // has inverse effective mass 2/m + 2 R^2/I, so omega^2 = k_t (2/m + 2 R^2 / I)
        let ct = ModeContact { k_t: 2.0, ..c };
        let w2 = max_omega2(&[ct], &inv_m, &inv_i, true);
        let tangential = 2.0 * (2.0 / m + 2.0 * r * r / inertia);
        let expected = tangential.max(2.0 * 3.0 / m);
        assert!((w2 / expected - 1.0).abs() < 1e-9, "{w2} vs {expected}");
        assert_eq!(max_omega2(&[], &inv_m, &inv_i, true), 0.0);
        // the bound holds, and is exact for the single normal spring
        assert!(
            (omega2_upper_bound([BoundContact::from(&c)], &inv_m, &inv_i, false) / (2.0 * 3.0 / m)
                - 1.0)
                .abs()
                < 1e-12
        );
        assert!(omega2_upper_bound([BoundContact::from(&ct)], &inv_m, &inv_i, true) >= w2);
    }
}
