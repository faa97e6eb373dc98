//! The engine (after rapier's pipeline object): one documented parameter
//! struct and a `System` that owns the cell, the particles, the neighbour list
//! and the contacts, and runs the steps: velocity-Verlet kick and drift,
//! neighbour search when needed, contact forces, gather and kick.
//!
//! Parallel work is deterministic: each pair's force is a pure function of the
//! state, and each particle sums its pairs in a fixed order, so results are
//! bit-identical whatever the thread count.

use super::cell::{Cell, wrap};
use super::contact::{
    ContactHistory, ContactLaw, ContactModel, Law, LawConstants, NormalDamping, TangentialVariant,
    with_law,
};
use super::error::{PhysicsError, check};
use super::gather::{self, GatherPlan};
use super::integrate;
use super::kernel::{self, Histories, PairOutput, PairsMut, Scene};
use super::linear_response::{Network, NetworkContact};
use super::material::{Material, effective_radius, effective_shear, effective_young};
use super::neighbor::NeighborList;
use super::pair_passes::{self, PairView};
use super::par::{chunked_sum, sum_of_chunks, sum_of_partials};
use super::particles::Particles;
use super::simd::{self, Isa};
use super::stability::{BoundContact, ModeContact, max_omega2};
use super::stress::{STRESS_CHUNK, Stress, StressSums};
use super::team::{self, PerShare};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use shearband_params::ParamError;
use std::time::Instant;

/// How the engine models the contacts and integrates the motion: the contact
/// model by its sub-models, and the numerical settings. The material and the
/// friction coefficient are given to [`System::new`] (a stage changes the
/// friction).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EngineParams {
    /// Time step as a fraction of the Rayleigh time of the smallest particle, in (0, 1].
    pub time_step_fraction: f64,
    /// Verlet skin as a fraction of the smallest radius, in (0, 1].
    pub skin: f64,
    /// The contact law, named by its normal, damping and tangential
    /// sub-models (see [`ContactModel`]).
    pub contact: ContactModel,
    /// The run stops when any overlap exceeds this fraction of R*, in (0, 1).
    pub max_overlap: f64,
}

impl Default for EngineParams {
    fn default() -> Self {
        Self {
            time_step_fraction: 0.2,
            skin: 0.1,
            contact: ContactModel::default(),
            max_overlap: 0.1,
        }
    }
}

impl EngineParams {
    /// Each setting against its bound; keys relative to this table.
    pub fn validate(&self) -> Result<(), ParamError> {
        let f = self.time_step_fraction;
        check(
            "time_step_fraction",
            f,
            f > 0.0 && f <= 1.0,
            "must lie in (0, 1]: above the Rayleigh time, explicit integration of dense Hertz packings is unstable",
        )?;
        check(
            "skin",
            self.skin,
            self.skin > 0.0 && self.skin <= 1.0,
            "must lie in (0, 1] (fraction of the smallest radius)",
        )?;
        check(
            "max_overlap",
            self.max_overlap,
            self.max_overlap > 0.0 && self.max_overlap < 1.0,
            "must lie in (0, 1) (fraction of R*)",
        )?;
        self.contact.validate().map_err(|e| e.under("contact"))
    }
}

/// A packing of spheres in a periodic cell, and the engine that moves it.
/// Serializable whole (neighbour list and contact histories included), so a
/// checkpoint restarts bit-exactly where it stopped.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct System {
    cell: Cell,
    /// Particle state. Positions are scaled coordinates. Read through
    /// [`Self::particles`]; what moves the particles or changes their sizes
    /// goes through the system's methods, which keep the neighbour list, the
    /// contact histories and the cached stress consistent with them.
    pub(crate) particles: Particles,
    material: Material,
    friction: f64,
    params: EngineParams,
    damping: Option<NormalDamping>,
    e_star: f64,
    g_star: f64,
    dt: f64,
    step: u64,
    neighbors: NeighborList,
    history: Histories,
    output: Vec<PairOutput>,
    /// Whether each force evaluation also sums the contact stress (see
    /// [`Self::track_stress`]); a setting of the run, not saved.
    #[serde(skip)]
    tracking_stress: bool,
    /// Those sums, while they hold: from a tracked evaluation until anything
    /// moves the particles or the cell, or tracking is switched off.
    #[serde(skip)]
    contact_stress: Option<StressSums>,
    /// How the AVX-512 gather walks the neighbour list (built for each list
    /// where that copy runs, and after a restart).
    #[serde(skip)]
    gather_plan: GatherPlan,
    /// Where the team's shares of the pair phase and of the gather phase
    /// are cut (learned as it runs; no part of the state).
    #[serde(skip)]
    pair_balance: team::Balance,
    #[serde(skip)]
    gather_balance: team::Balance,
    #[serde(skip)]
    timings: PhaseTimes,
    #[serde(skip)]
    stability: StabilityCheck,
}

/// Steps between two checks of the time step against the stability limit
/// (each costs a pass over the contacts; the limit is re-estimated only when
/// the contacts have changed enough, see [`StabilityCheck`]).
const STABILITY_INTERVAL: u64 = 128;

/// The last estimate of the stiffest mode and the contacts it was made for.
/// Not part of the state: a restarted system estimates again.
#[derive(Debug, Clone, Copy)]
struct StabilityCheck {
    /// omega_max^2 (rad^2/s^2) of the last estimate, if any (a cleared set
    /// of contacts, or a change of friction, drops it).
    omega2: Option<f64>,
    /// Touching contacts and mean overlap (m) when it was made. The limit goes
    /// as k^(-1/2) ~ delta^(-1/4): a 20% change of the mean overlap moves it
    /// by 5%, and a new estimate is made past that, or past 10% more or fewer
    /// contacts.
    contacts: usize,
    mean_overlap: f64,
    /// What the last check passed its time step with, while the contacts
    /// change only by steps: a larger time step that this also clears needs
    /// no new pass before the next periodic check (FIRE raises its step a
    /// little after each restart, and checking each raise ran a pass in a
    /// fifth of the smoke pipeline's steps). Every check that passes renews
    /// it; a failed check, a rebuild, an affine strain step
    /// ([`System::apply_affine_strain`]) or a change of friction drops it.
    cleared: Option<Clearance>,
    /// Check at the next step (a new system, a rebuild, a larger dt than
    /// the last check cleared, a change of friction, a failed check).
    due: bool,
}

/// The omega_max^2 (rad^2/s^2) that a check's time step passed against,
/// and which test it passed: the one-pass bound, or the estimate.
#[derive(Debug, Clone, Copy)]
enum Clearance {
    Bound(f64),
    Estimate(f64),
}

impl Clearance {
    /// Whether `dt` passes the test this clearance came from (the same
    /// comparison as [`System::check_time_step`]'s, NaN included).
    fn clears(self, dt: f64) -> bool {
        match self {
            Clearance::Bound(w2) => dt * dt * w2 <= 4.0,
            // a NaN estimate clears, as it always has (the state's own
            // checks name a non-finite state)
            Clearance::Estimate(w2) => {
                (dt * w2.sqrt()).partial_cmp(&2.0) != Some(std::cmp::Ordering::Greater)
            }
        }
    }
}

impl Default for StabilityCheck {
    /// No estimate, and a check at the next step (a new or restarted system).
    fn default() -> Self {
        Self {
            omega2: None,
            contacts: 0,
            mean_overlap: 0.0,
            cleared: None,
            due: true,
        }
    }
}

/// Wall time spent in each phase of the steps (for benchmarks and logs; not
/// part of the state).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PhaseTimes {
    /// First half kick and drift (s).
    pub kick_drift: f64,
    /// Neighbour-list rebuilds (s).
    pub neighbors: f64,
    /// Pair forces (s).
    pub pairs: f64,
    /// Gathering forces onto particles and the second half kick (s).
    pub gather: f64,
}

