//! The band, measured in a per-particle field (the incremental shear strain):
//! how localized the field is, and along which plane.
//!
//! - **Localization index**: the share of the field's sum carried by its
//!   largest tenth of values, over the tenth a homogeneous field gives it
//!   (1 for a uniform field, 10 when the tenth carries everything).
//! - **Band mode**: a periodic cell admits a planar band only along its
//!   reciprocal lattice, wave vectors k = 2 pi H^-T m for integer m, so that
//!   k . x = 2 pi m . s in scaled coordinates s. The band is the mode of
//!   largest contrast, the amplitude of the field's modulation along it
//!   relative to the field's mean,
//!   `contrast(m) = 2 |sum_i (v_i - <v>) e^(2 pi i m.s_i)| / sum_i v_i`,
//!   over |m_k| <= max_mode (m and -m are one mode): v = <v> (1 + c cos(k.x))
//!   has contrast c. A homogeneous field has 0, an uncorrelated one with
//!   spread sd about 2 (sd / <v>) sqrt(ln(modes) / N); a slab holding a
//!   fraction f of the particles and all of the field has
//!   2 sin(pi f) / (pi f) (1.87 at f = 0.2).
//! - **Angle**: psi is the angle between the band normal (k's direction)
//!   and the compression axis 1, in [0, 90] degrees, as SPEC section 7's
//!   Psi. A cell resolves only its modes' angles ([`allowed_angles`]).

use crate::AnalysisError;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// How localized a field is and along which plane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BandMeasure {
    /// Mean of the field.
    pub mean: f64,
    /// Share of the sum in the largest tenth, over 0.1 (1: homogeneous).
    pub index: f64,
    /// Contrast of the dominant mode (module docs).
    pub contrast: f64,
    /// Its integer wave vector m (first non-zero component > 0).
    pub mode: [i32; 3],
    /// Its unit normal in real space, with a non-negative first component.
    pub normal: [f64; 3],
    /// Angle between the normal and axis 1 (degrees).
    pub psi_deg: f64,
}

