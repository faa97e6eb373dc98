//! Per-particle strain fields along the shear: at a frame's state, the
//! incremental strain of the next shear step and of a window of the loading
//! after it (Falk and Langer's local strain and D2min,
//! [`crate::physics::strain_field`]), the band measures of their shear
//! invariant ([`crate::analysis::band`]), and what a viewer draws: the
//! particles and the contact network.
//!
//! A frame shears again from a stored state (the nearest stretch end at or
//! below it) with the shear's own protocol: a shear step's state depends
//! only on the state before it (each step has a servo of its own), so the
//! frame's states are the chain's, bit for bit, and the chain's keys never
//! depend on the frames.

use super::shear::{ShearParams, shear};
use super::{Monitor, PackingState, Silent, StageError};
use crate::analysis::band::{BandMeasure, band_measure};
use crate::physics::strain_field::{Configuration, LocalStrain, local_strains};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use shearband_params::{ParamError, require};

/// Version of the fields' computation, part of a frame's key: bump it when
/// a frame's content would change.
pub const FIELDS_VERSION: u32 = 1;

/// `[fields]` of a pipeline file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FieldsParams {
    /// Compute frames at all.
    pub enabled: bool,
    /// A frame at every multiple of this gamma/Delta0 up to `states.until`,
    /// besides one at every frozen state; 0 for the frozen states only.
    pub every: f64,
    /// Length of the window, in gamma/Delta0: the frame's windowed strain
    /// runs from its state (the first step at or past its gamma/Delta0) to
    /// the first step at or past this much later.
    pub window: f64,
    /// Neighbourhood of the local strain: centres closer than this many
    /// mean diameters.
    pub cutoff: f64,
    /// Band modes searched: |m_k| <= this (analysis::band).
    pub max_mode: u32,
    /// The observed onset: the first frame whose band mode's contrast (of
    /// the window's shear strain, analysis::band) reaches this.
    pub band_contrast: f64,
    /// gamma/Delta0 of the strain maps (the nearest frame each); empty for
    /// every frozen state's frame.
    pub maps: Vec<f64>,
    /// Thickness of a map's slice (normal to axis 2, through the cell's
    /// middle), in mean diameters.
    pub slice: f64,
    /// Write VTK files (results/<name>/vtk/).
    pub vtk: bool,
}

impl Default for FieldsParams {
    fn default() -> Self {
        Self {
            enabled: false,
            every: 0.0,
            window: 0.05,
            cutoff: 2.0,
            max_mode: 3,
            band_contrast: 0.5,
            maps: Vec::new(),
            slice: 2.0,
            vtk: true,
        }
    }
}

impl FieldsParams {
    /// Every bound, beside its key (relative to `[fields]`).
    pub fn validate(&self) -> Result<(), ParamError> {
        require(
            self.every == 0.0 || (self.every >= 0.01 && self.every.is_finite()),
            "every",
            self.every,
            "must be 0 (frozen states only) or >= 0.01",
        )?;
        require(
            self.window > 0.0 && self.window <= 5.0,
            "window",
            self.window,
            "must lie in (0, 5]",
        )?;
        require(
            self.cutoff >= 1.0 && self.cutoff <= 5.0,
            "cutoff",
            self.cutoff,
            "must lie in [1, 5] mean diameters (the first shell lies at 1)",
        )?;
        require(
            (1..=8).contains(&self.max_mode),
            "max_mode",
            self.max_mode,
            "must lie in 1..=8",
        )?;
        require(
            self.band_contrast > 0.0 && self.band_contrast <= 2.0,
            "band_contrast",
            self.band_contrast,
            "must lie in (0, 2] (the amplitude of the strain's modulation over its mean)",
        )?;
        require(
            self.slice > 0.0 && self.slice.is_finite(),
            "slice",
            self.slice,
            "must be > 0 mean diameters",
        )?;
        for (k, &g) in self.maps.iter().enumerate() {
            require(
                g >= 0.0 && g.is_finite(),
                &format!("maps[{k}]"),
                g,
                "must be >= 0",
            )?;
        }
        Ok(())
    }
}

