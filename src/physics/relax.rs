//! Relaxation to mechanical equilibrium with FIRE (Bitzek et al. 2006, with the
//! FIRE 2.0 restart of Guenole et al. 2020), optionally under an isotropic
//! pressure servo that strains the cell each iteration.

use super::error::{PhysicsError, check};
use super::system::System;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// When a state counts as relaxed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelaxCriteria {
    /// Unbalanced-force ratio (mean |net force| / mean |contact force|).
    pub unbalanced: f64,
    /// Kinetic energy over elastic energy.
    pub kinetic: f64,
    /// Relative stress tolerance of a servo, |p - p_target| / p_target.
    pub stress: f64,
    /// Iteration cap.
    pub max_iterations: u64,
}

impl Default for RelaxCriteria {
    fn default() -> Self {
        Self {
            unbalanced: 1e-4,
            kinetic: 1e-8,
            stress: 1e-3,
            max_iterations: 200_000,
        }
    }
}

/// FIRE constants (defaults of Bitzek et al.); `dt_max` is a multiple of the
/// engine's time step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FireParams {
    pub dt_max_factor: f64,
    pub n_delay: u32,
    pub f_inc: f64,
    pub f_dec: f64,
    pub alpha_start: f64,
    pub f_alpha: f64,
}

impl Default for FireParams {
    fn default() -> Self {
        Self {
            dt_max_factor: 2.5,
            n_delay: 5,
            f_inc: 1.1,
            f_dec: 0.5,
            alpha_start: 0.1,
            f_alpha: 0.99,
        }
    }
}

/// Isotropic pressure control: each iteration the cell is strained by
/// dEps = -gain (p_target - p) / K_affine I / 3-ish, K_affine the Voigt bulk
/// modulus of the contacts (so the step never overshoots), capped at `max_strain`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PressureServo {
    /// Target mean pressure (Pa), > 0.
    pub pressure: f64,
    /// Fraction of the estimated correction applied per iteration, in (0, 1].
    pub gain: f64,
    /// Largest strain increment per iteration (per axis).
    pub max_strain: f64,
}

/// What a relaxation reached.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelaxReport {
    pub iterations: u64,
    pub unbalanced: f64,
    pub kinetic_ratio: f64,
    pub pressure: f64,
    pub converged: bool,
}

/// Relax `system` with FIRE until `criteria` hold (or the cap is hit: then
/// `converged` is false, and the caller decides whether that is an error).
pub fn fire(
    system: &mut System,
    criteria: &RelaxCriteria,
    fire: &FireParams,
    servo: Option<&PressureServo>,
) -> Result<RelaxReport, PhysicsError> {
    if let Some(s) = servo {
        check(
            "servo pressure",
            s.pressure,
            s.pressure > 0.0,
            "must be > 0 Pa",
        )?;
        check(
            "servo gain",
            s.gain,
            s.gain > 0.0 && s.gain <= 1.0,
            "must lie in (0, 1]",
        )?;
    }
    let dt0 = system.dt();
    let dt_max = (dt0 * fire.dt_max_factor).min(dt0 / system.params().time_step_fraction);
    let mut dt = dt0;
    let mut alpha = fire.alpha_start;
    let mut positive = 0u32;
    let mut report = RelaxReport {
        iterations: 0,
        unbalanced: f64::INFINITY,
        kinetic_ratio: f64::INFINITY,
        pressure: 0.0,
        converged: false,
    };
    let frictional = system.frictional();
    for it in 0..criteria.max_iterations {
        let p = &mut system.particles;
        let (mut power, mut v2, mut f2, mut w2, mut t2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..p.len() {
            power += p.force[i].dot(&p.velocity[i]);
            v2 += p.velocity[i].norm_squared();
            f2 += p.force[i].norm_squared();
            if frictional {
                power += p.torque[i].dot(&p.spin[i]);
                w2 += p.spin[i].norm_squared();
                t2 += p.torque[i].norm_squared();
            }
        }
        if power > 0.0 {
            let (cv, cw) = (
                if f2 > 0.0 {
                    alpha * (v2 / f2).sqrt()
                } else {
                    0.0
                },
                if t2 > 0.0 {
                    alpha * (w2 / t2).sqrt()
                } else {
                    0.0
                },
            );
            for i in 0..p.len() {
                p.velocity[i] = p.velocity[i] * (1.0 - alpha) + p.force[i] * cv;
                if frictional {
                    p.spin[i] = p.spin[i] * (1.0 - alpha) + p.torque[i] * cw;
                }
            }
            positive += 1;
            if positive > fire.n_delay {
                dt = (dt * fire.f_inc).min(dt_max);
                alpha *= fire.f_alpha;
            }
        } else {
            positive = 0;
            dt = (dt * fire.f_dec).max(0.02 * dt0);
            alpha = fire.alpha_start;
            p.velocity.iter_mut().for_each(|v| *v = Vector3::zeros());
            p.spin.iter_mut().for_each(|w| *w = Vector3::zeros());
        }
        if let Some(s) = servo {
            let pressure = system.stress().pressure();
            let k = system.affine_bulk_modulus();
            // volumetric correction (p - target)/K, a third per axis; tension positive
            let mut e = if k > 0.0 {
                s.gain * (pressure - s.pressure) / (3.0 * k)
            } else {
                -s.max_strain
            };
            e = e.clamp(-s.max_strain, s.max_strain);
            system.deform(&(Matrix3::identity() * e))?;
        }
        system.set_dt(dt)?;
        system.step()?;
        if it % 10 == 0 || it + 1 == criteria.max_iterations {
            let stress = system.stress();
            let elastic = system.elastic_energy();
            report = RelaxReport {
                iterations: it + 1,
                unbalanced: system.unbalanced_force_ratio(),
                kinetic_ratio: if elastic > 0.0 {
                    system.kinetic_energy() / elastic
                } else {
                    f64::INFINITY
                },
                pressure: stress.pressure(),
                converged: false,
            };
            let stress_ok = servo.is_none_or(|s| {
                (report.pressure - s.pressure).abs() <= criteria.stress * s.pressure
            });
            if system.contact_count() > 0
                && report.unbalanced <= criteria.unbalanced
                && report.kinetic_ratio <= criteria.kinetic
                && stress_ok
            {
                report.converged = true;
                break;
            }
        }
    }
    system.set_dt(dt0)?;
    Ok(report)
}
