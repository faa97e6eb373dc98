//! Preparation (SPEC section 5): random spheres, stage 1 frictionless isotropic
//! compression to a solid fraction near jamming, stage 2 stress-controlled
//! isotropic compression with friction to p0; the three Delta0 estimates.

use super::{
    Level, Monitor, Observables, PackingState, Sample, StageError, coordination_without_rattlers,
};
use crate::physics::packing::random_gas;
use crate::physics::relax::{
    CappedVolumeServo, FireParams, FixedCell, PressureServo, RelaxCriteria, RelaxReport, Servo,
    relax,
};
use crate::physics::{EngineParams, Material, Particles, System};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use shearband_params::{ParamError, require};

/// Parameters of the preparation, with the paper's scene as defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PrepareParams {
    /// Number of spheres.
    pub particles: usize,
    /// Seed of the random initial positions.
    pub seed: u64,
    /// Sphere radius (m).
    pub radius: f64,
    pub material: Material,
    /// Friction coefficient of stage 2 (stage 1 is frictionless).
    pub friction: f64,
    /// Target isotropic pressure p0 (Pa).
    pub pressure: f64,
    /// Solid fraction of the random initial gas, in (0, 0.3].
    pub initial_solid_fraction: f64,
    /// Solid fraction that ends stage 1 (just below or at jamming).
    pub stage1_solid_fraction: f64,
    /// Stage 1 stops compressing at this pressure (Pa): the packing has jammed
    /// below the target solid fraction. "Pressure ~ 0": 1e4 Pa here, p0 / 20
    /// of the default p0; in a pipeline file a missing key means p0 / 20 of
    /// the file's own p0.
    pub stage1_pressure_cap: f64,
    /// How stage 1 ends (docs/physics.md, "Preparation"): by default the
    /// frictionless packing is compacted at `stage1_compaction_pressure`,
    /// unloaded to `stage1_pressure_cap` and relaxed there, which converges;
    /// "capped_volume" relaxes under the cap directly, where a packing near
    /// jamming creeps and its state is set by the iteration cap.
    pub stage1_protocol: Stage1Protocol,
    /// Pressure (Pa) the default stage 1 compacts at before unloading
    /// (absent: p0, `pressure`). Only with `stage1_protocol =
    /// "compact_and_unload"`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stage1_compaction_pressure: Option<f64>,
    /// How far below `stage1_solid_fraction` jamming may happen before the
    /// target counts as unreachable.
    pub stage1_solid_fraction_tolerance: f64,
    /// Relaxation criteria of stage 1 (looser: stage 2 relaxes again) and of stage 2.
    pub stage1_relax: RelaxCriteria,
    pub relax: RelaxCriteria,
    pub fire: FireParams,
    pub engine: EngineParams,
    /// Largest strain per relaxation iteration of the compression servos.
    pub servo_max_strain: f64,
    /// Particles with fewer contacts are rattlers (removed repeatedly) in Z*.
    pub rattler_min_contacts: u32,
    /// Decompression estimate of Delta0: number of steps and volumetric strain per step.
    pub decompression_steps: u32,
    pub decompression_strain: f64,
}

impl Default for PrepareParams {
    fn default() -> Self {
        Self {
            particles: 2000,
            seed: 1,
            radius: 1e-4,
            material: Material::GLASS,
            friction: 0.5,
            pressure: 2e5,
            initial_solid_fraction: 0.3,
            stage1_solid_fraction: 0.64,
            stage1_pressure_cap: 1e4,
            stage1_protocol: Stage1Protocol::CompactAndUnload,
            stage1_compaction_pressure: None,
            stage1_solid_fraction_tolerance: 0.02,
            stage1_relax: RelaxCriteria {
                unbalanced: 1e-3,
                kinetic: 1e-6,
                stress: 1e-2,
                max_iterations: 400_000,
            },
            relax: RelaxCriteria {
                unbalanced: 1e-4,
                kinetic: 1e-8,
                stress: 1e-3,
                max_iterations: 400_000,
            },
            fire: FireParams::default(),
            engine: EngineParams::default(),
            servo_max_strain: 1e-4,
            rattler_min_contacts: 4,
            decompression_steps: 4,
            decompression_strain: 1e-4,
        }
    }
}