/// The least work a team member is given in a step's phases (a phase
/// takes about 0.01-0.05 us per particle; handing out a share costs about
/// 1 us): smaller systems step on one thread.
pub const MIN_PARTICLES_PER_MEMBER: usize = 256;
pub const MIN_PAIRS_PER_MEMBER: usize = 1024;

impl System {
    /// Set up a system and evaluate its initial forces.
    pub fn new(
        cell: Cell,
        particles: Particles,
        material: Material,
        friction: f64,
        params: EngineParams,
    ) -> Result<Self, PhysicsError> {
        material.validate()?;
        params.validate()?;
        check_friction(friction)?;
        check_finite_state(&particles)?;
        let r_min = particles
            .radius
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        let mut system = Self {
            cell,
            material,
            friction,
            damping: params.contact.dashpot()?,
            e_star: effective_young(&material, &material),
            g_star: effective_shear(&material, &material),
            dt: params.time_step_fraction * material.rayleigh_time(r_min),
            params,
            step: 0,
            neighbors: NeighborList::default(),
            history: Histories::default(),
            output: Vec::new(),
            tracking_stress: false,
            contact_stress: None,
            gather_plan: GatherPlan::default(),
            pair_balance: team::Balance::default(),
            gather_balance: team::Balance::default(),
            timings: PhaseTimes::default(),
            stability: StabilityCheck::default(),
            particles,
        };
        system.rebuild_neighbors()?;
        system.evaluate(0.0, 0.0)?;
        Ok(system)
    }

    /// The particles (positions in scaled coordinates).
    pub fn particles(&self) -> &Particles {
        &self.particles
    }

    /// Velocities (m/s), to set a motion (an impact, a stirred packing): the
    /// next step integrates them. Forces, contacts and the contact stress
    /// do not depend on them until then.
    pub fn velocities_mut(&mut self) -> &mut [Vector3<f64>] {
        &mut self.particles.velocity
    }

    /// Spins (rad/s), as [`Self::velocities_mut`]; a frictionless system
    /// never integrates them (nothing turns a sphere without friction).
    pub fn spins_mut(&mut self) -> &mut [Vector3<f64>] {
        &mut self.particles.spin
    }

