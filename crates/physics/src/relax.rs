//! Relaxation to mechanical equilibrium with FIRE (Bitzek et al. 2006, with the
//! FIRE 2.0 restart of Guenole et al. 2020), optionally under an isotropic
//! pressure servo that strains the cell each iteration.

use super::error::{PhysicsError, check};
use super::stress::Stress;
use super::system::System;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;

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
/// engine's time step. Also the parameters of the damped-dynamics scheme.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(into = "FireParamsFields", try_from = "FireParamsFields")]
pub struct FireParams {
    /// The minimiser: FIRE (default) or damped dynamics. Not part of a task
    /// key when it is the default, so stores made before it existed stay valid.
    pub scheme: Scheme,
    /// Cundall's local non-viscous damping coefficient of the damped-dynamics
    /// scheme, in (0, 1): each force component is reduced by
    /// local_damping x |F| against the velocity (PFC and YADE use 0.7).
    pub local_damping: f64,
    /// Background viscous damping of the damped-dynamics scheme: the fraction
    /// of every velocity and spin removed per engine step, in [0, 0.1). Local
    /// damping scales with the net force, so a motion that meets no force is
    /// never damped by it: rattlers resting on two nearly unloaded contacts
    /// kept spinning and K/E at 1e-10 under a probe, which then missed the
    /// kinetic criterion (docs/physics.md); a sphere between two opposed
    /// contacts spinning about their line meets no torque at all
    /// (Hertz-Mindlin has no twisting resistance). 1e-3 per step is a damping ratio
    /// of ~3% at the contact frequency (~430 steps per period at 200 kPa),
    /// small beside local damping's, and removes a free spin's energy by
    /// 1e-2 in 2300 steps.
    pub viscous_damping: f64,
    pub dt_max_factor: f64,
    pub n_delay: u32,
    pub f_inc: f64,
    pub f_dec: f64,
    pub alpha_start: f64,
    pub f_alpha: f64,
}

/// How [`FireParams`] reads and writes (pipeline files, task keys): the
/// damped-dynamics parameters appear only with that scheme, so FIRE tasks
/// keep the keys they had before those parameters existed, and damped-
/// dynamics tasks changed their keys when the viscous damping was added.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct FireParamsFields {
    #[serde(skip_serializing_if = "Scheme::is_fire")]
    scheme: Scheme,
    #[serde(skip_serializing_if = "is_default_damping")]
    local_damping: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    viscous_damping: Option<f64>,
    dt_max_factor: f64,
    n_delay: u32,
    f_inc: f64,
    f_dec: f64,
    alpha_start: f64,
    f_alpha: f64,
}

impl Default for FireParamsFields {
    fn default() -> Self {
        FireParams::default().into()
    }
}

impl From<FireParams> for FireParamsFields {
    fn from(p: FireParams) -> Self {
        let damped = p.scheme == Scheme::DampedDynamics;
        Self {
            scheme: p.scheme,
            local_damping: p.local_damping,
            viscous_damping: damped.then_some(p.viscous_damping),
            dt_max_factor: p.dt_max_factor,
            n_delay: p.n_delay,
            f_inc: p.f_inc,
            f_dec: p.f_dec,
            alpha_start: p.alpha_start,
            f_alpha: p.f_alpha,
        }
    }
}

impl FireParams {
    /// The damped-dynamics constants (FIRE's own are the literature's and
    /// not checked): keys relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.scheme != Scheme::DampedDynamics {
            return Ok(());
        }
        let c = self.local_damping;
        check("local_damping", c, c > 0.0 && c < 1.0, "must lie in (0, 1)")?;
        let v = self.viscous_damping;
        check(
            "viscous_damping",
            v,
            (0.0..0.1).contains(&v),
            "must lie in [0, 0.1)",
        )
    }
}