/// How stage 1 of the preparation ends (the frictionless compression to a
/// solid fraction near jamming at "pressure ~ 0").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage1Protocol {
    /// Compress towards `stage1_solid_fraction` until the pressure reaches
    /// the compaction pressure (p0 unless set) and relax there, then unload
    /// to `stage1_pressure_cap` and relax again. Held at p0 the frictionless
    /// packing compacts and relaxes in 1.2e5-2.4e5 iterations at N = 4000
    /// (the paper pipeline's seeds), unloading takes 0.8e5-1.2e5 more, and
    /// every relaxation meets its tolerances, so the state does not depend
    /// on an iteration cap.
    #[default]
    CompactAndUnload,
    /// Compress towards `stage1_solid_fraction` until the pressure reaches
    /// `stage1_pressure_cap` and relax there. Near jamming the packing keeps
    /// compacting at that low pressure (avalanches of rearrangements): at
    /// N = 4000 it does not relax within 4e5 iterations, so its state is set
    /// by the iteration cap. Kept to reproduce earlier results.
    CappedVolume,
}

impl PrepareParams {
    /// The pressure stage 1 compacts at before it unloads to its cap; none
    /// for the capped-volume protocol.
    pub fn stage1_compaction(&self) -> Option<f64> {
        match self.stage1_protocol {
            Stage1Protocol::CompactAndUnload => {
                Some(self.stage1_compaction_pressure.unwrap_or(self.pressure))
            }
            Stage1Protocol::CappedVolume => None,
        }
    }
}

/// The three estimates of Delta0 of SPEC section 2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Delta0 {
    /// (a) Volumetric strain of stage 2, ln(V_stage1 / V_stage2).
    pub stage2_volumetric: f64,
    /// (b) Affine estimate from the overlaps, 1.5 <delta>/R.
    pub overlap: f64,
    /// (c) Isotropic decompression: p^(2/3) extrapolated to zero.
    pub decompression: f64,
}

/// What the preparation reports.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PrepareReport {
    pub phi: f64,
    pub z: f64,
    pub z_no_rattlers: f64,
    pub rattlers: usize,
    pub pressure: f64,
    pub delta0: Delta0,
    pub stage1: RelaxReport,
    pub stage1_pressure: f64,
    pub stage2: RelaxReport,
    /// Whether every relaxation of the decompression that estimates Delta0
    /// (c) met its tolerances within its cap.
    pub decompression_converged: bool,
}