    pub fn cell(&self) -> &Cell {
        &self.cell
    }
    pub fn material(&self) -> &Material {
        &self.material
    }
    pub fn params(&self) -> &EngineParams {
        &self.params
    }
    pub fn friction(&self) -> f64 {
        self.friction
    }
    /// Time step (s).
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }
    /// Neighbour-list builds so far.
    pub fn neighbor_builds(&self) -> u64 {
        self.neighbors.builds
    }
    /// Pairs in the neighbour list.
    pub fn neighbor_pairs(&self) -> usize {
        self.neighbors.len()
    }
    pub fn len(&self) -> usize {
        self.particles.len()
    }
    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }

    /// Change the friction coefficient (mu = 0 selects the frictionless kernel:
    /// no tangential history, no torques, no rotations; the stored tangential
    /// forces, spins and torques are cleared, and the kernel never touches
    /// them again).
    pub fn set_friction(&mut self, friction: f64) -> Result<(), PhysicsError> {
        check_friction(friction)?;
        self.friction = friction;
        // the stiffest mode is a rotational one only with friction
        self.stability.omega2 = None;
        self.stability.cleared = None;
        self.stability.due = true;
        if !self.frictional() {
            self.history.tangential.fill_zero();
            for v in [&mut self.particles.spin, &mut self.particles.torque] {
                v.iter_mut().for_each(|w| *w = Vector3::zeros());
            }
        }
        self.evaluate(0.0, 0.0)
    }

    /// Change the time step (s) directly, e.g. for an adaptive minimiser.
    /// Must stay within (0, t_R] of the smallest particle.
    pub fn set_dt(&mut self, dt: f64) -> Result<(), PhysicsError> {
        let t_r = self.rayleigh_time();
        check("dt", dt, dt > 0.0 && dt <= t_r, "must lie in (0, t_R] s")?;
        if dt > self.dt && !self.stability.cleared.is_some_and(|c| c.clears(dt)) {
            self.stability.due = true;
        }
        self.dt = dt;
        Ok(())
    }

    /// Rayleigh time of the smallest particle (s).
    pub fn rayleigh_time(&self) -> f64 {
        let r_min = self
            .particles
            .radius
            .iter()
            .cloned()
            .fold(f64::INFINITY, f64::min);
        self.material.rayleigh_time(r_min)
    }

    /// Highest vibration frequency omega_max (rad/s) of the packing linearized
    /// about its current contacts (see [`super::stability`]); 0 without contacts.
    pub fn max_frequency(&self) -> f64 {
        let p = &self.particles;
        max_omega2(
            &self.mode_contacts(),
            &p.inv_mass,
            &p.inv_inertia,
            self.frictional(),
        )
        .sqrt()
    }

    /// Largest stable velocity-Verlet step for the current contacts,
    /// 2 / omega_max (s); infinite without contacts. It falls as the contacts
    /// stiffen, k ~ delta^(1/2) ~ p^(1/3), so as p^(-1/6).
    pub fn stable_time_step(&self) -> f64 {
        2.0 / self.max_frequency()
    }

    /// Fail if a step of `dt` (s) would be unstable for the current contacts;
    /// `stepper` names the step in the message. A rigorous upper bound on
    /// omega_max (one pass over the contacts) clears most steps; only above it
    /// is omega_max estimated, and the estimate is kept until the contacts
    /// have changed by 10% in number or 20% in mean overlap. What it passed
    /// against also clears a larger step of [`Self::set_dt`] until the next
    /// check, rebuild, affine strain step or change of friction. A failure leaves the
    /// check due, so that a retry at the same step is checked again.
    pub fn check_time_step(&mut self, dt: f64, stepper: &'static str) -> Result<(), PhysicsError> {
        self.stability.due = false;
        let p = &self.particles;
        let frictional = self.frictional();
        let bound = with_law!(self.law(), |law| pair_passes::omega2_bound(
            &self.pair_view(),
            &law,
            &p.inv_mass,
            &p.inv_inertia,
            frictional
        ));
        if Clearance::Bound(bound).clears(dt) {
            self.stability.cleared = Some(Clearance::Bound(bound));
            return Ok(());
        }
        let contacts = self.mode_contacts();
        let count = contacts.len();
        let mean = if count > 0 {
            contacts.iter().map(|c| c.delta).sum::<f64>() / count as f64
        } else {
            0.0
        };
        let c = self.stability;
        let fresh = |now: f64, then: f64, tol: f64| (now / then - 1.0).abs() <= tol;
        let omega2 = match c.omega2 {
            Some(w2)
                if fresh(count as f64, c.contacts as f64, 0.1)
                    && fresh(mean, c.mean_overlap, 0.2) =>
            {
                w2
            }
            _ => {
                let w2 = max_omega2(&contacts, &p.inv_mass, &p.inv_inertia, frictional);
                self.stability = StabilityCheck {
                    omega2: Some(w2),
                    contacts: count,
                    mean_overlap: mean,
                    cleared: None,
                    due: false,
                };
                w2
            }
        };
        if !Clearance::Estimate(omega2).clears(dt) {
            self.stability.cleared = None;
            self.stability.due = true;
            let t_r = self.rayleigh_time();
            return Err(PhysicsError::UnstableTimeStep {
                step: self.step,
                stepper,
                fraction: dt / t_r,
                limit_fraction: 2.0 / omega2.sqrt() / t_r,
            });
        }
        self.stability.cleared = Some(Clearance::Estimate(omega2));
        Ok(())
    }

    /// The touching contacts as the stability bound sees them: each one's
    /// pair index, overlap (m) and [`BoundContact`], in pair order, with no
    /// normal and nothing collected ([`Self::mode_contacts_of`] adds the
    /// normals).
    fn bound_contacts_of<'a, L: ContactLaw>(
        &'a self,
        law: &'a L,
    ) -> impl Iterator<Item = (usize, f64, BoundContact)> + 'a {
        let (nl, p) = (&self.neighbors, &self.particles);
        self.history
            .iter()
            .enumerate()
            .filter(|(_, h)| h.delta > 0.0)
            .map(move |(q, h)| {
                let r_star = pair_r_star(nl, &p.radius, q);
                let (i, j) = (nl.pair_i[q], nl.pair_j[q]);
                let contact = BoundContact {
                    i,
                    j,
                    arm_i: p.radius[i as usize] - 0.5 * h.delta,
                    arm_j: p.radius[j as usize] - 0.5 * h.delta,
                    k_n: law.normal_stiffness(r_star, h.delta),
                    k_t: law.tangential_stiffness(r_star, h.delta),
                };
                (q, h.delta, contact)
            })
    }

    /// The touching contacts, linearized.
    fn mode_contacts(&self) -> Vec<ModeContact> {
        with_law!(self.law(), |law| self.mode_contacts_of(&law))
    }

    fn mode_contacts_of<L: ContactLaw>(&self, law: &L) -> Vec<ModeContact> {
        self.bound_contacts_of(law)
            .map(|(q, delta, c)| {
                let l = self.pair_branch(q);
                ModeContact {
                    i: c.i,
                    j: c.j,
                    normal: l / l.norm(),
                    delta,
                    arm_i: c.arm_i,
                    arm_j: c.arm_j,
                    k_n: c.k_n,
                    k_t: c.k_t,
                }
            })
            .collect()
    }

    /// The contact network of the current state, linearisable: every
    /// touching contact's geometry, stiffnesses and forces (see
    /// [`crate::linear_response`]).
    pub fn network(&self) -> Network {
        with_law!(self.law(), |law| self.network_of(&law))
    }

    fn network_of<L: ContactLaw>(&self, law: &L) -> Network {
        let (nl, p) = (&self.neighbors, &self.particles);
        let contacts = self
            .history
            .iter()
            .enumerate()
            .filter(|(_, h)| h.delta > 0.0)
            .map(|(q, h)| {
                let r_star = pair_r_star(nl, &p.radius, q);
                let (i, j) = (nl.pair_i[q], nl.pair_j[q]);
                NetworkContact {
                    i,
                    j,
                    branch: self.pair_branch(q),
                    delta: h.delta,
                    arm_i: p.radius[i as usize] - 0.5 * h.delta,
                    arm_j: p.radius[j as usize] - 0.5 * h.delta,
                    k_n: law.normal_stiffness(r_star, h.delta),
                    k_t: law.tangential_stiffness(r_star, h.delta),
                    normal_force: law.elastic_normal_force(r_star, h.delta),
                    tangential: h.tangential,
                    at_limit: law.sliding(r_star, &h),
                    slid_on_path: false,
                }
            })
            .collect();
        Network {
            particles: self.len(),
            volume: self.cell.volume(),
            friction: if L::FRICTIONAL { self.friction } else { 0.0 },
            rescale: self.params.contact.tangential == TangentialVariant::Rescale,
            contacts,
            positions: p.position.clone(),
        }
    }

    /// Whether the law in force has a tangential spring (mu > 0).
    pub fn frictional(&self) -> bool {
        self.law().frictional()
    }

    /// The law in force: the engine's contact model with this material's
    /// constants and the current friction.
    pub fn law(&self) -> Law {
        let constants = LawConstants {
            e_star: self.e_star,
            g_star: self.g_star,
            friction: self.friction,
        };
        self.params.contact.law(constants, self.damping)
    }

    /// One velocity-Verlet step of length dt. Fails before moving anything if
    /// dt exceeds the stability limit of the contacts (checked on the first
    /// step, after each neighbour rebuild or increase of dt beyond what the
    /// last check cleared, and every 128 steps).
    pub fn step(&mut self) -> Result<(), PhysicsError> {
        let dt = self.dt;
        self.check_time_step_if_due(dt)?;
        let t0 = Instant::now();
        let moved = self.kick_drift(dt);
        let t1 = Instant::now();
        self.timings.kick_drift += (t1 - t0).as_secs_f64();
        if self.neighbors.needs_rebuild(&self.cell, moved) {
            self.rebuild_neighbors()?;
            self.timings.neighbors += t1.elapsed().as_secs_f64();
        }
        self.step += 1;
        self.evaluate(dt, dt)
    }

    /// Time spent in each phase since the system was made (or last reset).
    pub fn timings(&self) -> PhaseTimes {
        self.timings
    }

    pub fn reset_timings(&mut self) {
        self.timings = PhaseTimes::default();
    }

    /// While `on`, each force evaluation also sums the contact stress as the
    /// pair kernel goes, so that [`Self::stress`] before anything moves the
    /// particles or the cell needs no pass over the pairs of its own (a
    /// relaxation under a stress servo asks for the stress every
    /// iteration). The sums are added in the order `stress` adds them, so
    /// the bits are the same either way; off, an evaluation does none of
    /// that work. Every method that moves the particles or the cell drops
    /// the sums, and so does switching tracking off (a relaxation switches
    /// it on for itself and off when it returns, so no sums outlive it);
    /// code that tracks and writes `particles.position` itself must call
    /// [`Self::refresh`] before asking for the stress (as it must anyway,
    /// for the forces).
    pub fn track_stress(&mut self, on: bool) {
        self.tracking_stress = on;
        if !on {
            self.contact_stress = None;
        }
    }

    pub fn tracking_stress(&self) -> bool {
        self.tracking_stress
    }

    /// Whether [`Self::stress`] would now use sums the kernel made, rather
    /// than a pass of its own (for tests).
    pub fn has_tracked_stress(&self) -> bool {
        self.contact_stress.is_some()
    }

    /// `n` steps, as `n` calls of [`Self::step`] would make them, to the bit,
    /// but in two phases of the thread team per step instead of three: step
    /// k's gather and second half kick share a phase with step k + 1's first
    /// half kick and drift. Each member's particles are the same in both,
    /// and neither part reads another member's particles (the gather reads
    /// the pairs' outputs, the drift its own particles), so no barrier is
    /// needed between them, and each particle gets the operations of
    /// [`Self::step`] in their order. Step k + 1's time-step check runs
    /// before that phase (it reads only the contacts, which the phase leaves
    /// alone). One difference, on failure only: where step k's gather finds
    /// a force that is not finite, the error comes after step k + 1's drift.
    pub fn run(&mut self, n: u64) -> Result<(), PhysicsError> {
        if n == 0 {
            return Ok(());
        }
        let dt = self.dt;
        self.check_time_step_if_due(dt)?;
        let t0 = Instant::now();
        let mut moved = self.kick_drift(dt);
        self.timings.kick_drift += t0.elapsed().as_secs_f64();
        for k in 0..n {
            let t1 = Instant::now();
            if self.neighbors.needs_rebuild(&self.cell, moved) {
                self.rebuild_neighbors()?;
                self.timings.neighbors += t1.elapsed().as_secs_f64();
            }
            self.step += 1;
            let frictional = self.evaluate_contacts(dt)?;
            let t3 = Instant::now();
            // the next step's check, before anything moves for it
            let next = if k + 1 < n {
                Some(self.check_time_step_if_due(dt))
            } else {
                None
            };
            match next {
                Some(Ok(())) => {
                    moved = if frictional {
                        self.gather_kick_drift::<true>(dt)?
                    } else {
                        self.gather_kick_drift::<false>(dt)?
                    };
                }
                _ => {
                    if frictional {
                        self.gather_and_kick::<true>(dt)?;
                    } else {
                        self.gather_and_kick::<false>(dt)?;
                    }
                    next.unwrap_or(Ok(()))?;
                }
            }
            self.timings.gather += t3.elapsed().as_secs_f64();
        }
        Ok(())
    }

    /// [`Self::check_time_step`] where [`Self::step`] would run it: after a
    /// neighbour rebuild or an increase of dt beyond what the last check
    /// cleared, and every 128 steps.
    fn check_time_step_if_due(&mut self, dt: f64) -> Result<(), PhysicsError> {
        if self.stability.due || self.step.is_multiple_of(STABILITY_INTERVAL) {
            self.check_time_step(dt, "velocity-Verlet")?;
        }
        Ok(())
    }

    /// Impose an affine strain increment dEps on the cell and every particle
    /// (H <- (I + dEps) H, s fixed) and re-evaluate the forces. See [`Self::deform`].
    pub fn apply_affine_strain(&mut self, deps: &Matrix3<f64>) -> Result<(), PhysicsError> {
        // a probe's or a loading step's strain moves every overlap at once
        // (1e-3 moves them by several times their size at 200 kPa): a raise
        // of dt after it is checked on the strained contacts. [`Self::deform`]
        // keeps the clearance: a minimiser that strains the cell every
        // iteration checks its own largest step (FIRE every 100 iterations,
        // from the first).
        self.stability.cleared = None;
        self.deform(deps)?;
        if self.neighbors.needs_rebuild(&self.cell, 0.0) {
            self.rebuild_neighbors()?;
        }
        self.evaluate(0.0, 0.0)
    }

    /// Affine strain increment without re-evaluating forces (they are stale
    /// until the next `step` or `refresh`; a minimiser that strains the cell
    /// every iteration uses this). Each touching contact receives the affine
    /// relative tangential displacement, dEps l_c projected on its tangent
    /// plane: an incremental spring never sees it through the velocities, and
    /// without it the shear stiffness comes out far too low.
    pub fn deform(&mut self, deps: &Matrix3<f64>) -> Result<(), PhysicsError> {
        self.contact_stress = None;
        let size = deps.norm();
        check(
            "strain increment norm",
            size,
            size < 0.1,
            "must be finite and < 0.1 per increment",
        )?;
        with_law!(self.law(), |law| self.add_affine_slip(&law, deps));
        self.cell.apply_strain(deps)
    }

    /// Give each touching contact the affine slip of `deps` (see
    /// [`Self::deform`]); a frictionless law stores no tangential force.
    fn add_affine_slip<L: ContactLaw>(&mut self, law: &L, deps: &Matrix3<f64>) {
        if L::FRICTIONAL {
            let h = &mut self.history;
            // field by field, not `pair_view`: the tangential forces are
            // borrowed mutably beside it
            let view = PairView {
                cell: &self.cell,
                position: &self.particles.position,
                radius: &self.particles.radius,
                neighbors: &self.neighbors,
                delta: &h.delta,
            };
            let points =
                team::split_points(h.tangential.len(), kernel::LANES, MIN_PAIRS_PER_MEMBER);
            let pieces = h.tangential.split_at_points(&points);
            team::map_pieces(pieces, |k, t| {
                pair_passes::add_affine_slip(&view, law, deps, points[k], t)
            });
        }
    }

    /// Re-evaluate forces at the current state without moving anything
    /// (no tangential increment).
    pub fn refresh(&mut self) -> Result<(), PhysicsError> {
        self.evaluate(0.0, 0.0)
    }

    /// Stress of the current state (after the last force evaluation).
    pub fn stress(&self) -> Stress {
        let v = self.cell.volume();
        let frictional = self.frictional();
        let view = self.pair_view();
        let sums = self.contact_stress.unwrap_or_else(|| {
            sum_of_chunks(self.output.len(), StressSums::default(), |range| {
                pair_passes::stress_sums(&view, &self.output, range, frictional)
            })
        });
        let p = &self.particles;
        let kinetic = chunked_sum(p.len(), Matrix3::zeros(), |i| {
            let v = p.velocity[i];
            -(v * v.transpose()) / p.inv_mass[i]
        });
        Stress {
            normal: sums.0 / v,
            tangential: sums.1 / v,
            kinetic: kinetic / v,
        }
    }

    /// Kinetic energy, translational plus rotational (J).
    pub fn kinetic_energy(&self) -> f64 {
        let p = &self.particles;
        chunked_sum(p.len(), 0.0, |i| {
            0.5 * (p.velocity[i].norm_squared() / p.inv_mass[i]
                + p.spin[i].norm_squared() / p.inv_inertia[i])
        })
    }

    /// Elastic energy stored in the contacts: Hertz normal plus tangential springs (J).
    pub fn elastic_energy(&self) -> f64 {
        with_law!(self.law(), |law| {
            chunked_sum(self.history.len(), 0.0, |p| {
                let h = self.history.get(p);
                if h.delta <= 0.0 {
                    return 0.0;
                }
                law.energy(pair_r_star(&self.neighbors, &self.particles.radius, p), &h)
            })
        })
    }

    /// Affine (Voigt) stiffness of the normal contact springs,
    /// C_ijkl = (1/V) sum_c k_n n_i n_j n_k n_l |l_c|^2, as the 6x6 matrix on
    /// (11, 22, 33) normal strains only (3x3 block): an upper bound used to size
    /// servo steps, never a measured modulus.
    pub fn affine_normal_stiffness(&self) -> Matrix3<f64> {
        with_law!(self.law(), |law| self.affine_normal_stiffness_of(&law))
    }

    fn affine_normal_stiffness_of<L: ContactLaw>(&self, law: &L) -> Matrix3<f64> {
        let (nl, radius) = (&self.neighbors, &self.particles.radius);
        let sum = chunked_sum(self.history.len(), Matrix3::zeros(), |p| {
            let h = self.history.get(p);
            if h.delta <= 0.0 {
                return Matrix3::zeros();
            }
            let l = self.pair_branch(p);
            let d2 = l.norm_squared();
            let kn = law.normal_stiffness(pair_r_star(nl, radius, p), h.delta);
            let n2 = l.component_mul(&l) / d2;
            n2 * n2.transpose() * (kn * d2)
        });
        sum / self.cell.volume()
    }

    /// Heap bytes held by the particles, the neighbour list and the contacts.
    pub fn memory_bytes(&self) -> usize {
        use std::mem::size_of;
        let p = &self.particles;
        let v3 = size_of::<Vector3<f64>>();
        let particles = (p.position.capacity()
            + p.velocity.capacity()
            + p.spin.capacity()
            + p.force.capacity()
            + p.torque.capacity())
            * v3
            + (p.radius.capacity() + p.inv_mass.capacity() + p.inv_inertia.capacity()) * 8;
        let nl = &self.neighbors;
        let list = (nl.pair_i.capacity()
            + nl.pair_j.capacity()
            + nl.first.capacity()
            + nl.second.capacity()
            + nl.second_pairs.capacity())
            * 4
            + nl.reference.capacity() * v3
            + self.gather_plan.bytes();
        let contacts = self.history.bytes() + self.output.capacity() * size_of::<PairOutput>();
        particles + list + contacts
    }

    /// Touching pairs.
    pub fn contact_count(&self) -> usize {
        self.history.iter().filter(|h| h.delta > 0.0).count()
    }

    /// Whether pair `p` touches and its tangential force is at the Coulomb
    /// limit mu F_n (never for a frictionless system).
    fn pair_sliding<L: ContactLaw>(&self, law: &L, p: usize) -> bool {
        let r_star = pair_r_star(&self.neighbors, &self.particles.radius, p);
        law.sliding(r_star, &self.history.get(p))
    }

    /// Touching pairs at the Coulomb limit.
    pub fn sliding_count(&self) -> usize {
        with_law!(self.law(), |law| {
            (0..self.history.len())
                .filter(|&p| self.pair_sliding(&law, p))
                .count()
        })
    }

    /// Every touching pair (i < j, sorted by (i, j)) and whether it slides:
    /// comparing two of these lists says which contacts opened, closed,
    /// started or stopped sliding.
    pub fn contact_states(&self) -> Vec<(u32, u32, bool)> {
        with_law!(self.law(), |law| {
            (0..self.history.len())
                .filter(|&p| self.history.delta[p] > 0.0)
                .map(|p| {
                    (
                        self.neighbors.pair_i[p],
                        self.neighbors.pair_j[p],
                        self.pair_sliding(&law, p),
                    )
                })
                .collect()
        })
    }

    /// Contacts of each particle.
    pub fn contacts_per_particle(&self) -> Vec<u32> {
        let mut z = vec![0u32; self.len()];
        for (p, h) in self.history.iter().enumerate() {
            if h.delta > 0.0 {
                z[self.neighbors.pair_i[p] as usize] += 1;
                z[self.neighbors.pair_j[p] as usize] += 1;
            }
        }
        z
    }

    /// Largest overlap relative to R* among the contacts.
    pub fn max_overlap_ratio(&self) -> f64 {
        self.history
            .iter()
            .enumerate()
            .filter(|(_, h)| h.delta > 0.0)
            .map(|(p, h)| h.delta / pair_r_star(&self.neighbors, &self.particles.radius, p))
            .fold(0.0, f64::max)
    }

    /// Mean overlap over the contacts (m).
    pub fn mean_overlap(&self) -> f64 {
        let (sum, n) = self
            .history
            .iter()
            .filter(|h| h.delta > 0.0)
            .fold((0.0, 0usize), |(s, n), h| (s + h.delta, n + 1));
        if n == 0 { 0.0 } else { sum / n as f64 }
    }

    /// Unbalanced-force ratio: mean |net force| over particles divided by the
    /// mean |contact force| over contacts (0 when there are no contacts).
    pub fn unbalanced_force_ratio(&self) -> f64 {
        let p = &self.particles;
        let net = chunked_sum(p.len(), 0.0, |i| p.force[i].norm());
        let (contact, n) = chunked_sum(self.output.len(), Count(0.0, 0), |k| {
            if self.history.delta[k] > 0.0 {
                Count(self.output[k].force.norm(), 1)
            } else {
                Count(0.0, 0)
            }
        })
        .into();
        if n == 0 || contact == 0.0 {
            0.0
        } else {
            (net / p.len() as f64) / (contact / n as f64)
        }
    }

    /// Tangential force history and overlap of each touching contact, keyed by
    /// particle pair (for checkpoints and tests).
    pub fn contacts(&self) -> impl Iterator<Item = (u32, u32, ContactHistory)> + '_ {
        self.history
            .iter()
            .enumerate()
            .filter(|(_, h)| h.delta > 0.0)
            .map(|(p, h)| (self.neighbors.pair_i[p], self.neighbors.pair_j[p], h))
    }

    /// Force on i from j for every touching pair (i < j), with the branch vector.
    pub fn contact_forces(
        &self,
    ) -> impl Iterator<Item = (u32, u32, Vector3<f64>, Vector3<f64>)> + '_ {
        self.output
            .iter()
            .enumerate()
            .filter(|(p, _)| self.history.delta[*p] > 0.0)
            .map(|(p, o)| {
                (
                    self.neighbors.pair_i[p],
                    self.neighbors.pair_j[p],
                    o.force,
                    self.pair_branch(p),
                )
            })
    }

    /// What the passes over the pairs read.
    fn pair_view(&self) -> PairView<'_> {
        PairView {
            cell: &self.cell,
            position: &self.particles.position,
            radius: &self.particles.radius,
            neighbors: &self.neighbors,
            delta: &self.history.delta,
        }
    }

    /// x_j - x_i of pair `p` (m), minimum image. Positions do not move between
    /// a force evaluation and the uses of this (contact forces, the affine
    /// stiffness, the stability modes).
    #[inline]
    fn pair_branch(&self, p: usize) -> Vector3<f64> {
        let (i, j) = (
            self.neighbors.pair_i[p] as usize,
            self.neighbors.pair_j[p] as usize,
        );
        self.cell
            .branch(&self.particles.position[i], &self.particles.position[j])
    }

    /// Contact forces (tangential increment over `slip_dt`), then gather them
    /// onto the particles and kick velocities by `kick_dt / 2`.
    fn evaluate(&mut self, slip_dt: f64, kick_dt: f64) -> Result<(), PhysicsError> {
        let frictional = self.evaluate_contacts(slip_dt)?;
        let t1 = Instant::now();
        let result = if frictional {
            self.gather_and_kick::<true>(kick_dt)
        } else {
            self.gather_and_kick::<false>(kick_dt)
        };
        self.timings.gather += t1.elapsed().as_secs_f64();
        result
    }

    /// The pair kernel through the law in force (tangential increment over
    /// `slip_dt`), timed; returns whether that law is frictional.
    fn evaluate_contacts(&mut self, slip_dt: f64) -> Result<bool, PhysicsError> {
        self.contact_stress = None;
        let t0 = Instant::now();
        let frictional = with_law!(self.law(), |law| {
            self.evaluate_pairs(&law, slip_dt)?;
            law.frictional()
        });
        self.timings.pairs += t0.elapsed().as_secs_f64();
        Ok(frictional)
    }

    fn evaluate_pairs<L: ContactLaw>(&mut self, law: &L, dt: f64) -> Result<(), PhysicsError> {
        let nl = &self.neighbors;
        let scene = Scene {
            law,
            cell: &self.cell,
            particles: &self.particles,
            neighbors: nl,
            dt,
            max_overlap: self.params.max_overlap,
            uniform_radius: kernel::uniform_radius(&self.particles.radius),
        };
        let h = &mut self.history;
        // a share of whole stress chunks per member of the team where the
        // kernel sums the stress, else of whole blocks (finer cuts balance
        // the members better on small systems)
        let align = if self.tracking_stress {
            STRESS_CHUNK
        } else {
            kernel::LANES
        };
        let points = self
            .pair_balance
            .points(nl.len(), align, MIN_PAIRS_PER_MEMBER);
        let mut partials = if self.tracking_stress {
            vec![StressSums::default(); nl.len().div_ceil(STRESS_CHUNK)]
        } else {
            Vec::new()
        };
        let stress: PerShare<Option<&mut [StressSums]>> = if self.tracking_stress {
            let chunk_points: PerShare<usize> =
                points.iter().map(|p| p.div_ceil(STRESS_CHUNK)).collect();
            team::split_at_points(&mut partials, &chunk_points)
                .into_iter()
                .map(Some)
                .collect()
        } else {
            points.windows(2).map(|_| None).collect()
        };
        let pieces: PerShare<_> = h
            .tangential
            .split_at_points(&points)
            .into_iter()
            .zip(team::split_at_points(&mut h.delta, &points))
            .zip(team::split_at_points(&mut self.output, &points))
            .zip(stress)
            .collect();
        // each share is timed to its end from the phase's start (see
        // `team::Balance`: cuts learned from those times even out when the
        // shares end, which is what the caller waits for)
        let phase_start = Instant::now();
        let results = team::map_pieces(pieces, |k, (((tangential, delta), output), stress)| {
            let pairs = PairsMut {
                first: points[k],
                tangential,
                delta,
                output,
                stress,
            };
            let bad = kernel::evaluate_chunk(&scene, pairs);
            (bad, phase_start.elapsed().as_secs_f64())
        });
        let seconds: PerShare<f64> = results.iter().map(|r| r.1).collect();
        self.pair_balance.learn(&points, &seconds);
        let worst = results
            .into_iter()
            .filter_map(|r| r.0)
            .min_by_key(|(pair, _)| *pair);
        if worst.is_none() && self.tracking_stress {
            // added in chunk order, as `stress` adds them
            self.contact_stress = Some(sum_of_partials(partials, StressSums::default()));
        }
        if let Some((pair, ratio)) = worst {
            if ratio.is_nan() {
                // a NaN position or velocity reached the contact geometry
                return Err(PhysicsError::NonFinite {
                    quantity: "contact geometry (position or velocity)",
                    particle: nl.pair_i[pair] as usize,
                    step: self.step,
                });
            }
            return Err(PhysicsError::ExcessiveOverlap {
                step: self.step,
                i: nl.pair_i[pair] as usize,
                j: nl.pair_j[pair] as usize,
                ratio,
                limit: self.params.max_overlap,
            });
        }
        Ok(())
    }

    /// Gather the pair forces onto the particles and kick them by `kick_dt / 2`.
    fn gather_and_kick<const FRICTIONAL: bool>(
        &mut self,
        kick_dt: f64,
    ) -> Result<(), PhysicsError> {
        self.gather_phase::<FRICTIONAL>(kick_dt, None).map(|_| ())
    }

    /// [`Self::gather_and_kick`] of this step, then in the same phase of the
    /// team [`Self::kick_drift`] of the next (see [`Self::run`]); returns the
    /// next step's largest displacement since the last neighbour build (m).
    fn gather_kick_drift<const FRICTIONAL: bool>(&mut self, dt: f64) -> Result<f64, PhysicsError> {
        self.gather_phase::<FRICTIONAL>(dt, Some(dt))
    }

    /// The gather and second half kick by `kick_dt / 2`, then, with
    /// `drift_dt`, the next step's first half kick and drift in the same
    /// phase, each member on its own particles; returns the largest
    /// displacement since the last neighbour build (m; 0 without a drift).
    fn gather_phase<const FRICTIONAL: bool>(
        &mut self,
        kick_dt: f64,
        drift_dt: Option<f64>,
    ) -> Result<f64, PhysicsError> {
        // only the AVX-512 gather walks a plan
        if simd::active() == Isa::Avx512 && !self.gather_plan.is_for(&self.neighbors) {
            self.gather_plan = GatherPlan::build(&self.neighbors);
        }
        let half = 0.5 * kick_dt;
        let p = &mut self.particles;
        let pairs = gather::Pairs {
            neighbors: &self.neighbors,
            plan: &self.gather_plan,
            output: &self.output,
            delta: &self.history.delta,
            radius: &p.radius,
        };
        let kick = gather::Kick {
            half_dt: half,
            inv_mass: &p.inv_mass,
            inv_inertia: &p.inv_inertia,
        };
        let (h, h_inv) = (self.cell.matrix(), self.cell.inverse());
        let reference = &self.neighbors.reference;
        // the shares of both parts (the same alignment and minimum)
        const _: () = assert!(gather::GROUP == integrate::GROUP);
        let points = self
            .gather_balance
            .points(p.len(), gather::GROUP, MIN_PARTICLES_PER_MEMBER);
        let pieces: PerShare<_> = team::split_at_points(&mut p.force, &points)
            .into_iter()
            .zip(team::split_at_points(&mut p.torque, &points))
            .zip(team::split_at_points(&mut p.velocity, &points))
            .zip(team::split_at_points(&mut p.spin, &points))
            .zip(team::split_at_points(&mut p.position, &points))
            .collect();
        // timed to each share's end from the phase's start, as the pairs are
        let phase_start = Instant::now();
        let results = team::map_pieces(
            pieces,
            |k, ((((force, torque), velocity), spin), position)| {
                let first = points[k];
                let mine = gather::ParticlesMut {
                    force: &mut *force,
                    torque: &mut *torque,
                    velocity: &mut *velocity,
                    spin: &mut *spin,
                };
                let bad = gather::gather_and_kick::<FRICTIONAL>(&pairs, &kick, first, mine);
                let Some(dt) = drift_dt else {
                    return (bad, 0.0, 0.0);
                };
                // the drift of this share's particles, indexed from its first
                let end = first + force.len();
                let drift = integrate::Drift {
                    h,
                    h_inv,
                    dt,
                    force,
                    torque,
                    inv_mass: &kick.inv_mass[first..end],
                    inv_inertia: &kick.inv_inertia[first..end],
                    reference: &reference[first..end],
                    frictional: FRICTIONAL,
                };
                let max2 = integrate::kick_drift(&drift, 0, position, velocity, spin);
                (bad, max2, phase_start.elapsed().as_secs_f64())
            },
        );
        if drift_dt.is_some() {
            // learned from the phase of `run`'s steps only: without the
            // drift the shares' costs differ in another proportion
            let seconds: PerShare<f64> = results.iter().map(|r| r.2).collect();
            self.gather_balance.learn(&points, &seconds);
        }
        let bad = results.iter().filter_map(|r| r.0).min();
        if let Some(i) = bad {
            return Err(PhysicsError::NonFinite {
                quantity: "force or velocity",
                particle: i,
                step: self.step,
            });
        }
        Ok(results.iter().map(|r| r.1).fold(0.0, f64::max).sqrt())
    }

    /// First half kick and drift; returns the largest displacement since the
    /// last neighbour build, in metres, measured in the current cell.
    fn kick_drift(&mut self, dt: f64) -> f64 {
        self.contact_stress = None;
        let frictional = self.frictional();
        let p = &mut self.particles;
        let drift = integrate::Drift {
            h: self.cell.matrix(),
            h_inv: self.cell.inverse(),
            dt,
            force: &p.force,
            torque: &p.torque,
            inv_mass: &p.inv_mass,
            inv_inertia: &p.inv_inertia,
            reference: &self.neighbors.reference,
            frictional,
        };
        let points = team::split_points(p.len(), integrate::GROUP, MIN_PARTICLES_PER_MEMBER);
        let pieces: PerShare<_> = team::split_at_points(&mut p.position, &points)
            .into_iter()
            .zip(team::split_at_points(&mut p.velocity, &points))
            .zip(team::split_at_points(&mut p.spin, &points))
            .collect();
        let max2 = team::map_pieces(pieces, |k, ((s, v), w)| {
            integrate::kick_drift(&drift, points[k], s, v, w)
        })
        .into_iter()
        .fold(0.0, f64::max);
        max2.sqrt()
    }

    /// Wrap positions, rebuild the neighbour list and carry each surviving
    /// pair's history over (both lists are sorted by (i, j)).
    fn rebuild_neighbors(&mut self) -> Result<(), PhysicsError> {
        self.contact_stress = None;
        let p = &mut self.particles;
        p.position.par_iter_mut().for_each(|s| *s = wrap(*s));
        let skin = self.params.skin * p.radius.iter().cloned().fold(f64::INFINITY, f64::min);
        let mut fresh = NeighborList::build(&self.cell, &p.position, &p.radius, skin)?;
        fresh.builds = self.neighbors.builds + 1;
        let old = &self.neighbors;
        let mut history = Histories::apart(fresh.len());
        if !old.is_empty() {
            for i in 0..p.len() {
                let (a0, a1) = (old.first[i] as usize, old.first[i + 1] as usize);
                let (b0, b1) = (fresh.first[i] as usize, fresh.first[i + 1] as usize);
                let (mut a, mut b) = (a0, b0);
                while a < a1 && b < b1 {
                    match old.pair_j[a].cmp(&fresh.pair_j[b]) {
                        std::cmp::Ordering::Less => a += 1,
                        std::cmp::Ordering::Greater => b += 1,
                        std::cmp::Ordering::Equal => {
                            history.set(b, self.history.get(a));
                            a += 1;
                            b += 1;
                        }
                    }
                }
            }
        }
        // outputs are refreshed by the next evaluation
        let output = vec![PairOutput::default(); fresh.len()];
        self.neighbors = fresh;
        self.history = history;
        self.output = output;
        self.stability.cleared = None;
        self.stability.due = true;
        Ok(())
    }
}