impl TryFrom<FireParamsFields> for FireParams {
    type Error = String;
    fn try_from(f: FireParamsFields) -> Result<Self, String> {
        // FIRE ignores it: its default is accepted (a file listing every key),
        // another value would be a setting that does nothing
        if f.scheme == Scheme::Fire
            && f.viscous_damping
                .is_some_and(|v| v != DEFAULT_VISCOUS_DAMPING)
        {
            return Err(format!(
                "viscous_damping = {}: applies only to scheme = \"damped_dynamics\" (this one is \"fire\")",
                f.viscous_damping.unwrap_or_default()
            ));
        }
        Ok(Self {
            scheme: f.scheme,
            local_damping: f.local_damping,
            viscous_damping: f.viscous_damping.unwrap_or(DEFAULT_VISCOUS_DAMPING),
            dt_max_factor: f.dt_max_factor,
            n_delay: f.n_delay,
            f_inc: f.f_inc,
            f_dec: f.f_dec,
            alpha_start: f.alpha_start,
            f_alpha: f.f_alpha,
        })
    }
}

/// How a state is relaxed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scheme {
    /// FIRE (Bitzek et al. 2006): inertial descent with velocity mixing and
    /// an adaptive time step.
    #[default]
    Fire,
    /// Plain dynamics at the engine's time step with local non-viscous
    /// damping (Cundall and Strack 1979): the classic DEM quasi-static scheme.
    DampedDynamics,
}

impl Scheme {
    fn is_fire(&self) -> bool {
        *self == Scheme::Fire
    }
}

/// Default of [`FireParams::local_damping`].
pub const DEFAULT_LOCAL_DAMPING: f64 = 0.7;

fn is_default_damping(v: &f64) -> bool {
    *v == DEFAULT_LOCAL_DAMPING
}

/// Default of [`FireParams::viscous_damping`].
pub const DEFAULT_VISCOUS_DAMPING: f64 = 1e-3;

impl Default for FireParams {
    fn default() -> Self {
        Self {
            scheme: Scheme::Fire,
            local_damping: DEFAULT_LOCAL_DAMPING,
            viscous_damping: DEFAULT_VISCOUS_DAMPING,
            dt_max_factor: 2.5,
            n_delay: 5,
            f_inc: 1.1,
            f_dec: 0.5,
            alpha_start: 0.1,
            f_alpha: 0.99,
        }
    }
}

/// A stress (or volume) controller that strains the cell between minimiser
/// iterations. Steps are sized with the affine stiffness of the contacts, an
/// upper bound on the packing's, so a gain <= 1 does not overshoot.
pub trait Servo {
    /// Strain increment to impose before the next iteration.
    fn strain(&mut self, system: &System, stress: &Stress) -> Matrix3<f64>;
    /// Relative error of the controlled quantity (0 on target).
    fn error(&self, system: &System, stress: &Stress) -> f64;
    /// True for a servo that never strains the cell and reads no stress to
    /// decide so: a relaxation then skips both the stress and the (zero)
    /// strain increment each iteration.
    fn holds_cell(&self) -> bool {
        false
    }
}

/// No servo: the cell stays as it is (probes hold every strain component;
/// relaxations at fixed volume).
#[derive(Debug, Clone, Copy, Default)]
pub struct FixedCell;

impl Servo for FixedCell {
    fn strain(&mut self, _: &System, _: &Stress) -> Matrix3<f64> {
        Matrix3::zeros()
    }
    fn error(&self, _: &System, _: &Stress) -> f64 {
        0.0
    }
    fn holds_cell(&self) -> bool {
        true
    }
}

/// Affine stiffness, refreshed every few iterations (it changes slowly and
/// costs a pass over the contacts).
#[derive(Debug, Clone, Default)]
struct StiffnessCache {
    c: Matrix3<f64>,
    age: u32,
}

impl StiffnessCache {
    fn get(&mut self, system: &System) -> Matrix3<f64> {
        if self.age == 0 || self.age >= 20 || self.c == Matrix3::zeros() {
            self.c = system.affine_normal_stiffness();
            self.age = 0;
        }
        self.age += 1;
        self.c
    }
}

/// Isotropic pressure control: dEps = e I with e = gain (p - target) / (tr C / 3).
#[derive(Debug, Clone)]
pub struct PressureServo {
    /// Target mean pressure (Pa), > 0.
    pub pressure: f64,
    /// Fraction of the estimated correction applied per iteration, in (0, 1].
    pub gain: f64,
    /// Largest strain increment per iteration (per axis).
    pub max_strain: f64,
    cache: StiffnessCache,
}