impl PrepareReport {
    /// Whether every relaxation of the preparation (stage 1, stage 2 and
    /// the decompression) met its tolerances within its cap.
    pub fn converged(&self) -> bool {
        self.stage1.converged && self.stage2.converged && self.decompression_converged
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Prepared {
    pub state: PackingState,
    pub report: PrepareReport,
}

/// Fewest spheres: below this a periodic cell is a few spheres wide and
/// has no bulk.
pub const MIN_PARTICLES: usize = 10;
/// Most spheres (pipelines/README.md): 579 bytes per sphere for the engine
/// makes 5.8 GB per copy of the state at this N, and one relaxation
/// iteration ~0.7 s on one core (0.07 us per sphere-step), so a stage of
/// 400 000 iterations takes days. Particle indices are 32-bit, so the engine
/// could not go past 4.29e9 anyway. The memory estimate
/// ([`crate::pipeline::spec::MemoryEstimate`]) refuses smaller N that do not
/// fit the machine.
pub const MAX_PARTICLES: usize = 10_000_000;
/// Smallest solid fraction of the random gas: the insertion grid holds
/// pi / (6 phi) bins of one diameter per sphere (52 at 0.01, each an empty
/// Vec of 24 bytes: 1.3 kB per sphere, twice the engine's state), and stage 1
/// needs at least ln(0.64 / phi) / servo_max_strain iterations to reach
/// jamming (42 000 at 0.01 and the default 1e-4, a tenth of its cap). A
/// fraction of 1e-12 would ask for a grid of 5e11 bins per sphere.
pub const MIN_INITIAL_SOLID_FRACTION: f64 = 0.01;
/// Largest solid fraction of the random gas: random insertion jams above it.
pub const MAX_INITIAL_SOLID_FRACTION: f64 = 0.3;

impl PrepareParams {
    /// Every bound of the preparation, beside its field; keys relative to
    /// this table (`particles`, `material.poisson`, `fire.local_damping`).
    pub fn validate(&self) -> Result<(), ParamError> {
        require(
            (MIN_PARTICLES..=MAX_PARTICLES).contains(&self.particles),
            "particles",
            self.particles,
            format!("must be >= {MIN_PARTICLES} and <= {MAX_PARTICLES}"),
        )?;
        let phi0 = self.initial_solid_fraction;
        require(
            (MIN_INITIAL_SOLID_FRACTION..=MAX_INITIAL_SOLID_FRACTION).contains(&phi0),
            "initial_solid_fraction",
            format!("{phi0:?}"),
            format!("must lie in [{MIN_INITIAL_SOLID_FRACTION}, {MAX_INITIAL_SOLID_FRACTION}]"),
        )?;
        require(
            self.stage1_solid_fraction > phi0 && self.stage1_solid_fraction < 0.74,
            "stage1_solid_fraction",
            self.stage1_solid_fraction,
            format!("must lie in (initial_solid_fraction = {phi0}, 0.74)"),
        )?;
        require(
            self.pressure > 0.0 && self.pressure.is_finite(),
            "pressure",
            self.pressure,
            "must be > 0 (Pa)",
        )?;
        require(
            self.radius > 0.0 && self.radius.is_finite(),
            "radius",
            self.radius,
            "must be > 0 (m)",
        )?;
        require(
            self.stage1_pressure_cap > 0.0 && self.stage1_pressure_cap < self.pressure,
            "stage1_pressure_cap",
            self.stage1_pressure_cap,
            format!("must lie in (0, pressure = {}) Pa", self.pressure),
        )?;
        if let Some(pc) = self.stage1_compaction_pressure {
            require(
                self.stage1_protocol != Stage1Protocol::CappedVolume,
                "stage1_compaction_pressure",
                pc,
                "allowed only with stage1_protocol = \"compact_and_unload\" (the default); this file sets \"capped_volume\", which has no compaction",
            )?;
        }
        if let Some(pc) = self.stage1_compaction() {
            require(
                pc > self.stage1_pressure_cap && pc.is_finite(),
                "stage1_compaction_pressure",
                pc,
                format!(
                    "must be above stage1_pressure_cap = {} Pa",
                    self.stage1_pressure_cap
                ),
            )?;
        }
        require(
            self.friction >= 0.0 && self.friction.is_finite(),
            "friction",
            self.friction,
            "must be >= 0",
        )?;
        self.material.validate().map_err(|e| e.under("material"))?;
        self.engine.validate().map_err(|e| e.under("engine"))?;
        self.fire.validate().map_err(|e| e.under("fire"))?;
        Ok(())
    }
}

/// Iterations of one FIRE round between two monitor samples.
const ROUND: u64 = 2000;

/// Relax in rounds (FIRE restarts each round; fixed size, so results do not
/// depend on the monitor), reporting a sample after each.
pub(crate) fn relax_in_rounds(
    system: &mut System,
    criteria: &RelaxCriteria,
    fire_params: &FireParams,
    servo: &mut dyn Servo,
    mut on_round: impl FnMut(&System, &RelaxReport),
) -> Result<RelaxReport, StageError> {
    let mut total = 0;
    loop {
        let round = RelaxCriteria {
            max_iterations: ROUND.min(criteria.max_iterations - total),
            ..*criteria
        };
        let mut r = relax(system, &round, fire_params, Some(servo))?;
        total += r.iterations;
        r.iterations = total;
        on_round(system, &r);
        if r.converged || total >= criteria.max_iterations {
            return Ok(r);
        }
    }
}

pub fn prepare(params: &PrepareParams, monitor: &mut dyn Monitor) -> Result<Prepared, StageError> {
    params
        .validate()
        .map_err(|e| StageError::invalid("prepare", e))?;
    let p = params;
    let (cell, positions) = random_gas(p.particles, p.radius, p.initial_solid_fraction, p.seed)?;
    let particles = Particles::new(positions, vec![p.radius; p.particles], &p.material)?;
    let mut system = System::new(cell, particles, p.material, 0.0, p.engine)?;
    let mut clock = 0u64;
    let sample = |monitor: &mut dyn Monitor,
                  stage: &'static str,
                  system: &System,
                  r: &RelaxReport,
                  clock: u64| {
        monitor.sample(
            &Sample {
                stage,
                step: clock,
                gamma: None,
                gamma_over_delta0: None,
                eps_v: None,
                p0: p.pressure,
                relax_iterations: r.iterations,
                observables: Observables::of(system),
            },
            system,
        );
    };

    // Stage 1: frictionless, volume-controlled, to phi1.
    monitor.event(
        Level::Info,
        &format!(
            "stage 1: frictionless compression to phi = {}",
            p.stage1_solid_fraction
        ),
    );
    let mut volume = CappedVolumeServo::new(
        p.stage1_solid_fraction,
        p.stage1_compaction().unwrap_or(p.stage1_pressure_cap),
        p.servo_max_strain,
    )?;
    let mut stage1 = relax_in_rounds(
        &mut system,
        &p.stage1_relax,
        &p.fire,
        &mut volume,
        |s, r| {
            clock += ROUND;
            sample(monitor, "prepare.stage1", s, r, clock);
            monitor.progress(
                0.5 * (r.iterations as f64 / p.stage1_relax.max_iterations as f64).min(1.0),
            );
        },
    )?;
    if let Some(pc) = p.stage1_compaction() {
        let phi = system.particles().solid_volume() / system.cell().volume();
        monitor.event(
            Level::Info,
            &format!(
                "stage 1: compacted at {pc:.3e} Pa to phi = {phi:.4} ({} iterations, converged: {}); unloading to {:.3e} Pa",
                stage1.iterations, stage1.converged, p.stage1_pressure_cap
            ),
        );
        let mut unload = PressureServo::new(p.stage1_pressure_cap, 0.5, p.servo_max_strain)?;
        let compaction = stage1;
        let unloaded = relax_in_rounds(
            &mut system,
            &p.stage1_relax,
            &p.fire,
            &mut unload,
            |s, r| {
                clock += ROUND;
                sample(monitor, "prepare.stage1", s, r, clock);
            },
        )?;
        // one stage-1 report: the unloaded state, both parts' iterations
        stage1 = RelaxReport {
            iterations: compaction.iterations + unloaded.iterations,
            converged: compaction.converged && unloaded.converged,
            ..unloaded
        };
    }
    let stage1_pressure = system.stress().pressure();
    let phi1 = system.particles().solid_volume() / system.cell().volume();
    if phi1 < p.stage1_solid_fraction - p.stage1_solid_fraction_tolerance {
        return Err(StageError::Failed {
            stage: "prepare",
            message: format!(
                "stage1_solid_fraction = {} cannot be reached: the packing jams at phi = {:.4} (p = {:.3e} Pa reached stage1_pressure_cap = {:.3e} Pa); allowed: at most stage1_solid_fraction_tolerance = {} above the jamming fraction",
                p.stage1_solid_fraction,
                phi1,
                stage1_pressure,
                p.stage1_pressure_cap,
                p.stage1_solid_fraction_tolerance
            ),
        });
    }
    if phi1 < p.stage1_solid_fraction - 1e-6 {
        monitor.event(
            Level::Info,
            &format!(
                "stage 1 jammed at phi = {phi1:.4}, p = {stage1_pressure:.3e} Pa, before phi = {}",
                p.stage1_solid_fraction
            ),
        );
    }
    if !stage1.converged {
        monitor.event(
            Level::Warning,
            &format!("stage 1 did not converge: {stage1:?}"),
        );
    }
    let v1 = system.cell().volume();

    // Stage 2: friction on, pressure-controlled, to p0.
    monitor.event(
        Level::Info,
        &format!(
            "stage 2: compression with mu = {} to p0 = {} Pa",
            p.friction, p.pressure
        ),
    );
    system.set_friction(p.friction)?;
    let mut servo = PressureServo::new(p.pressure, 0.5, p.servo_max_strain)?;
    let stage2 = relax_in_rounds(&mut system, &p.relax, &p.fire, &mut servo, |s, r| {
        clock += ROUND;
        sample(monitor, "prepare.stage2", s, r, clock);
        monitor
            .progress(0.5 + 0.4 * (r.iterations as f64 / p.relax.max_iterations as f64).min(1.0));
    })?;
    if !stage2.converged {
        monitor.event(
            Level::Warning,
            &format!("stage 2 did not converge within its cap: {stage2:?}"),
        );
    }
    let v2 = system.cell().volume();

    let obs = Observables::of(&system);
    let (z_no_rattlers, rattlers) = coordination_without_rattlers(&system, p.rattler_min_contacts);
    let (decompression, decompression_converged) = decompression_delta0(&system, p)?;
    if !decompression_converged {
        monitor.event(
            Level::Warning,
            "a relaxation of the decompression (Delta0 estimate c) did not converge within its cap",
        );
    }
    let delta0 = Delta0 {
        stage2_volumetric: (v1 / v2).ln(),
        overlap: 1.5 * system.mean_overlap() / p.radius,
        decompression,
    };
    monitor.progress(1.0);
    monitor.event(
        Level::Info,
        &format!(
            "prepared: phi = {:.4}, Z = {:.3}, Z* = {:.3}, p = {:.4e} Pa, Delta0 = {:.3e} (stage 2) {:.3e} (overlap) {:.3e} (decompression)",
            obs.phi, obs.z, z_no_rattlers, obs.pressure, delta0.stage2_volumetric, delta0.overlap, delta0.decompression
        ),
    );
    let reference_lengths = system.cell().lengths();
    Ok(Prepared {
        report: PrepareReport {
            phi: obs.phi,
            z: obs.z,
            z_no_rattlers,
            rattlers,
            pressure: obs.pressure,
            delta0,
            stage1,
            stage1_pressure,
            stage2,
            decompression_converged,
        },
        state: PackingState {
            system,
            reference_lengths,
            steps: clock,
        },
    })
}

/// Delta0 from an isotropic decompression of a copy of the relaxed packing:
/// Hertz gives p^(2/3) linear in the volumetric strain near p0, so a
/// least-squares line through (eps_v, p^(2/3)) crosses zero at eps_v = Delta0.
/// Also whether every relaxation of it converged.
fn decompression_delta0(system: &System, p: &PrepareParams) -> Result<(f64, bool), StageError> {
    let mut s = system.clone();
    let mut points = vec![(0.0, s.stress().pressure().powf(2.0 / 3.0))];
    let mut converged = true;
    let criteria = RelaxCriteria {
        max_iterations: p.relax.max_iterations / 4,
        ..p.relax
    };
    for k in 1..=p.decompression_steps {
        s.apply_affine_strain(&(Matrix3::identity() * (p.decompression_strain / 3.0)))?;
        converged &=
            relax_in_rounds(&mut s, &criteria, &p.fire, &mut FixedCell, |_, _| {})?.converged;
        let pressure = s.stress().pressure().max(0.0);
        points.push((k as f64 * p.decompression_strain, pressure.powf(2.0 / 3.0)));
    }
    let n = points.len() as f64;
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (sx / n, sy / n);
    let (sxy, sxx) = points.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
        (a + (x - mx) * (y - my), b + (x - mx).powi(2))
    });
    let slope = sxy / sxx;
    let delta0 = if slope < 0.0 {
        mx - my / slope
    } else {
        f64::NAN
    };
    Ok((delta0, converged))
}

impl crate::store::Validate for Prepared {
    /// The state, and the pressure and solid fraction the later stages
    /// normalize by, finite (Delta0 is checked where it is used).
    fn validate(&self) -> Result<(), String> {
        self.state.validate().map_err(|e| format!("state: {e}"))?;
        let r = &self.report;
        super::finite("report.pressure", r.pressure)?;
        super::finite("report.phi", r.phi)?;
        super::finite("report.z", r.z)?;
        Ok(())
    }
}