impl System {
    /// Check a system read from a checkpoint before anything relies on it:
    /// what [`System::new`] and the steps guarantee, and what the kernels
    /// (which index the particle arrays with the pair numbers without bounds
    /// checks), the gather plan (rebuilt from the list after a restart) and
    /// the passes over the pairs assume. The cell finite and invertible; the
    /// particles consistent and finite ([`Particles::validate`]); the list
    /// one for these particles ([`NeighborList::validate`]); one history and
    /// one output per pair, finite, overlaps >= 0; the material, friction and
    /// engine parameters valid, the effective moduli and damping the ones
    /// they give; dt finite, > 0 and within the Rayleigh time. A checkpoint
    /// that fails is refused with the reason, never stepped.
    pub fn validate(&self) -> Result<(), String> {
        use super::neighbor::first_non_finite;
        self.cell.validate()?;
        self.particles
            .validate()
            .map_err(|e| format!("particles: {e}"))?;
        let n = self.particles.len();
        self.neighbors
            .validate(n)
            .map_err(|e| format!("neighbour list: {e}"))?;
        let pairs = self.neighbors.len();
        if self.history.delta.len() != pairs || self.history.tangential.len() != pairs {
            return Err(format!(
                "{} contact histories for {pairs} neighbour pairs",
                self.history.len()
            ));
        }
        if self.output.len() != pairs {
            return Err(format!(
                "{} pair outputs for {pairs} neighbour pairs",
                self.output.len()
            ));
        }
        for (p, h) in self.history.iter().enumerate() {
            if !(h.delta.is_finite()
                && h.delta >= 0.0
                && h.tangential.iter().all(|x| x.is_finite()))
            {
                return Err(format!(
                    "contact history of pair {p} (overlap {}, tangential force {:?}) is not finite and non-negative",
                    h.delta,
                    h.tangential.as_slice()
                ));
            }
        }
        first_non_finite(
            "pair output",
            self.output
                .iter()
                .flat_map(|o| o.force.iter().chain(o.lever.iter())),
        )?;
        self.material
            .validate()
            .map_err(|e| format!("material: {e}"))?;
        self.params
            .validate()
            .map_err(|e| format!("engine parameters: {e}"))?;
        if !(self.friction.is_finite() && self.friction >= 0.0) {
            return Err(format!(
                "friction = {} is not finite and >= 0",
                self.friction
            ));
        }
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs();
        let (e_star, g_star) = (
            effective_young(&self.material, &self.material),
            effective_shear(&self.material, &self.material),
        );
        if !(close(self.e_star, e_star) && close(self.g_star, g_star)) {
            return Err(format!(
                "effective moduli E* = {}, G* = {} are not the material's ({e_star}, {g_star})",
                self.e_star, self.g_star
            ));
        }
        let damping = self
            .params
            .contact
            .dashpot()
            .map_err(|e| format!("engine parameters: {e}"))?;
        let same_damping = match (self.damping, damping) {
            (None, None) => true,
            (Some(a), Some(b)) => close(a.alpha, b.alpha) || a.alpha == b.alpha,
            _ => false,
        };
        if !same_damping {
            return Err(format!(
                "normal damping {:?} is not the one of restitution {:?}",
                self.damping, self.params.contact.restitution
            ));
        }
        // a rebuild of the list bins the cell by the search distance: a cell
        // far larger than its spheres (solid fraction below 1e-3) would ask
        // for an allocation beyond memory
        let radius = &self.particles.radius;
        let r_min = radius.iter().cloned().fold(f64::INFINITY, f64::min);
        let r_max = radius.iter().cloned().fold(0.0, f64::max);
        let cutoff = 2.0 * r_max + self.params.skin * r_min;
        let bins: f64 = self
            .cell
            .perpendicular_widths()
            .iter()
            .map(|w| (w / cutoff).floor().max(1.0))
            .product();
        let most = 1024.0 * n as f64 + 65536.0;
        if bins.is_nan() || bins > most {
            return Err(format!(
                "the cell holds {bins:e} neighbour bins for {n} particles (at most {most:e}): far emptier than any packing"
            ));
        }
        let t_r = self.rayleigh_time();
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= t_r) {
            return Err(format!(
                "dt = {} s does not lie in (0, t_R = {t_r} s]",
                self.dt
            ));
        }
        Ok(())
    }
}

