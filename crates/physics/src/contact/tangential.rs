//! Mindlin tangential spring with Coulomb sliding, incremental (force-based):
//! k_t = 8 G* a; each step the stored force is carried into the current tangent
//! plane (projection plus the twist about n, magnitude kept), rescaled by
//! k_t(new)/k_t(old) when the overlap decreases (so unloading creates no
//! energy), incremented by k_t v_t dt, and truncated to mu F_n.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which incremental Mindlin variant to run, named as LAMMPS GRANULAR names
/// its force-history Mindlin models (the words before the registry,
/// "rescale" and "plain", are still read).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum TangentialVariant {
    /// Scale F_t by k_t(new)/k_t(old) on unloading (default; energy-consistent).
    #[default]
    #[serde(rename = "mindlin_rescale", alias = "rescale")]
    Rescale,
    /// Keep F_t on unloading (can create energy in load/unload cycles).
    #[serde(rename = "mindlin", alias = "plain")]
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
    let mag2 = f.norm_squared();
    rotate::<true>(f, n, twist, &Reciprocals::of(mag2, 1.0)).0
}

/// 1/|F_old|^2 and 1/delta_old, from one division of their product (a
/// division costs as much as ten multiplications, and the pair kernel's
/// lanes are bound by them). `shared` is false where the product is not a
/// positive normal number (a new contact, or a force so small that its
/// square underflows): the values are then not the reciprocals.
#[derive(Debug, Clone, Copy)]
struct Reciprocals {
    mag2: f64,
    inv_mag2: f64,
    inv_delta_old: f64,
    shared: bool,
}

impl Reciprocals {
    #[inline(always)]
    fn of(mag2: f64, delta_old: f64) -> Self {
        let product = mag2 * delta_old;
        let shared = (f64::MIN_POSITIVE..f64::INFINITY).contains(&product);
        let r = 1.0 / select(shared, product, 1.0);
        Self {
            mag2,
            inv_mag2: r * delta_old,
            inv_delta_old: r * mag2,
            shared,
        }
    }
}

/// The stored force's magnitude is restored after the projection and the
/// twist by sqrt(|F|^2 / |p'|^2) = 1 / sqrt((1 - u)(1 + twist^2)), with
/// u = (n.F)^2 / |F|^2: the projection removes (n.F)^2 from |F|^2 and the
/// twist, at right angles to p, adds twist^2 |p|^2. Per step u and twist^2
/// are at most ~1e-10; for u, twist^2 < 1e-6 this second-order series is
/// within 2 ulp of the square root (its next terms are below 1e-18) and
/// saves a division and a square root.
#[inline(always)]
fn magnitude_series(u: f64, t2: f64) -> f64 {
    1.0 + 0.5 * u - 0.5 * t2 + 0.375 * u * u + 0.375 * t2 * t2 - 0.25 * u * t2
}

/// sqrt(1 + y) for |y| < 1e-3, within 2 ulp of the square root (the next
/// term, 7 y^5 / 256, is below 3e-17): the rescale sqrt(delta / delta_old) on
/// unloading, whose per-step ratio is within 1e-3 of 1 for all but a few
/// contacts in a thousand, without a square root.
#[inline(always)]
fn sqrt_series(y: f64) -> f64 {
    1.0 + y * (0.5 + y * (-0.125 + y * (0.0625 - 0.0390625 * y)))
}

/// Where the series apply (see [`magnitude_series`], [`sqrt_series`]).
const MAGNITUDE_SERIES_RANGE: f64 = 1e-6;
const SQRT_SERIES_RANGE: f64 = 1e-3;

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
    r: &Reciprocals,
) -> (Vector3<f64>, bool) {
    let mag2 = r.mag2;
    if EXACT && mag2 == 0.0 {
        return (*f, true);
    }
    let along = n.dot(f);
    let mut p = f - n * along;
    p += n.cross(&p) * twist;
    let u = along * along * r.inv_mag2;
    let t2 = twist * twist;
    let in_series = r.shared && u < MAGNITUDE_SERIES_RANGE && t2 < MAGNITUDE_SERIES_RANGE;
    let series = magnitude_series(u, t2);
    if EXACT {
        if in_series {
            return (p * series, true);
        }
        let p2 = p.norm_squared();
        // a force along n: its projection is 0
        let scale = if p2 > 0.0 { (mag2 / p2).sqrt() } else { 1.0 };
        return (p * scale, true);
    }
    // no stored force: nothing to carry
    let rotated = select3(mag2 == 0.0, f, &(p * series));
    (rotated, in_series || mag2 == 0.0)
}

/// One step of the tangential spring.
#[inline(always)]
pub fn mindlin_step(s: &TangentialStep) -> TangentialForce {
    step::<true>(s).0
}