impl PressureServo {
    pub fn new(pressure: f64, gain: f64, max_strain: f64) -> Result<Self, PhysicsError> {
        check("servo pressure", pressure, pressure > 0.0, "must be > 0 Pa")?;
        check(
            "servo gain",
            gain,
            gain > 0.0 && gain <= 1.0,
            "must lie in (0, 1]",
        )?;
        check(
            "servo max_strain",
            max_strain,
            max_strain > 0.0 && max_strain < 0.01,
            "must lie in (0, 0.01)",
        )?;
        Ok(Self {
            pressure,
            gain,
            max_strain,
            cache: StiffnessCache::default(),
        })
    }
}

impl Servo for PressureServo {
    fn strain(&mut self, system: &System, stress: &Stress) -> Matrix3<f64> {
        // dp = -(1/3) sum_ij C_iijj e for e on every axis
        let k = self.cache.get(system).sum() / 3.0;
        let e = if k > 0.0 {
            self.gain * (stress.pressure() - self.pressure) / k
        } else {
            -self.max_strain
        };
        Matrix3::identity() * e.clamp(-self.max_strain, self.max_strain)
    }

    fn error(&self, _system: &System, stress: &Stress) -> f64 {
        (stress.pressure() - self.pressure).abs() / self.pressure
    }
}

/// How the lateral cell lengths follow during triaxial compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ServoMode {
    /// Constant mean pressure p = p0 (the paper's).
    #[default]
    MeanPressure,
    /// Constant lateral stress sigma22 = sigma33 = -p0.
    LateralStress,
}

/// Lateral servo of a triaxial test: moves eps22 and eps33 only.
#[derive(Debug, Clone)]
pub struct TriaxialServo {
    pub mode: ServoMode,
    pub pressure: f64,
    pub gain: f64,
    pub max_strain: f64,
    cache: StiffnessCache,
}

impl TriaxialServo {
    pub fn new(
        mode: ServoMode,
        pressure: f64,
        gain: f64,
        max_strain: f64,
    ) -> Result<Self, PhysicsError> {
        let iso = PressureServo::new(pressure, gain, max_strain)?;
        Ok(Self {
            mode,
            pressure: iso.pressure,
            gain: iso.gain,
            max_strain: iso.max_strain,
            cache: StiffnessCache::default(),
        })
    }
}

impl Servo for TriaxialServo {
    fn strain(&mut self, system: &System, stress: &Stress) -> Matrix3<f64> {
        let c = self.cache.get(system);
        let s = stress.total();
        let (e2, e3) = match self.mode {
            ServoMode::MeanPressure => {
                // dp = -(1/3) sum_i (C_i2 + C_i3) e
                let k = (c.column(1).sum() + c.column(2).sum()) / 3.0;
                let e = if k > 0.0 {
                    self.gain * (stress.pressure() - self.pressure) / k
                } else {
                    -self.max_strain
                };
                (e, e)
            }
            ServoMode::LateralStress => {
                // [C22 C23; C32 C33] (e2, e3) = gain (target - sigma)
                let m = nalgebra::Matrix2::new(c[(1, 1)], c[(1, 2)], c[(2, 1)], c[(2, 2)]);
                let rhs =
                    nalgebra::Vector2::new(-self.pressure - s[(1, 1)], -self.pressure - s[(2, 2)])
                        * self.gain;
                match m.try_inverse() {
                    Some(inv) => {
                        let e = inv * rhs;
                        (e[0], e[1])
                    }
                    None => (-self.max_strain, -self.max_strain),
                }
            }
        };
        let mut d = Matrix3::zeros();
        d[(1, 1)] = e2.clamp(-self.max_strain, self.max_strain);
        d[(2, 2)] = e3.clamp(-self.max_strain, self.max_strain);
        d
    }

    fn error(&self, _system: &System, stress: &Stress) -> f64 {
        let s = stress.total();
        match self.mode {
            ServoMode::MeanPressure => (stress.pressure() - self.pressure).abs() / self.pressure,
            ServoMode::LateralStress => {
                ((s[(1, 1)] + self.pressure).abs()).max((s[(2, 2)] + self.pressure).abs())
                    / self.pressure
            }
        }
    }
}