/// R* of pair `p` of the neighbour list.
#[inline]
fn pair_r_star(nl: &NeighborList, radius: &[f64], p: usize) -> f64 {
    effective_radius(radius[nl.pair_i[p] as usize], radius[nl.pair_j[p] as usize])
}

/// Name the first non-finite entry of a particle state.
fn check_finite_state(p: &Particles) -> Result<(), PhysicsError> {
    let fields: [(&'static str, &Vec<Vector3<f64>>); 3] = [
        ("position", &p.position),
        ("velocity", &p.velocity),
        ("angular velocity", &p.spin),
    ];
    for (quantity, values) in fields {
        if let Some(particle) = values.iter().position(|v| !v.iter().all(|x| x.is_finite())) {
            return Err(PhysicsError::NonFinite {
                quantity,
                particle,
                step: 0,
            });
        }
    }
    Ok(())
}

fn check_friction(mu: f64) -> Result<(), PhysicsError> {
    check(
        "friction",
        mu,
        mu >= 0.0,
        "must be >= 0 (0 selects the frictionless kernel)",
    )?;
    Ok(())
}

#[derive(Debug, Clone, Copy)]
struct Count(f64, usize);

impl std::ops::Add for Count {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self(self.0 + o.0, self.1 + o.1)
    }
}