/// The share of the sum of `values` (>= 0) carried by its largest tenth
/// (at least one value), over 0.1; 1 for an empty or all-zero field.
pub fn localization_index(values: &[f64]) -> f64 {
    let total: f64 = values.iter().sum();
    if values.is_empty() || total <= 0.0 {
        return 1.0;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let top = values.len().div_ceil(10);
    let share: f64 = sorted[..top].iter().sum::<f64>() / total;
    share * values.len() as f64 / top as f64
}

/// Every mode with |m_k| <= max_mode, one of each pair +-m, in a fixed
/// order (shorter |m| first).
pub fn modes(max_mode: u32) -> Vec<[i32; 3]> {
    let r = max_mode as i32;
    let mut out = Vec::new();
    for a in -r..=r {
        for b in -r..=r {
            for c in -r..=r {
                let m = [a, b, c];
                let first = m.iter().copied().find(|&x| x != 0);
                if first.is_some_and(|x| x > 0) {
                    out.push(m);
                }
            }
        }
    }
    out.sort_by_key(|m| (m.iter().map(|x| x * x).sum::<i32>(), *m));
    out
}

/// The unit normal (first component >= 0) and psi (degrees) of mode `m` in
/// the cell `h` (columns the cell vectors).
pub fn mode_angle(h: &Matrix3<f64>, m: [i32; 3]) -> Option<(Vector3<f64>, f64)> {
    let inv = h.try_inverse()?;
    let k = inv.transpose() * Vector3::new(m[0] as f64, m[1] as f64, m[2] as f64);
    let mut n = k.try_normalize(0.0)?;
    if n[0] < 0.0 {
        n = -n;
    }
    Some((n, n[0].clamp(0.0, 1.0).acos().to_degrees()))
}

/// Every angle psi a band of the cell `h` can take with |m_k| <= max_mode,
/// with its mode, by increasing psi.
pub fn allowed_angles(h: &Matrix3<f64>, max_mode: u32) -> Vec<([i32; 3], f64)> {
    let mut out: Vec<([i32; 3], f64)> = modes(max_mode)
        .into_iter()
        .filter_map(|m| mode_angle(h, m).map(|(_, psi)| (m, psi)))
        .collect();
    out.sort_by(|a, b| a.1.total_cmp(&b.1));
    out
}

/// The allowed angle nearest `psi_deg`, with its mode.
pub fn nearest_allowed(h: &Matrix3<f64>, max_mode: u32, psi_deg: f64) -> Option<([i32; 3], f64)> {
    allowed_angles(h, max_mode)
        .into_iter()
        .min_by(|a, b| (a.1 - psi_deg).abs().total_cmp(&(b.1 - psi_deg).abs()))
}

/// The band measures of `values` at scaled positions `scaled` in the cell
/// `h`, over the modes up to `max_mode` (>= 1).
pub fn band_measure(
    h: &Matrix3<f64>,
    scaled: &[Vector3<f64>],
    values: &[f64],
    max_mode: u32,
) -> Result<BandMeasure, AnalysisError> {
    let n = values.len();
    if scaled.len() != n || n == 0 {
        return Err(AnalysisError::InvalidInput(format!(
            "band measure: {n} values at {} positions (both must be equal and > 0)",
            scaled.len()
        )));
    }
    if max_mode == 0 || values.iter().any(|v| !v.is_finite()) {
        return Err(AnalysisError::InvalidInput(format!(
            "band measure: max_mode {max_mode} must be >= 1 and every value finite"
        )));
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let dev: Vec<f64> = values.iter().map(|v| v - mean).collect();
    let total: f64 = values.iter().sum();
    let spread: f64 = dev.iter().map(|d| d.abs()).sum();
    let mut best = ([1, 0, 0], 0.0);
    if spread > 0.0 && total.abs() > 0.0 {
        for m in modes(max_mode) {
            let (mut re, mut im) = (0.0, 0.0);
            for (s, d) in scaled.iter().zip(&dev) {
                let phase = std::f64::consts::TAU
                    * (m[0] as f64 * s[0] + m[1] as f64 * s[1] + m[2] as f64 * s[2]);
                let (sin, cos) = phase.sin_cos();
                re += d * cos;
                im += d * sin;
            }
            let contrast = 2.0 * (re * re + im * im).sqrt() / total.abs();
            if contrast > best.1 {
                best = (m, contrast);
            }
        }
    }
    let (normal, psi_deg) = mode_angle(h, best.0).ok_or_else(|| {
        AnalysisError::InvalidInput("band measure: the cell matrix is singular".into())
    })?;
    let positive: Vec<f64> = values.iter().map(|v| v.max(0.0)).collect();
    Ok(BandMeasure {
        mean,
        index: localization_index(&positive),
        contrast: best.1,
        mode: best.0,
        normal: [normal[0], normal[1], normal[2]],
        psi_deg,
    })
}

/// The first frame of a sequence whose band mode's contrast reaches a
/// criterion: the observed onset, bracketed by the frame before it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObservedBand {
    /// gamma/Delta0 of the first frame at or above the threshold.
    pub gamma_over_delta0: f64,
    /// The frame before it (below the threshold) and it; the first is
    /// None when the first frame is already above.
    pub bracket: [Option<f64>; 2],
    pub psi_deg: f64,
    pub mode: [i32; 3],
    pub contrast: f64,
}

/// The observed onset in `frames` (gamma/Delta0 ascending, each with its
/// measure), or None when no frame's contrast reaches `contrast`.
pub fn observed_onset(frames: &[(f64, BandMeasure)], contrast: f64) -> Option<ObservedBand> {
    let k = frames.iter().position(|(_, b)| b.contrast >= contrast)?;
    let (g, b) = frames[k];
    Some(ObservedBand {
        gamma_over_delta0: g,
        bracket: [k.checked_sub(1).map(|p| frames[p].0), Some(g)],
        psi_deg: b.psi_deg,
        mode: b.mode,
        contrast: b.contrast,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scaled positions on a jittered grid of n^3 points.
    fn grid(n: usize) -> Vec<Vector3<f64>> {
        let mut out = Vec::new();
        let mut jitter = 0.123f64;
        for a in 0..n {
            for b in 0..n {
                for c in 0..n {
                    jitter = (jitter * 997.0 + 0.311).fract();
                    let d = 0.2 * (jitter - 0.5) / n as f64;
                    out.push(Vector3::new(
                        (a as f64 + 0.5) / n as f64 + d,
                        (b as f64 + 0.5) / n as f64 - d,
                        (c as f64 + 0.5) / n as f64 + 0.5 * d,
                    ));
                }
            }
        }
        out
    }

    #[test]
    fn the_index_is_one_for_a_uniform_field_and_ten_when_a_tenth_carries_all() {
        assert_eq!(localization_index(&[2.0; 50]), 1.0);
        let mut v = vec![0.0; 100];
        v[..10].iter_mut().for_each(|x| *x = 3.0);
        assert!((localization_index(&v) - 10.0).abs() < 1e-12);
        // exponentially distributed values: the top tenth carries
        // (1 + ln 10) / 10 of the sum
        let n = 100_000;
        let e: Vec<f64> = (0..n)
            .map(|k| -((k as f64 + 0.5) / n as f64).ln())
            .collect();
        let expected = (1.0 + 10f64.ln()) / 10.0 / 0.1;
        assert!((localization_index(&e) - expected).abs() < 1e-3);
    }

    #[test]
    fn modes_are_counted_once_per_pair_and_their_angles_follow_the_cell() {
        assert_eq!(modes(1).len(), 13);
        assert_eq!(modes(3).len(), (7 * 7 * 7 - 1) / 2);
        // an orthogonal cell L = (0.9, 1, 1.1): the mode (1, 0, 1) has its
        // normal along (1/0.9, 0, 1/1.1), tan psi = 0.9 / 1.1
        let h = Matrix3::from_diagonal(&Vector3::new(0.9, 1.0, 1.1));
        let (n, psi) = mode_angle(&h, [1, 0, 1]).unwrap();
        assert!((psi - (0.9f64 / 1.1).atan().to_degrees()).abs() < 1e-12);
        assert!((n.norm() - 1.0).abs() < 1e-15 && n[1] == 0.0);
        let (_, psi) = mode_angle(&h, [1, 0, -1]).unwrap();
        assert!((psi - (0.9f64 / 1.1).atan().to_degrees()).abs() < 1e-12);
        let nearest = nearest_allowed(&h, 3, 60.0).unwrap();
        let all = allowed_angles(&h, 3);
        assert!(
            all.iter()
                .all(|(_, p)| (p - 60.0).abs() >= (nearest.1 - 60.0).abs())
        );
    }

    #[test]
    fn a_cosine_field_gives_its_mode_and_contrast() {
        let s = grid(16);
        let h = Matrix3::new(1.0, 0.1, 0.0, 0.0, 1.1, 0.05, 0.0, 0.0, 0.95);
        for (m, c) in [([1, 0, 1], 0.6), ([2, -1, 0], 0.3), ([0, 1, 3], 0.9)] {
            let v: Vec<f64> = s
                .iter()
                .map(|s| {
                    let phase = std::f64::consts::TAU
                        * (m[0] as f64 * s[0] + m[1] as f64 * s[1] + m[2] as f64 * s[2]);
                    2.0 * (1.0 + c * (phase + 0.3).cos())
                })
                .collect();
            let b = band_measure(&h, &s, &v, 3).unwrap();
            assert_eq!(b.mode, m);
            assert!((b.contrast - c).abs() < 0.02 * c, "{m:?}: {}", b.contrast);
            assert!((b.mean - 2.0).abs() < 0.01);
            let (_, psi) = mode_angle(&h, m).unwrap();
            assert_eq!(b.psi_deg, psi);
        }
        // a uniform field has no band
        let b = band_measure(&h, &s, &vec![1.0; s.len()], 3).unwrap();
        assert_eq!(b.contrast, 0.0);
        assert_eq!(b.index, 1.0);
    }

    #[test]
    fn the_observed_onset_is_the_first_frame_at_the_criterion() {
        let b = |c: f64| BandMeasure {
            mean: 1.0,
            index: 1.0,
            contrast: c,
            mode: [1, 0, 1],
            normal: [0.7, 0.0, 0.7],
            psi_deg: 45.0,
        };
        let frames = [(0.0, b(0.1)), (0.1, b(0.3)), (0.2, b(0.6)), (0.3, b(0.4))];
        let o = observed_onset(&frames, 0.5).unwrap();
        assert_eq!(o.gamma_over_delta0, 0.2);
        assert_eq!(o.bracket, [Some(0.1), Some(0.2)]);
        assert!(observed_onset(&frames, 0.7).is_none());
        assert_eq!(
            observed_onset(&frames, 0.05).unwrap().bracket,
            [None, Some(0.0)]
        );
    }

    #[test]
    fn bad_input_is_refused() {
        let h = Matrix3::identity();
        let s = grid(3);
        assert!(band_measure(&h, &s, &[1.0; 5], 3).is_err());
        assert!(band_measure(&h, &s, &vec![1.0; s.len()], 0).is_err());
        let mut v = vec![1.0; s.len()];
        v[3] = f64::NAN;
        assert!(band_measure(&h, &s, &v, 3).is_err());
    }
}