/// Volume control with a pressure ceiling: strain isotropically towards a
/// solid fraction, but never compress past `pressure_cap` (the packing has
/// jammed below the target). Whichever constraint binds first holds.
#[derive(Debug, Clone)]
pub struct CappedVolumeServo {
    pub solid_fraction: f64,
    pressure: PressureServo,
}

impl CappedVolumeServo {
    pub fn new(
        solid_fraction: f64,
        pressure_cap: f64,
        max_strain: f64,
    ) -> Result<Self, PhysicsError> {
        check(
            "solid fraction",
            solid_fraction,
            solid_fraction > 0.0 && solid_fraction < 0.75,
            "must lie in (0, 0.75)",
        )?;
        Ok(Self {
            solid_fraction,
            pressure: PressureServo::new(pressure_cap, 0.5, max_strain)?,
        })
    }

    fn phi(system: &System) -> f64 {
        system.particles.solid_volume() / system.cell().volume()
    }
}

impl Servo for CappedVolumeServo {
    fn strain(&mut self, system: &System, stress: &Stress) -> Matrix3<f64> {
        // V ~ exp(3 e): e = ln(phi / phi_target) / 3 reaches the target exactly
        let max = self.pressure.max_strain;
        let e_volume = ((Self::phi(system) / self.solid_fraction).ln() / 3.0).clamp(-max, max);
        let e_pressure = self.pressure.strain(system, stress)[(0, 0)];
        // both are negative while compressing: the smaller compression wins
        Matrix3::identity() * e_volume.max(e_pressure)
    }

    fn error(&self, system: &System, stress: &Stress) -> f64 {
        let volume = (Self::phi(system) - self.solid_fraction).abs() / self.solid_fraction;
        volume.min(self.pressure.error(system, stress))
    }
}

/// What a relaxation reached.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RelaxReport {
    pub iterations: u64,
    pub unbalanced: f64,
    pub kinetic_ratio: f64,
    pub pressure: f64,
    /// Relative error of the servo's target (0 without a servo).
    pub stress_error: f64,
    pub converged: bool,
}

/// Relax `system` with the scheme of `params` until `criteria` hold (or the
/// cap is hit: then `converged` is false).
pub fn relax(
    system: &mut System,
    criteria: &RelaxCriteria,
    params: &FireParams,
    servo: Option<&mut dyn Servo>,
) -> Result<RelaxReport, PhysicsError> {
    match params.scheme {
        Scheme::Fire => fire(system, criteria, params, servo),
        Scheme::DampedDynamics => damped_dynamics(system, criteria, params, servo),
    }
}

/// What a relaxation has reached after `iterations`; an error when the servo
/// has lost its target.
fn measure(
    system: &System,
    iterations: u64,
    servo: Option<&dyn Servo>,
    criteria: &RelaxCriteria,
) -> Result<RelaxReport, PhysicsError> {
    let stress = system.stress();
    let elastic = system.elastic_energy();
    let mut report = RelaxReport {
        iterations,
        unbalanced: system.unbalanced_force_ratio(),
        // a state with no elastic energy is relaxed only when at rest
        kinetic_ratio: match (elastic > 0.0, system.kinetic_energy()) {
            (true, k) => k / elastic,
            (false, 0.0) => 0.0,
            _ => f64::INFINITY,
        },
        pressure: stress.pressure(),
        stress_error: servo.map_or(0.0, |s| s.error(system, &stress)),
        converged: false,
    };
    if !report.stress_error.is_finite() || (iterations > 1000 && report.stress_error > 10.0) {
        return Err(PhysicsError::ServoLost {
            iterations,
            error: report.stress_error,
        });
    }
    report.converged = report.unbalanced <= criteria.unbalanced
        && report.kinetic_ratio <= criteria.kinetic
        && report.stress_error <= criteria.stress;
    Ok(report)
}

/// Damped dynamics: velocity-Verlet steps at the engine's time step, after
/// each of which every velocity component loses local_damping x |F| dt / m
/// (never more than it has: damping stops a particle, it does not reverse
/// it); the same for spins with torques when the system is frictional. A
/// particle with no contact is stopped outright.
pub fn damped_dynamics(
    system: &mut System,
    criteria: &RelaxCriteria,
    params: &FireParams,
    servo: Option<&mut dyn Servo>,
) -> Result<RelaxReport, PhysicsError> {
    with_stress_tracked(system, servo, |system, servo| {
        damped_iterations(system, criteria, params, servo)
    })
}