impl From<Count> for (f64, usize) {
    fn from(c: Count) -> Self {
        (c.0, c.1)
    }
}

#[cfg(test)]
mod validate_tests {
    //! A checkpoint that decodes but breaks an invariant the kernels rely on
    //! is refused by `validate`, before and after a trip through the codec
    //! (the store's path), naming what is wrong.
    use super::*;
    use crate::cell::Cell;

    fn small() -> System {
        let mut system = lattice(2.05);
        system.particles.velocity[5] = Vector3::new(1e-3, 0.0, 0.0);
        system.run(20).unwrap();
        system
    }

    /// 64 glass spheres of R = 0.1 mm on a jittered cubic lattice of
    /// `spacing` radii.
    pub(super) fn lattice(spacing: f64) -> System {
        let r = 1e-4;
        let a = spacing * r;
        let k = 4;
        let mut s = Vec::new();
        for x in 0..k {
            for y in 0..k {
                for z in 0..k {
                    let jitter = 1e-3 * ((x * 7 + y * 3 + z) % 5) as f64;
                    s.push(Vector3::new(
                        (x as f64 + 0.5) / k as f64 + jitter,
                        (y as f64 + 0.5) / k as f64,
                        (z as f64 + 0.5) / k as f64,
                    ));
                }
            }
        }
        let radius = vec![r; s.len()];
        let p = Particles::new(s, radius, &Material::GLASS).unwrap();
        let cell = Cell::cubic(a * k as f64).unwrap();
        System::new(cell, p, Material::GLASS, 0.5, EngineParams::default()).unwrap()
    }