/// The particles of a frame's state, for viewers.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ParticleFrame {
    /// Scaled positions, wrapped into the cell ([0, 1)).
    pub scaled: Vec<Vector3<f64>>,
    /// m, m/s (fluctuation about the affine field), rad/s.
    pub radius: Vec<f64>,
    pub velocity: Vec<Vector3<f64>>,
    pub spin: Vec<Vector3<f64>>,
    pub contacts: Vec<u32>,
}

/// One contact of a frame's state.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct ContactFrame {
    pub i: u32,
    pub j: u32,
    /// x_j - x_i (m), minimum image.
    pub branch: Vector3<f64>,
    /// Normal force (N), > 0 compressive.
    pub normal_force: f64,
    /// Tangential force on i from j (N).
    pub tangential_force: Vector3<f64>,
    /// At the Coulomb limit.
    pub sliding: bool,
}

/// A strain field and its band measures (of the shear invariant).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StrainField {
    /// gamma/Delta0 at its end.
    pub end_gamma_over_delta0: f64,
    /// Shear steps from the frame's state to its end (at least one).
    pub steps: u64,
    pub strains: Vec<LocalStrain>,
    pub band: BandMeasure,
}

/// The fields at one state along the shear.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FieldFrame {
    /// The gamma/Delta0 asked for, and the one reached (the first step at or
    /// past it).
    pub target: f64,
    pub gamma_over_delta0: f64,
    pub q_over_p0: f64,
    /// The cell matrix (m; columns the cell vectors).
    pub cell: Matrix3<f64>,
    pub particles: ParticleFrame,
    pub contact_list: Vec<ContactFrame>,
    /// The next shear step's strain, and the window's.
    pub step: StrainField,
    pub window: StrainField,
    /// Shear steps of the frame (to its state and through its window)
    /// whose relaxation hit its cap.
    pub unconverged_steps: u32,
}

/// Mean particle diameter (m) of radii `radius`.
fn mean_diameter(radius: &[f64]) -> f64 {
    2.0 * radius.iter().sum::<f64>() / radius.len().max(1) as f64
}

impl StrainField {
    /// The mean over the particles of `of` one's local strain.
    pub fn mean(&self, of: impl Fn(&LocalStrain) -> f64) -> f64 {
        self.strains.iter().map(of).sum::<f64>() / self.strains.len().max(1) as f64
    }
}

impl FieldFrame {
    /// Mean particle diameter (m).
    pub fn mean_diameter(&self) -> f64 {
        mean_diameter(&self.particles.radius)
    }

    /// Real positions (m) of the particles, wrapped into the cell.
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        self.particles
            .scaled
            .iter()
            .map(|s| self.cell * s)
            .collect()
    }
}

