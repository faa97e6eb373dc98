//! Mindlin tangential spring with Coulomb sliding, incremental (force-based):
//! k_t = 8 G* a; each step the stored force is carried into the current tangent
//! plane (projection plus the twist about n, magnitude kept), rescaled by
//! k_t(new)/k_t(old) when the overlap decreases (so unloading creates no
//! energy), incremented by k_t v_t dt, and truncated to mu F_n.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which incremental Mindlin variant to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TangentialVariant {
    /// Scale F_t by k_t(new)/k_t(old) on unloading (default; energy-consistent).
    #[default]
    Rescale,
    /// Keep F_t on unloading (can create energy in load/unload cycles).
    Plain,
}

/// One step of the tangential spring, pure: old force in, new force out.
#[derive(Debug, Clone, Copy)]
pub struct TangentialStep {
    /// Stored tangential force on i from j at the previous step (N).
    pub force_old: Vector3<f64>,
    /// Overlap at the previous step (m); 0 for a new contact.
    pub delta_old: f64,
    /// Overlap now (m).
    pub delta: f64,
    /// Unit normal from i to j now.
    pub normal: Vector3<f64>,
    /// Rotation angle of the contact frame about n during this step (rad).
    pub twist: f64,
    /// Displacement of j relative to i at the contact point this step,
    /// tangential part (m): v_t dt plus any imposed affine part.
    pub slip: Vector3<f64>,
    /// Tangential stiffness now, 8 G* a (N/m).
    pub stiffness: f64,
    /// Coulomb limit mu F_n (N).
    pub limit: f64,
    pub variant: TangentialVariant,
}

/// Result of a tangential step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TangentialForce {
    pub force: Vector3<f64>,
    pub sliding: bool,
}

/// Carry a stored tangential force into the tangent plane of `n`, keeping its
/// magnitude, and turn it by `twist` about n (first order; the magnitude is restored).
#[inline(always)]
pub fn rotate_into_plane(f: &Vector3<f64>, n: &Vector3<f64>, twist: f64) -> Vector3<f64> {
    rotate::<true>(f, n, twist).0
}

/// [`rotate_into_plane`]. `EXACT = true`: every case, with branches (one
/// pair at a time). `EXACT = false`: the common case without branches, for
/// the vectorized kernel; the magnitude is restored by the series alone and
/// the flag says whether that was exact. Both give the same bits where the
/// flag is true.
#[inline(always)]
fn rotate<const EXACT: bool>(
    f: &Vector3<f64>,
    n: &Vector3<f64>,
    twist: f64,
) -> (Vector3<f64>, bool) {
    let mag2 = f.norm_squared();
    if EXACT && mag2 == 0.0 {
        return (*f, true);
    }
    let mut p = f - n * n.dot(f);
    p += n.cross(&p) * twist;
    let p2 = p.norm_squared();
    if EXACT && p2 <= 0.0 {
        return (p, true);
    }
    // sqrt(mag2/p2); per step the ratio is 1 to a few 1e-12, where the
    // series 1 + x/2 - x^2/8 is exact in double precision and saves the sqrt
    let x = mag2 / p2 - 1.0;
    let in_series = x.abs() < 1e-6;
    let series = 1.0 + 0.5 * x - 0.125 * x * x;
    if EXACT {
        let scale = if in_series { series } else { (1.0 + x).sqrt() };
        return (p * scale, true);
    }
    // no stored force: nothing to carry; a force along n: its projection is 0
    let degenerate = mag2 == 0.0 || p2 <= 0.0;
    let rotated = select3(mag2 == 0.0, f, &select3(p2 <= 0.0, &p, &(p * series)));
    (rotated, in_series || degenerate)
}

/// One step of the tangential spring.
#[inline(always)]
pub fn mindlin_step(s: &TangentialStep) -> TangentialForce {
    step::<true>(s).0
}

/// The common case of [`mindlin_step`], without branches (so that the pair
/// kernel vectorizes it) and without its two rare and costly cases: a stored
/// force turned by more than ~1e-3 rad in one step (the magnitude then needs
/// a square root) and the Coulomb truncation. The flag is true when the
/// answer is that of [`mindlin_step`], bit for bit; when it is false the
/// caller must call [`mindlin_step`] (the kernel does, pair by pair).
#[inline(always)]
pub fn mindlin_step_common(s: &TangentialStep) -> (TangentialForce, bool) {
    step::<false>(s)
}

#[inline(always)]
fn step<const EXACT: bool>(s: &TangentialStep) -> (TangentialForce, bool) {
    let (mut f, rotation_exact) = rotate::<EXACT>(&s.force_old, &s.normal, s.twist);
    // on unloading k_t ~ a ~ sqrt(delta) falls: scale F_t with it (x 1 is exact)
    let unloading = s.variant == TangentialVariant::Rescale && s.delta < s.delta_old;
    if EXACT {
        if unloading {
            f *= (s.delta / s.delta_old).sqrt();
        }
    } else {
        f *= select(unloading, (s.delta / s.delta_old).sqrt(), 1.0);
    }
    f += s.slip * s.stiffness;
    let mag2 = f.norm_squared();
    let sliding = mag2 > s.limit * s.limit;
    if EXACT && sliding {
        let mag = mag2.sqrt();
        let force = if mag > 0.0 { f * (s.limit / mag) } else { f };
        return (TangentialForce { force, sliding }, true);
    }
    (
        TangentialForce { force: f, sliding },
        EXACT || (rotation_exact && !sliding),
    )
}