    /// The cell with matrix `field` scaled by `factor` (its fields are
    /// private: edited through serde, as a crafted checkpoint would be).
    fn edit_cell(cell: &Cell, field: &str, factor: f64) -> Cell {
        let mut v = serde_json::to_value(cell).unwrap();
        for x in v[field].as_array_mut().unwrap() {
            *x = serde_json::json!(x.as_f64().unwrap() * factor);
        }
        serde_json::from_value(v).unwrap()
    }

    /// Through bincode as the store's codec runs it (`config::standard()`,
    /// the payload after the codec's header): what a checkpoint brings back.
    fn through_the_codec(system: &System) -> System {
        let config = bincode::config::standard();
        let bytes = bincode::serde::encode_to_vec(system, config).unwrap();
        bincode::serde::decode_from_slice(&bytes, config).unwrap().0
    }

    fn refused(system: &System, what: &str, needle: &str) {
        let e = system.validate().expect_err(what);
        assert!(e.contains(needle), "{what}: {e}");
        let back = through_the_codec(system);
        let e = back.validate().expect_err(what);
        assert!(e.contains(needle), "{what} (decoded): {e}");
    }

    #[test]
    fn a_sound_system_validates_before_and_after_the_codec() {
        let s = small();
        assert!(s.neighbor_pairs() > 0);
        s.validate().unwrap();
        through_the_codec(&s).validate().unwrap();
    }