/// Run a relaxation; if its servo strains the cell (and so reads the stress
/// every iteration), with the kernel summing the stress as it goes
/// ([`System::track_stress`]), then the old setting back.
fn with_stress_tracked<R>(
    system: &mut System,
    servo: Option<&mut dyn Servo>,
    relaxation: impl FnOnce(&mut System, Option<&mut dyn Servo>) -> R,
) -> R {
    let tracking = system.tracking_stress();
    system.track_stress(tracking || servo.as_deref().is_some_and(|s| !s.holds_cell()));
    let result = relaxation(system, servo);
    system.track_stress(tracking);
    result
}

fn damped_iterations(
    system: &mut System,
    criteria: &RelaxCriteria,
    params: &FireParams,
    mut servo: Option<&mut dyn Servo>,
) -> Result<RelaxReport, PhysicsError> {
    params.validate()?;
    let c = params.local_damping;
    let keep = 1.0 - params.viscous_damping;
    let frictional = system.frictional();
    let mut report = measure(system, 0, servo.as_deref(), criteria)?;
    if report.converged {
        return Ok(report);
    }
    for it in 0..criteria.max_iterations {
        if let Some(s) = servo.as_deref_mut().filter(|s| !s.holds_cell()) {
            let stress = system.stress();
            let d = s.strain(system, &stress);
            system.deform(&d)?;
        }
        system.step()?;
        let dt = system.dt();
        let damp = |v: &mut Vector3<f64>, f: &Vector3<f64>, inv_m: f64| {
            for k in 0..3 {
                let dv = c * f[k].abs() * dt * inv_m;
                v[k] = if v[k].abs() <= dv {
                    0.0
                } else {
                    v[k] - dv * v[k].signum()
                };
            }
        };
        let p = &mut system.particles;
        for i in 0..p.len() {
            // a particle with no contact (a rattler in its cage) feels no
            // force, so local damping never stops it: stop it here
            if p.force[i] == Vector3::zeros() {
                p.velocity[i] = Vector3::zeros();
                p.spin[i] = Vector3::zeros();
                continue;
            }
            damp(&mut p.velocity[i], &p.force[i], p.inv_mass[i]);
            if frictional {
                damp(&mut p.spin[i], &p.torque[i], p.inv_inertia[i]);
            }
            // the background: what meets no force is damped too
            p.velocity[i] *= keep;
            p.spin[i] *= keep;
        }
        if it % 10 == 0 || it + 1 == criteria.max_iterations {
            report = measure(system, it + 1, servo.as_deref(), criteria)?;
            if report.converged {
                break;
            }
        }
    }
    Ok(report)
}

/// Relax `system` with FIRE until `criteria` hold (or the cap is hit: then
/// `converged` is false, and the caller decides whether that is an error).
pub fn fire(
    system: &mut System,
    criteria: &RelaxCriteria,
    fire: &FireParams,
    servo: Option<&mut dyn Servo>,
) -> Result<RelaxReport, PhysicsError> {
    with_stress_tracked(system, servo, |system, servo| {
        fire_iterations(system, criteria, fire, servo)
    })
}

fn fire_iterations(
    system: &mut System,
    criteria: &RelaxCriteria,
    fire: &FireParams,
    mut servo: Option<&mut dyn Servo>,
) -> Result<RelaxReport, PhysicsError> {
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
        stress_error: 0.0,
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
        if it % 100 == 0 {
            // FIRE grows its step up to dt_max: that one must be stable
            system.check_time_step(dt_max, "largest FIRE")?;
        }
        if let Some(s) = servo.as_deref_mut().filter(|s| !s.holds_cell()) {
            let stress = system.stress();
            let d = s.strain(system, &stress);
            system.deform(&d)?;
        }
        system.set_dt(dt)?;
        system.step()?;
        if it % 10 == 0 || it + 1 == criteria.max_iterations {
            report = measure(system, it + 1, servo.as_deref(), criteria)?;
            if report.converged {
                break;
            }
        }
    }
    system.set_dt(dt0)?;
    Ok(report)
}