/// The frame at gamma/Delta0 `at`, sheared from `start` (a state of the
/// chain at or below it) with `protocol` at pressure `p0`; the window's end
/// is sheared from `window_start` (a state of the chain inside the window)
/// where there is one, or else on from the frame's state.
#[allow(clippy::too_many_arguments)]
pub fn fields(
    start: &PackingState,
    window_start: Option<&PackingState>,
    protocol: &ShearParams,
    p0: f64,
    delta0: f64,
    at: f64,
    params: &FieldsParams,
    monitor: &mut dyn Monitor,
) -> Result<FieldFrame, StageError> {
    params
        .validate()
        .map_err(|e| StageError::invalid("fields", e))?;
    let g0 = start.gamma() / delta0;
    let total = (at + params.window - g0).max(1e-12);
    let mut progress = |g: f64| monitor.progress(((g - g0) / total).clamp(0.0, 1.0));
    let frame_state = shear(start, protocol, p0, delta0, at, &mut Silent)?;
    let a = &frame_state.state;
    let g_a = a.gamma() / delta0;
    progress(g_a);
    // exactly one step: any target past the state takes one
    let next = shear(a, protocol, p0, delta0, g_a + 1e-9, &mut Silent)?;
    let window_end = shear(
        window_start.unwrap_or(&next.state),
        protocol,
        p0,
        delta0,
        at + params.window,
        &mut Silent,
    )?;
    progress(at + params.window);
    let cutoff = params.cutoff * mean_diameter(&a.system.particles().radius);
    let field = |b: &PackingState, steps: u64| -> Result<StrainField, StageError> {
        let before = Configuration {
            cell: a.system.cell(),
            scaled: &a.system.particles().position,
        };
        let after = Configuration {
            cell: b.system.cell(),
            scaled: &b.system.particles().position,
        };
        let strains = local_strains(before, after, cutoff)?;
        let shear: Vec<f64> = strains.iter().map(|l| l.shear).collect();
        let band = band_measure(
            a.system.cell().matrix(),
            &a.system.particles().position,
            &shear,
            params.max_mode,
        )
        .map_err(|e| StageError::Failed {
            stage: "fields",
            message: e.to_string(),
        })?;
        Ok(StrainField {
            end_gamma_over_delta0: b.gamma() / delta0,
            steps,
            strains,
            band,
        })
    };
    let step = field(&next.state, 1)?;
    let window_steps = window_end.state.steps - a.steps;
    let window = field(&window_end.state, window_steps)?;
    let system = &a.system;
    let p = system.particles();
    let sliding = system.contact_states();
    let contact_list = system
        .contact_forces()
        .zip(&sliding)
        .map(|((i, j, force, branch), &(si, sj, slides))| {
            debug_assert_eq!((i, j), (si, sj));
            let n = branch / branch.norm();
            let f_n = force.dot(&n);
            ContactFrame {
                i,
                j,
                branch,
                normal_force: -f_n,
                tangential_force: force - n * f_n,
                sliding: slides,
            }
        })
        .collect();
    let obs = super::Observables::of(system);
    let frame = FieldFrame {
        target: at,
        gamma_over_delta0: g_a,
        q_over_p0: obs.q / p0,
        cell: *system.cell().matrix(),
        particles: ParticleFrame {
            scaled: p
                .position
                .iter()
                .map(|s| crate::physics::cell::wrap(*s))
                .collect(),
            radius: p.radius.clone(),
            velocity: p.velocity.clone(),
            spin: p.spin.clone(),
            contacts: system.contacts_per_particle(),
        },
        contact_list,
        step,
        window,
        unconverged_steps: frame_state.unconverged_steps
            + next.unconverged_steps
            + window_end.unconverged_steps,
    };
    monitor.field_frame(&frame);
    Ok(frame)
}

impl crate::store::Validate for FieldFrame {
    /// One value per particle in every field, and every number a viewer
    /// reads finite.
    fn validate(&self) -> Result<(), String> {
        let n = self.particles.scaled.len();
        let p = &self.particles;
        for (name, len) in [
            ("radius", p.radius.len()),
            ("velocity", p.velocity.len()),
            ("spin", p.spin.len()),
            ("contacts", p.contacts.len()),
            ("step.strains", self.step.strains.len()),
            ("window.strains", self.window.strains.len()),
        ] {
            if len != n {
                return Err(format!("{name}: {len} values for {n} particles"));
            }
        }
        super::finite("gamma_over_delta0", self.gamma_over_delta0)?;
        if !self.cell.iter().all(|v| v.is_finite()) {
            return Err("cell: a non-finite entry".into());
        }
        for (k, c) in self.contact_list.iter().enumerate() {
            if c.i as usize >= n || c.j as usize >= n {
                return Err(format!("contact {k}: particle index out of range"));
            }
        }
        for f in [&self.step, &self.window] {
            if f.strains
                .iter()
                .any(|l| !(l.shear.is_finite() && l.volumetric.is_finite() && l.d2min.is_finite()))
            {
                return Err("a non-finite local strain".into());
            }
        }
        Ok(())
    }
}