    #[test]
    fn crafted_systems_are_refused() {
        let base = small();
        let n = base.len() as u32;
        let pairs = base.neighbor_pairs() as u32;
        type Edit = fn(&mut System, u32, u32);
        let edits: &[(&str, &str, Edit)] = &[
            ("pair_j past the particles", "i < j <", |s, n, _| {
                s.neighbors.pair_j[0] = n
            }),
            ("huge pair_j", "i < j <", |s, _, _| {
                *s.neighbors.pair_j.last_mut().unwrap() = u32::MAX
            }),
            ("pair_i = pair_j", "i < j <", |s, _, _| {
                s.neighbors.pair_i[0] = s.neighbors.pair_j[0]
            }),
            ("pairs out of order", "order", |s, _, _| {
                s.neighbors.pair_j.swap(0, 1)
            }),
            ("pair_j shorter", "pair_j", |s, _, _| {
                s.neighbors.pair_j.pop();
            }),
            ("first offset past the pairs", "first", |s, _, p| {
                s.neighbors.first[1] = p + 1
            }),
            ("first offsets too few", "first", |s, _, _| {
                s.neighbors.first.pop();
            }),
            (
                "first run over another particle's pair",
                "first",
                |s, _, _| s.neighbors.first[1] += 1,
            ),
            ("second_pairs past the pairs", "second", |s, _, p| {
                s.neighbors.second_pairs[0] = p
            }),
            ("second_pairs repeated", "second", |s, _, _| {
                s.neighbors.second_pairs[1] = s.neighbors.second_pairs[0]
            }),
            ("second offsets shifted", "second", |s, _, _| {
                let last = s.neighbors.second.len() - 1;
                s.neighbors.second[last] += 1
            }),
            ("reference short", "reference", |s, _, _| {
                s.neighbors.reference.pop();
            }),
            ("reference NaN", "reference", |s, _, _| {
                s.neighbors.reference[3].y = f64::NAN
            }),
            ("history short", "contact histories", |s, _, _| {
                s.history.delta.pop();
            }),
            ("history NaN", "contact history", |s, _, _| {
                s.history.delta[0] = f64::NAN
            }),
            ("outputs short", "pair outputs", |s, _, _| {
                s.output.pop();
            }),
            ("output inf", "pair output", |s, _, _| {
                s.output[0].force.x = f64::INFINITY
            }),
            ("no particles", "particles", |s, _, _| {
                s.particles = Particles {
                    position: vec![],
                    velocity: vec![],
                    spin: vec![],
                    force: vec![],
                    torque: vec![],
                    radius: vec![],
                    inv_mass: vec![],
                    inv_inertia: vec![],
                }
            }),
            ("velocity short", "velocity", |s, _, _| {
                s.particles.velocity.pop();
            }),
            ("radius short", "radius", |s, n, _| {
                s.particles.radius.truncate(n as usize - 1)
            }),
            ("radius 0", "radius", |s, _, _| s.particles.radius[2] = 0.0),
            ("inv_mass negative", "inv_mass", |s, _, _| {
                s.particles.inv_mass[2] = -1.0
            }),
            ("position NaN", "position", |s, _, _| {
                s.particles.position[1].z = f64::NAN
            }),
            ("spin inf", "spin", |s, _, _| {
                s.particles.spin[1].x = f64::NEG_INFINITY
            }),
            ("singular cell", "cell", |s, _, _| {
                s.cell = edit_cell(&s.cell, "h", 0.0)
            }),
            ("cell inverse wrong", "inverse", |s, _, _| {
                s.cell = edit_cell(&s.cell, "h_inv", 2.0)
            }),
            ("dt 0", "dt", |s, _, _| s.dt = 0.0),
            ("dt NaN", "dt", |s, _, _| s.dt = f64::NAN),
            ("dt above t_R", "dt", |s, _, _| s.dt *= 1e3),
            ("friction NaN", "friction", |s, _, _| s.friction = f64::NAN),
            ("E* changed", "effective moduli", |s, _, _| s.e_star *= 2.0),
            ("damping without restitution", "damping", |s, _, _| {
                s.damping = Some(NormalDamping { alpha: 0.3 })
            }),
            ("material", "material", |s, _, _| s.material.poisson = 0.7),
            ("skin 0", "skin", |s, _, _| s.neighbors.skin = 0.0),
            ("a vast cell", "neighbour bins", |s, _, _| {
                s.cell = edit_cell(&s.cell, "h", 1e4);
                s.cell = edit_cell(&s.cell, "h_inv", 1e-4);
            }),
        ];
        for (what, needle, edit) in edits {
            let mut s = base.clone();
            edit(&mut s, n, pairs);
            refused(&s, what, needle);
        }
    }
}

#[cfg(test)]
mod time_step_tests {
    use super::validate_tests::lattice;
    use super::*;

    /// FIRE lowers its step at each restart and raises it again: a raise
    /// back within what the last check cleared needs no new pass, one past
    /// it is checked at the next step (where the estimate may clear it, or
    /// refuse it and stay due), and a rebuild, an affine strain step or a
    /// change of friction drops what was cleared (a minimiser's own strain
    /// increments do not).
    #[test]
    fn a_raised_time_step_is_checked_again_only_beyond_what_the_last_check_cleared() {
        // 2% overlaps: the stability limit lies below t_R
        let mut s = lattice(1.98);
        let (dt, t_r) = (s.dt(), s.rayleigh_time());
        s.step().unwrap();
        let cleared = s.stability.cleared.expect("the first step's check");
        let Clearance::Bound(bound) = cleared else {
            panic!("the one-pass bound clears the default step: {cleared:?}")
        };
        assert!(cleared.clears(dt) && !s.stability.due);
        s.set_dt(0.5 * dt).unwrap();
        s.set_dt(dt).unwrap();
        assert!(!s.stability.due, "raised back within what was cleared");
        s.run(3).unwrap();

        // the bound clears up to 2 / sqrt(bound), the estimate further
        let (by_bound, limit) = (2.0 / bound.sqrt(), s.stable_time_step());
        assert!(
            dt < by_bound && 1.1 * by_bound < 0.9 * limit && limit < 0.9 * t_r,
            "dt {dt:e}, bound's {by_bound:e}, limit {limit:e}, t_R {t_r:e}"
        );
        // past the bound's: checked, and cleared by the estimate
        s.set_dt(1.1 * by_bound).unwrap();
        assert!(s.stability.due, "raised past what was cleared");
        s.step().unwrap();
        let cleared = s.stability.cleared.expect("cleared by the estimate");
        assert!(matches!(cleared, Clearance::Estimate(_)) && !s.stability.due);
        s.set_dt(0.9 * limit).unwrap();
        assert!(!s.stability.due, "within the estimate's clearance");
        s.step().unwrap();
        // past the limit: refused, and still due for the next try
        s.set_dt(0.9 * t_r).unwrap();
        assert!(s.stability.due);
        let before = s.steps();
        assert!(matches!(
            s.step(),
            Err(PhysicsError::UnstableTimeStep { .. })
        ));
        assert_eq!(s.steps(), before, "nothing may move");
        assert!(s.stability.cleared.is_none() && s.stability.due);
        assert!(s.step().is_err(), "a retry is checked again");

        // what drops a clearance
        let renewed = |s: &mut System| {
            s.check_time_step(dt, "test").unwrap();
            assert!(s.stability.cleared.is_some());
        };
        s.set_dt(dt).unwrap();
        renewed(&mut s);
        s.rebuild_neighbors().unwrap();
        assert!(s.stability.cleared.is_none() && s.stability.due);
        renewed(&mut s);
        s.deform(&(Matrix3::identity() * -1e-6)).unwrap();
        assert!(s.stability.cleared.is_some());
        s.apply_affine_strain(&(Matrix3::identity() * -1e-4))
            .unwrap();
        assert!(s.stability.cleared.is_none());
        renewed(&mut s);
        s.set_friction(0.0).unwrap();
        assert!(s.stability.cleared.is_none() && s.stability.due);
    }
}