/// `if c { a } else { b }` on values both already computed (a select, not a jump).
#[inline(always)]
pub(crate) fn select(c: bool, a: f64, b: f64) -> f64 {
    if c { a } else { b }
}

#[inline(always)]
pub(crate) fn select3(c: bool, a: &Vector3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(
        select(c, a.x, b.x),
        select(c, a.y, b.y),
        select(c, a.z, b.z),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(f: Vector3<f64>, slip: Vector3<f64>, limit: f64) -> TangentialForce {
        mindlin_step(&TangentialStep {
            force_old: f,
            delta_old: 1e-7,
            delta: 1e-7,
            normal: Vector3::z(),
            twist: 0.0,
            slip,
            stiffness: 1e5,
            limit,
            variant: TangentialVariant::Rescale,
        })
    }

    #[test]
    fn elastic_then_coulomb() {
        let r = step(Vector3::zeros(), Vector3::new(1e-8, 0.0, 0.0), 1.0);
        assert_eq!(r.force, Vector3::new(1e-3, 0.0, 0.0));
        assert!(!r.sliding);
        let r = step(
            Vector3::new(0.9, 0.0, 0.0),
            Vector3::new(0.0, 1e-5, 0.0),
            1.0,
        );
        assert!(r.sliding && (r.force.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rotation_keeps_magnitude_and_leaves_plane() {
        let n = Vector3::new(0.0, 0.6, 0.8);
        let f = Vector3::new(3.0, 4.0, 0.0);
        let g = rotate_into_plane(&f, &n, 0.01);
        assert!((g.norm() - 5.0).abs() < 1e-12);
        assert!(g.dot(&n).abs() < 1e-12);
    }

    #[test]
    fn rescale_on_unloading_only() {
        let base = TangentialStep {
            force_old: Vector3::new(1.0, 0.0, 0.0),
            delta_old: 4e-8,
            delta: 1e-8,
            normal: Vector3::z(),
            twist: 0.0,
            slip: Vector3::zeros(),
            stiffness: 1.0,
            limit: 10.0,
            variant: TangentialVariant::Rescale,
        };
        assert!((mindlin_step(&base).force.x - 0.5).abs() < 1e-15);
        let plain = TangentialStep {
            variant: TangentialVariant::Plain,
            ..base
        };
        assert_eq!(mindlin_step(&plain).force.x, 1.0);
        let loading = TangentialStep {
            delta: 9e-8,
            ..base
        };
        assert_eq!(mindlin_step(&loading).force.x, 1.0);
    }

    /// The step as first written, with branches: the branch-free form must
    /// give the same bits in every case.
    fn branching_step(s: &TangentialStep) -> TangentialForce {
        let mag2 = s.force_old.norm_squared();
        let mut f = if mag2 == 0.0 {
            s.force_old
        } else {
            let n = &s.normal;
            let mut p = s.force_old - n * n.dot(&s.force_old);
            p += n.cross(&p) * s.twist;
            let p2 = p.norm_squared();
            if p2 <= 0.0 {
                p
            } else {
                let x = mag2 / p2 - 1.0;
                let scale = if x.abs() < 1e-6 {
                    1.0 + 0.5 * x - 0.125 * x * x
                } else {
                    (1.0 + x).sqrt()
                };
                p * scale
            }
        };
        if s.variant == TangentialVariant::Rescale && s.delta < s.delta_old {
            f *= (s.delta / s.delta_old).sqrt();
        }
        f += s.slip * s.stiffness;
        let mag2 = f.norm_squared();
        if mag2 > s.limit * s.limit {
            let mag = mag2.sqrt();
            TangentialForce {
                force: if mag > 0.0 { f * (s.limit / mag) } else { f },
                sliding: true,
            }
        } else {
            TangentialForce {
                force: f,
                sliding: false,
            }
        }
    }

    #[test]
    fn branch_free_step_equals_the_branching_one() {
        let mut rng = crate::physics::rng::SplitMix64::new(7);
        let mut u = move || rng.uniform() - 0.5;
        let mut cases = [0usize; 4];
        for k in 0..20_000 {
            let n = Vector3::new(u(), u(), u()).normalize();
            let scale = [0.0, 1e-3, 1.0][k % 3];
            let mut force_old = Vector3::new(u(), u(), u()) * scale;
            if k % 7 == 0 {
                force_old = n * 0.3; // along n: projects to zero
            }
            let s = TangentialStep {
                force_old,
                delta_old: [0.0, 1e-7, 2e-7][k % 5 % 3],
                delta: 1e-7 * (1.0 + u()),
                normal: n,
                twist: u() * [1e-8, 1e-2][k % 2],
                slip: Vector3::new(u(), u(), u()) * 1e-9,
                stiffness: 1e6,
                limit: [0.0, 1e-4, 0.2][k % 11 % 3],
                variant: if k % 13 == 0 {
                    TangentialVariant::Plain
                } else {
                    TangentialVariant::Rescale
                },
            };
            let (a, b) = (mindlin_step(&s), branching_step(&s));
            let bits = |f: &Vector3<f64>| f.map(|x| x.to_bits());
            assert_eq!(
                (bits(&a.force), a.sliding),
                (bits(&b.force), b.sliding),
                "case {k}"
            );
            let (c, exact) = mindlin_step_common(&s);
            if exact {
                assert_eq!(bits(&c.force), bits(&a.force), "common case {k}");
            }
            cases[a.sliding as usize + 2 * exact as usize] += 1;
        }
        // turned beyond the series, sliding, the common case (a sliding
        // step is never exact)
        assert!(
            cases[..3].iter().all(|&c| c > 100) && cases[3] == 0,
            "cases {cases:?}"
        );
    }
}