/// The common case of [`mindlin_step`], without branches (so that the pair
/// kernel vectorizes it) and without its rare and costly cases: a stored
/// force turned by more than ~1e-3 rad in one step, an overlap that fell
/// by more than 1e-3 of itself (both need a square root), and the Coulomb
/// truncation. The flag is true when the answer is that of
/// [`mindlin_step`], bit for bit; when it is false the caller must call
/// [`mindlin_step`] (the kernel does, pair by pair).
#[inline(always)]
pub fn mindlin_step_common(s: &TangentialStep) -> (TangentialForce, bool) {
    step::<false>(s)
}

#[inline(always)]
fn step<const EXACT: bool>(s: &TangentialStep) -> (TangentialForce, bool) {
    let r = Reciprocals::of(s.force_old.norm_squared(), s.delta_old);
    let (mut f, rotation_exact) = rotate::<EXACT>(&s.force_old, &s.normal, s.twist, &r);
    // on unloading k_t ~ a ~ sqrt(delta) falls: scale F_t with it (x 1 is exact)
    let unloading = s.variant == TangentialVariant::Rescale && s.delta < s.delta_old;
    let y = s.delta * r.inv_delta_old - 1.0;
    let ratio_in_series = r.shared && y.abs() < SQRT_SERIES_RANGE;
    let series = sqrt_series(y);
    if EXACT {
        if unloading {
            f *= if ratio_in_series {
                series
            } else {
                (s.delta / s.delta_old).sqrt()
            };
        }
    } else {
        f *= select(unloading, series, 1.0);
    }
    // without a stored force any finite factor gives the same 0 (but a
    // force whose square underflows is not 0), and the exact path's square
    // root is finite where delta >= 0 (the kernel's touching lanes; a pair
    // apart would get NaN)
    let no_force = s.force_old.x == 0.0 && s.force_old.y == 0.0 && s.force_old.z == 0.0;
    let rescale_exact = !unloading || ratio_in_series || (no_force && s.delta >= 0.0);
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
        EXACT || (rotation_exact && rescale_exact && !sliding),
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

    /// The step written with branches, each case on its own: the
    /// branch-free form must give the same bits in every case.
    fn branching_step(s: &TangentialStep) -> TangentialForce {
        let mag2 = s.force_old.norm_squared();
        let product = mag2 * s.delta_old;
        let shared = (f64::MIN_POSITIVE..f64::INFINITY).contains(&product);
        let r = if shared { 1.0 / product } else { 1.0 };
        let mut f = if mag2 == 0.0 {
            s.force_old
        } else {
            let n = &s.normal;
            let along = n.dot(&s.force_old);
            let mut p = s.force_old - n * along;
            p += n.cross(&p) * s.twist;
            let (u, t2) = (along * along * (r * s.delta_old), s.twist * s.twist);
            if shared && u < 1e-6 && t2 < 1e-6 {
                p * (1.0 + 0.5 * u - 0.5 * t2 + 0.375 * u * u + 0.375 * t2 * t2 - 0.25 * u * t2)
            } else if p.norm_squared() > 0.0 {
                p * (mag2 / p.norm_squared()).sqrt()
            } else {
                p
            }
        };
        if s.variant == TangentialVariant::Rescale && s.delta < s.delta_old {
            let y = s.delta * (r * mag2) - 1.0;
            f *= if shared && y.abs() < 1e-3 {
                1.0 + y * (0.5 + y * (-0.125 + y * (0.0625 - 0.0390625 * y)))
            } else {
                (s.delta / s.delta_old).sqrt()
            };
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

    /// The series against the functions they replace, over their ranges and
    /// at their ends: within 2 ulp of the correctly rounded value.
    #[test]
    fn series_agree_with_the_square_roots() {
        let ulp = f64::EPSILON;
        let mut rng = crate::rng::SplitMix64::new(11);
        for k in 0..20_000 {
            // log-uniform magnitudes up to the range, and the range itself
            let scale = |x: f64, range: f64| range * 10f64.powf(-12.0 * x);
            let u = if k == 0 {
                0.999_999 * MAGNITUDE_SERIES_RANGE
            } else {
                scale(rng.uniform(), MAGNITUDE_SERIES_RANGE)
            };
            let t2 = scale(rng.uniform(), MAGNITUDE_SERIES_RANGE);
            let exact = 1.0 / ((1.0 - u) * (1.0 + t2)).sqrt();
            assert!(
                (magnitude_series(u, t2) - exact).abs() <= 2.0 * ulp,
                "u {u} t2 {t2}"
            );
            let sign = if k % 2 == 0 { -1.0 } else { 1.0 };
            let y = sign
                * if k < 2 {
                    0.999_999 * SQRT_SERIES_RANGE
                } else {
                    scale(rng.uniform(), SQRT_SERIES_RANGE)
                };
            assert!(
                (sqrt_series(y) - (1.0 + y).sqrt()).abs() <= 2.0 * ulp,
                "y {y}"
            );
        }
        // just outside, the series' error would show: they are not used there
        let y = -3e-2;
        assert!((sqrt_series(y) - (1.0 + y).sqrt()).abs() > 2.0 * ulp);
    }

    #[test]
    fn branch_free_step_equals_the_branching_one() {
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut u = move || rng.uniform() - 0.5;
        let mut cases = [0usize; 4];
        let mut rescaled_by_series = 0;
        for k in 0..20_000 {
            let n = Vector3::new(u(), u(), u()).normalize();
            let scale = [0.0, 1e-3, 1.0][k % 3];
            let mut force_old = Vector3::new(u(), u(), u()) * scale;
            if k % 7 == 0 {
                force_old = n * 0.3; // along n: projects to zero
            }
            let delta_old = [0.0, 1e-7, 2e-7][k % 5 % 3];
            let delta = match k % 4 {
                // unloading by up to 2e-3 of itself: half within the series
                1 => delta_old * (1.0 - 2e-3 * (u() + 0.5)),
                // apart (the kernel never asks the law there, but the flag
                // must still be honest)
                3 if k % 17 == 0 => -1e-9,
                _ => 1e-7 * (1.0 + u()),
            };
            let s = TangentialStep {
                force_old,
                delta_old,
                delta,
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
            let y = (s.delta / s.delta_old - 1.0).abs();
            rescaled_by_series += (s.delta < s.delta_old && y < 1e-3 && scale > 0.0) as usize;
        }
        assert!(
            rescaled_by_series > 500,
            "{rescaled_by_series} rescales by the series"
        );
        // turned beyond the series, sliding, the common case (a sliding
        // step is never exact)
        assert!(
            cases[..3].iter().all(|&c| c > 100) && cases[3] == 0,
            "cases {cases:?}"
        );
    }

    /// Within the series' ranges, the step against the formulas they replace,
    /// written out with their square roots: the magnitude restored to |F|
    /// after the projection and twist, the rescale sqrt(delta/delta_old).
    #[test]
    fn step_matches_the_unreduced_formulas() {
        let mut rng = crate::rng::SplitMix64::new(13);
        let mut u = move || rng.uniform() - 0.5;
        for k in 0..20_000 {
            let n = Vector3::new(u(), u(), u()).normalize();
            // a stored force nearly in the tangent plane, as after a step
            let t = n.cross(&Vector3::new(u(), u(), u())).normalize();
            let force_old = (t + n * (1e-4 * u())) * 10f64.powf(-6.0 * (u() + 0.5));
            let delta_old = 1e-7;
            let s = TangentialStep {
                force_old,
                delta_old,
                delta: delta_old * (1.0 + 1.8e-3 * u()),
                normal: n,
                twist: 1e-4 * u(),
                slip: Vector3::new(u(), u(), u()) * 1e-12,
                stiffness: 1e6,
                limit: 1.0,
                variant: TangentialVariant::Rescale,
            };
            let mut p = force_old - n * n.dot(&force_old);
            p += n.cross(&p) * s.twist;
            p *= (force_old.norm_squared() / p.norm_squared()).sqrt();
            if s.delta < s.delta_old {
                p *= (s.delta / s.delta_old).sqrt();
            }
            let direct = p + s.slip * s.stiffness;
            let (got, exact) = mindlin_step_common(&s);
            assert!(exact, "case {k} left the series");
            let err = (got.force - direct).norm() / direct.norm();
            assert!(err < 8.0 * f64::EPSILON, "case {k}: relative error {err:e}");
        }
    }

    /// Forces from 1e-170 N (whose square underflows) to 1e160 N (whose
    /// square times delta_old overflows), subnormal and zero delta_old:
    /// wherever the branch-free step says it is exact, it is.
    #[test]
    fn common_step_is_exact_where_it_says_so_at_the_extremes() {
        let mut rng = crate::rng::SplitMix64::new(17);
        let mut u = move || rng.uniform() - 0.5;
        let mut exact_cases = 0;
        for k in 0..20_000 {
            let n = Vector3::new(u(), u(), u()).normalize();
            let t = n.cross(&Vector3::new(u(), u(), u())).normalize();
            let magnitude = 10f64.powf(-170.0 + 330.0 * (u() + 0.5));
            let delta_old = [0.0, 5e-324, 1e-300, 1e-7][k % 4];
            let s = TangentialStep {
                force_old: t * magnitude,
                delta_old,
                delta: delta_old * (1.0 - 1e-4 * (u() + 0.5)),
                normal: n,
                twist: 1e-6 * u(),
                slip: Vector3::zeros(),
                stiffness: 1e6,
                limit: f64::MAX,
                variant: TangentialVariant::Rescale,
            };
            let (c, exact) = mindlin_step_common(&s);
            if exact {
                exact_cases += 1;
                let a = mindlin_step(&s);
                let bits = |f: &Vector3<f64>| f.map(|x| x.to_bits());
                assert_eq!(bits(&c.force), bits(&a.force), "case {k}: {s:?}");
            }
        }
        assert!(exact_cases > 5000, "{exact_cases} exact cases");
    }
}
