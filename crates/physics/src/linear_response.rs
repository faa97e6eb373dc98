//! The stiffness of a relaxed packing from its contact network, without
//! dynamics: the engine's force laws linearised about the equilibrium, the
//! particles' non-affine response condensed out by a sparse direct solve.
//!
//! Degrees of freedom: the translation u and, with friction, the rotation
//! theta of every load-bearing particle (rattlers removed, one particle's
//! translation pinned against the rigid translations of the periodic
//! cell), driven by an imposed strain eps (x -> (I + eps) x). For a contact
//! (i, j) with branch l = x_j - x_i, L = |l|, n = l / L, P = I - n n,
//! overlap delta, normal force F >= 0 (on i: -F n), tangential force F_t
//! (on i) and lever arms a_i = R_i - delta/2, a_j = R_j - delta/2, the
//! increments follow the engine's update rules one by one (SPEC 3, 4):
//!
//! - dl = u_j - u_i + eps l; d delta = -n.dl; dn = P dl / L;
//! - normal: d(-F n) = k_n (n.dl) n - (F / L) P dl (k_n = 2 E* a, and the
//!   force turning with the branch);
//! - tangential, sticking: the spring's slip k_t P (dl - (a_i theta_i +
//!   a_j theta_j) x n) (k_t = 8 G* a, the affine part included as the
//!   engine adds it to every imposed strain); the stored force carried into
//!   the new tangent plane, -n (dn.F_t), and turned by the twist
//!   (theta_i + theta_j).n / 2 about n; with the rescale variant, scaled by
//!   k_t(new)/k_t(old) where the overlap falls: F_t d delta / (2 delta);
//! - tangential, sliding (a contact at the Coulomb limit, or sliding at
//!   the end of the loading step the state was frozen after, with unit
//!   direction t = F_t / |F_t|, that the increment loads further): the
//!   truncation to mu F_n keeps the sticking increment across t and
//!   replaces its part along t by mu dF_n;
//! - torques a_i n x F_t on i and a_j n x F_t on j, with d a = (n.dl) / 2;
//! - stress sigma = (1/V) sum f (x) l: d sigma = (1/V) sum (df (x) l +
//!   f (x) dl) - sigma tr(eps).
//!
//! Two rules are one-sided: the rescale acts only where the overlap falls,
//! and a contact at the limit slides only where it is loaded further. So
//! each strain column is solved for its own sign (the probes' forward
//! sign), and its set of unloading and sliding contacts is found by
//! iteration: solve with the sets the last solution implied, until they no
//! longer change. The matrix is not symmetric (the turning tangential
//! forces, the rescale and the sliding rule), so each solve is GMRES,
//! preconditioned by the sparse LDL^T factor of the symmetric part of the
//! elastic tangent (every contact sticking, none unloading; eliminated in
//! a nested-dissection order, [`crate::ordering`]), and a
//! branch's six columns run in lockstep so that each application of the
//! factor serves all of them at once; a frictionless packing has no
//! rotations and no tangential terms.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    LdltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{Pair, SparseColMat, SparseColMatRef, SymbolicSparseColMat};
use faer::{Accum, Conj, Mat, MatMut, Par, Side};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Which tangent the contacts at the Coulomb limit get.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Branch {
    /// Every contact sticks: the response to the smallest probes.
    Elastic,
    /// A contact at the Coulomb limit, or sliding along the loading path,
    /// that the increment loads further slides (no tangential stiffness
    /// along its slip): the incrementally frictionless branch of La
    /// Ragione et al.
    Sliding,
}

impl Branch {
    pub fn label(self) -> &'static str {
        match self {
            Self::Elastic => "elastic",
            Self::Sliding => "sliding",
        }
    }
}

/// The strain components, as the columns (and stress rows) of
/// [`LinearResponse::voigt`]: zero-based (p, q).
pub const COMPONENTS: [(usize, usize); 6] = [(0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)];

/// "11", "22", ... of [`COMPONENTS`].
pub const COMPONENT_LABELS: [&str; 6] = ["11", "22", "33", "12", "13", "23"];

/// Row or column of the component (p, q) in [`COMPONENTS`].
pub fn component_index(p: usize, q: usize) -> usize {
    let (p, q) = (p.min(q), p.max(q));
    COMPONENTS
        .iter()
        .position(|&c| c == (p, q))
        .expect("p, q < 3")
}

/// One touching contact of a relaxed state, as the linearisation reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkContact {
    pub i: u32,
    pub j: u32,
    /// x_j - x_i, minimum image (m).
    pub branch: Vector3<f64>,
    /// Overlap (m), > 0.
    pub delta: f64,
    /// Lever arms from the centres to the contact point (m).
    pub arm_i: f64,
    pub arm_j: f64,
    /// Normal and tangential stiffness (N/m): 2 E* a and 8 G* a (0 without friction).
    pub k_n: f64,
    pub k_t: f64,
    /// Elastic normal force (N), repulsive positive.
    pub normal_force: f64,
    /// Tangential force on i from j (N).
    pub tangential: Vector3<f64>,
    /// At the Coulomb limit (to rounding: the truncation leaves it there).
    pub at_limit: bool,
    /// Sliding at the end of the loading step the state was frozen after
    /// (a relaxation at fixed cell then lets most such contacts fall just
    /// below the limit): with `at_limit`, what the sliding branch lets slide.
    pub slid_on_path: bool,
}

impl NetworkContact {
    /// Whether the sliding branch lets it slide where the strain loads it
    /// further: at the limit now, or sliding along the loading path.
    pub fn may_slide(&self) -> bool {
        (self.at_limit || self.slid_on_path) && self.tangential != Vector3::zeros()
    }
}

/// A relaxed state's contact network: what [`linear_response`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    pub particles: usize,
    /// Cell volume (m^3).
    pub volume: f64,
    /// Friction coefficient mu; 0: no rotations, no tangential terms.
    pub friction: f64,
    /// Whether the tangential force is rescaled with k_t on unloading.
    pub rescale: bool,
    pub contacts: Vec<NetworkContact>,
    /// Each particle's scaled position: only for the factorization's
    /// fill-reducing order ([`crate::ordering`]).
    pub positions: Vec<Vector3<f64>>,
}

impl Network {
    pub fn frictional(&self) -> bool {
        self.friction > 0.0
    }

    /// Contact stress (1/V) sum f (x) l (Pa).
    pub fn stress(&self) -> Matrix3<f64> {
        let mut s = Matrix3::zeros();
        for c in &self.contacts {
            let n = c.branch / c.branch.norm();
            s += (c.tangential - n * c.normal_force) * c.branch.transpose();
        }
        s / self.volume
    }
}

/// What one strain column's solve did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColumnReport {
    /// "11", ..., "23".
    pub component: String,
    /// Sign of the strain the column was solved for (+1 or -1).
    pub sign: f64,
    /// |K x + b|_inf / |b|_inf of the final solve.
    pub residual: f64,
    /// Solves until the sets of unloading and sliding contacts settled.
    pub iterations: u32,
    /// Krylov iterations over those solves.
    pub krylov_iterations: usize,
    /// Whether they settled (within [`MAX_SET_ITERATIONS`]).
    pub settled: bool,
    /// Contacts that flipped at every solve of a two-cycle, held sticking.
    pub undecided: usize,
    /// Contacts whose overlap falls (rescaled, with the rescale variant).
    pub unloading: usize,
    /// Contacts at the limit that slide in this column (sliding branch).
    pub sliding: usize,
}

/// The linear-response tensor of one branch, and how it was solved.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearResponse {
    pub branch: Branch,
    /// A_ijpq (Pa): row ij, column pq in the order of [`COMPONENTS`]; a
    /// shear column is dSigma_ij / (2 e) of the strain eps_pq = eps_qp = e.
    pub voigt: [[f64; 6]; 6],
    pub columns: Vec<ColumnReport>,
    /// Particles kept, and rattlers removed (fewer than the contacts a
    /// particle needs to carry load, removed until none is left).
    pub load_bearing: usize,
    pub rattlers: usize,
    /// Contacts between load-bearing particles, and those dropped with the rattlers.
    pub contacts: usize,
    pub rattler_contacts: usize,
    /// Contacts of the network at the Coulomb limit, and those the sliding
    /// branch may let slide (at the limit, or sliding along the loading path).
    pub at_limit: usize,
    pub may_slide: usize,
    /// Unknowns of the solve.
    pub unknowns: usize,
    /// The solver, in words.
    pub solver: String,
    /// Largest residual over the columns.
    pub residual: f64,
}

impl LinearResponse {
    /// A_ijpq (Pa), zero-based indices, with the minor symmetries.
    pub fn modulus(&self, i: usize, j: usize, p: usize, q: usize) -> f64 {
        self.voigt[component_index(i, j)][component_index(p, q)]
    }
}

/// Why a linear response could not be computed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LinearError {
    #[error(
        "no load-bearing particles: every one of the {particles} particles has fewer than {needed} contacts once rattlers are removed (is the packing jammed?)"
    )]
    NoNetwork { particles: usize, needed: usize },
    #[error(
        "the stiffness matrix of {unknowns} unknowns is singular ({cause}); {weak} load-bearing particles have only {needed} contacts, whose zero modes are the usual cause"
    )]
    Singular {
        unknowns: usize,
        cause: String,
        weak: usize,
        needed: usize,
    },
}

/// Solves per column before giving up on settled sets.
pub const MAX_SET_ITERATIONS: u32 = 30;

/// Contacts a particle needs to carry load: d + 1 = 4 without friction
/// (fewer cannot balance positive normal forces stably), 2 with friction.
fn contacts_needed(frictional: bool) -> usize {
    if frictional { 2 } else { 4 }
}

/// The linearised increments of one contact, as matrices on
/// dl = u_j - u_i + eps l and on the rotations: the force on i,
/// df = f_l dl + t_i th_i + t_j th_j (the normal force does not depend on
/// the rotations), and the torques on i and j, ti_* and tj_*.
#[derive(Debug, Clone, Copy)]
struct Tangent {
    f_l: Matrix3<f64>,
    t_i: Matrix3<f64>,
    t_j: Matrix3<f64>,
    ti_l: Matrix3<f64>,
    ti_i: Matrix3<f64>,
    ti_j: Matrix3<f64>,
    tj_l: Matrix3<f64>,
    tj_i: Matrix3<f64>,
    tj_j: Matrix3<f64>,
}

/// [u]x: the matrix of v -> u x v.
fn cross_matrix(u: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -u.z, u.y, u.z, 0.0, -u.x, -u.y, u.x, 0.0)
}

/// The sticking tangential increment of a contact (see the module's
/// comment): matrices on dl, theta_i and theta_j.
fn sticking(
    c: &NetworkContact,
    unloading: bool,
    rescale: bool,
) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let len = c.branch.norm();
    let n = c.branch / len;
    let p = Matrix3::identity() - n * n.transpose();
    let ft = c.tangential;
    let mut t_l = p * c.k_t - n * ft.transpose() / len;
    if rescale && unloading {
        // F_t d delta / (2 delta), d delta = -n.dl
        t_l -= ft * n.transpose() / (2.0 * c.delta);
    }
    let twist = (n.cross(&ft)) * n.transpose() * 0.5;
    let nx = cross_matrix(&n);
    (
        t_l,
        twist + nx * (c.k_t * c.arm_i),
        twist + nx * (c.k_t * c.arm_j),
    )
}

fn tangent(c: &NetworkContact, unloading: bool, sliding: bool, net: &Network) -> Tangent {
    let len = c.branch.norm();
    let n = c.branch / len;
    let p = Matrix3::identity() - n * n.transpose();
    let normal = n * n.transpose() * c.k_n - p * (c.normal_force / len);
    if !net.frictional() {
        return frictionless(normal);
    }
    let (mut t_l, mut t_i, mut t_j) = sticking(c, unloading, net.rescale);
    if sliding {
        let t = c.tangential / c.tangential.norm();
        // the rescale is along t: the truncation replaces it anyway
        (t_l, t_i, t_j) = across(&t, t_l, t_i, t_j);
        t_l -= t * n.transpose() * (net.friction * c.k_n);
    }
    with_torques(c, &n, normal, t_l, t_i, t_j)
}

/// The contact's springs without its forces: no pre-stress, no stored
/// tangential force.
fn bare(c: &NetworkContact) -> NetworkContact {
    NetworkContact {
        normal_force: 0.0,
        tangential: Vector3::zeros(),
        ..*c
    }
}

/// A frictionless contact: the normal force's tangent alone.
fn frictionless(normal: Matrix3<f64>) -> Tangent {
    let z = Matrix3::zeros();
    Tangent {
        f_l: normal,
        t_i: z,
        t_j: z,
        ti_l: z,
        ti_i: z,
        ti_j: z,
        tj_l: z,
        tj_i: z,
        tj_j: z,
    }
}

/// A tangential increment's part across the slip direction t.
fn across(
    t: &Vector3<f64>,
    t_l: Matrix3<f64>,
    t_i: Matrix3<f64>,
    t_j: Matrix3<f64>,
) -> (Matrix3<f64>, Matrix3<f64>, Matrix3<f64>) {
    let q = Matrix3::identity() - t * t.transpose();
    (q * t_l, q * t_i, q * t_j)
}

/// The contact's tangent from its normal and tangential force increments:
/// the torques a n x F_t, with the lever arms' change and the stored
/// force turning with the branch.
fn with_torques(
    c: &NetworkContact,
    n: &Vector3<f64>,
    normal: Matrix3<f64>,
    t_l: Matrix3<f64>,
    t_i: Matrix3<f64>,
    t_j: Matrix3<f64>,
) -> Tangent {
    let len = c.branch.norm();
    let p = Matrix3::identity() - n * n.transpose();
    let ft = c.tangential;
    let nx = cross_matrix(n);
    let arm_change = n.cross(&ft) * n.transpose() * 0.5;
    let turning = cross_matrix(&ft) * p / len;
    Tangent {
        f_l: normal + t_l,
        t_i,
        t_j,
        ti_l: arm_change - turning * c.arm_i + nx * t_l * c.arm_i,
        ti_i: nx * t_i * c.arm_i,
        ti_j: nx * t_j * c.arm_i,
        tj_l: arm_change - turning * c.arm_j + nx * t_l * c.arm_j,
        tj_i: nx * t_i * c.arm_j,
        tj_j: nx * t_j * c.arm_j,
    }
}

/// Where each particle's unknowns sit: translation and rotation offsets
/// (None: removed as a rattler, or pinned).
#[derive(Debug, Clone)]
struct Unknowns {
    translation: Vec<Option<usize>>,
    rotation: Vec<Option<usize>>,
    count: usize,
}

impl Unknowns {
    fn new(load_bearing: &[bool], frictional: bool) -> Self {
        let n = load_bearing.len();
        let (mut translation, mut rotation) = (vec![None; n], vec![None; n]);
        let mut count = 0;
        let mut pinned = false;
        for p in 0..n {
            if !load_bearing[p] {
                continue;
            }
            // the first load-bearing particle's translation is pinned: the
            // periodic network's rigid translations are its zero modes
            if pinned {
                translation[p] = Some(count);
                count += 3;
            }
            pinned = true;
            if frictional {
                rotation[p] = Some(count);
                count += 3;
            }
        }
        Self {
            translation,
            rotation,
            count,
        }
    }
}

/// The unknowns' elimination order (new position -> unknown) by nested
/// dissection of the load-bearing particles ([`crate::ordering`]).
fn elimination_order(net: &Network, kept: &[usize], keep: &[bool], u: &Unknowns) -> Vec<usize> {
    let pairs: Vec<(u32, u32)> = kept
        .iter()
        .map(|&k| (net.contacts[k].i, net.contacts[k].j))
        .collect();
    let particles: Vec<u32> = (0..net.particles as u32)
        .filter(|&p| keep[p as usize])
        .collect();
    let mut order = Vec::with_capacity(u.count);
    for p in crate::ordering::nested_dissection(&net.positions, &pairs, &particles) {
        for o in [u.translation[p as usize], u.rotation[p as usize]]
            .into_iter()
            .flatten()
        {
            order.extend(o..o + 3);
        }
    }
    order
}

/// Which particles carry load ([`crate::packing::load_bearing`]).
fn load_bearing(net: &Network, needed: usize) -> Vec<bool> {
    let pairs: Vec<(u32, u32)> = net.contacts.iter().map(|c| (c.i, c.j)).collect();
    crate::packing::load_bearing(net.particles, &pairs, needed)
}

/// The increments of one contact given the unknowns: (dl, theta_i, theta_j).
fn contact_motion(
    c: &NetworkContact,
    x: &[f64],
    u: &Unknowns,
    eps: &Matrix3<f64>,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let read =
        |o: Option<usize>| o.map_or(Vector3::zeros(), |k| Vector3::new(x[k], x[k + 1], x[k + 2]));
    let (i, j) = (c.i as usize, c.j as usize);
    let dl = read(u.translation[j]) - read(u.translation[i]) + eps * c.branch;
    (dl, read(u.rotation[i]), read(u.rotation[j]))
}

/// One column's matrix and right-hand side for the given sets: K, as
/// entries (row, column, value) handed to `entry` (duplicates summed; the
/// same places in the same order whatever the tangents' values), and b,
/// returned, with K x + b = 0 the linearised balance of forces and torques.
fn assemble(
    net: &Network,
    kept: &[usize],
    tangents: &[Tangent],
    u: &Unknowns,
    eps: &Matrix3<f64>,
    mut entry: impl FnMut(usize, usize, f64),
) -> Vec<f64> {
    let mut b = vec![0.0; u.count];
    let mut block = |rows: Option<usize>, cols: Option<usize>, m: &Matrix3<f64>| {
        if let (Some(r), Some(c)) = (rows, cols) {
            for a in 0..3 {
                for k in 0..3 {
                    entry(r + a, c + k, m[(a, k)]);
                }
            }
        }
    };
    for (&k, t) in kept.iter().zip(tangents) {
        let c = &net.contacts[k];
        let (i, j) = (c.i as usize, c.j as usize);
        let (ui, uj) = (u.translation[i], u.translation[j]);
        let (ri, rj) = (u.rotation[i], u.rotation[j]);
        // rows: force on i (+df), torque on i, force on j (-df), torque on j;
        // columns: u_i (-d/d dl), u_j (+d/d dl), theta_i, theta_j
        for (row, l, th_i, th_j) in [
            (ui, t.f_l, t.t_i, t.t_j),
            (ri, t.ti_l, t.ti_i, t.ti_j),
            (uj, -t.f_l, -t.t_i, -t.t_j),
            (rj, t.tj_l, t.tj_i, t.tj_j),
        ] {
            block(row, ui, &-l);
            block(row, uj, &l);
            block(row, ri, &th_i);
            block(row, rj, &th_j);
            if let Some(r) = row {
                let g = l * (eps * c.branch);
                for a in 0..3 {
                    b[r + a] += g[a];
                }
            }
        }
    }
    b
}

/// The linear response of `net` on `branch`, each column solved for the
/// strain sign `signs[k]` of [`COMPONENTS`]`[k]` (the probes' forward sign;
/// +1 where there is none).
pub fn linear_response(
    net: &Network,
    branch: Branch,
    signs: [f64; 6],
) -> Result<LinearResponse, LinearError> {
    let mut all = linear_responses(net, &[branch], signs)?;
    Ok(all.remove(0))
}

/// [`linear_response`] for several branches, sharing the factorization.
pub fn linear_responses(
    net: &Network,
    branches: &[Branch],
    signs: [f64; 6],
) -> Result<Vec<LinearResponse>, LinearError> {
    // one thread per solve, so that the bits do not depend on a thread
    // count (the pipeline runs its tasks side by side)
    faer::set_global_parallelism(faer::Par::Seq);
    let frictional = net.frictional();
    let needed = contacts_needed(frictional);
    let keep = load_bearing(net, needed);
    let load_bearing_count = keep.iter().filter(|&&k| k).count();
    if load_bearing_count == 0 {
        return Err(LinearError::NoNetwork {
            particles: net.particles,
            needed,
        });
    }
    let kept: Vec<usize> = (0..net.contacts.len())
        .filter(|&k| {
            let c = &net.contacts[k];
            keep[c.i as usize] && keep[c.j as usize]
        })
        .collect();
    let u = Unknowns::new(&keep, frictional);
    let weak = {
        let mut count = vec![0usize; net.particles];
        for &k in &kept {
            count[net.contacts[k].i as usize] += 1;
            count[net.contacts[k].j as usize] += 1;
        }
        count.iter().filter(|&&c| c == needed).count()
    };
    let singular = |cause: String| LinearError::Singular {
        unknowns: u.count,
        cause,
        weak,
        needed,
    };
    let (pattern, sticking) = Pattern::new(net, &kept, &u).map_err(&singular)?;
    let order = elimination_order(net, &kept, &keep, &u);
    let pre = Preconditioner::new(&pattern, &sticking, &order).map_err(&singular)?;
    let problem = Problem {
        net,
        kept: &kept,
        u: &u,
        pattern,
        slip: None,
    };
    let stress0 = net.stress();
    let at_limit = kept.iter().filter(|&&k| net.contacts[k].at_limit).count();
    let may_slide = kept
        .iter()
        .filter(|&&k| net.contacts[k].may_slide())
        .count();
    let slip = (branches.contains(&Branch::Sliding) && frictional && may_slide > 0)
        .then(|| SlipCorrection::new(&problem, &pre));
    let problem = Problem { slip, ..problem };
    let mut out = Vec::with_capacity(branches.len());
    for &branch in branches {
        let mut solves: Vec<ColumnSolve> = COMPONENTS
            .iter()
            .enumerate()
            .map(|(col, &(p, q))| {
                let sign = if signs[col] < 0.0 { -1.0 } else { 1.0 };
                let mut eps = Matrix3::zeros();
                eps[(p, q)] = sign;
                eps[(q, p)] = sign;
                ColumnSolve::new(&problem, eps, branch)
            })
            .collect();
        solve_in_lockstep(&problem, &mut solves, &pre);
        let mut voigt = [[0.0; 6]; 6];
        let mut columns = Vec::with_capacity(6);
        for (col, (&(p, q), solve)) in COMPONENTS.iter().zip(solves).enumerate() {
            let eps = solve.eps;
            let sign = eps[(p, q)];
            let solved = solve
                .outcome
                .expect("a column is solved once nothing is pending")
                .map_err(|cause| singular(format!("column {}: {cause}", COMPONENT_LABELS[col])))?;
            // the stress change of the solution
            let mut dsigma = Matrix3::zeros();
            for (&k, t) in kept.iter().zip(&solved.tangents) {
                let c = &net.contacts[k];
                let (dl, th_i, th_j) = contact_motion(c, &solved.x, &u, &eps);
                let df = t.f_l * dl + t.t_i * th_i + t.t_j * th_j;
                let n = c.branch / c.branch.norm();
                let f = c.tangential - n * c.normal_force;
                dsigma += df * c.branch.transpose() + f * dl.transpose();
            }
            dsigma = dsigma / net.volume - stress0 * eps.trace();
            // shear columns: dSigma = 2 A e
            let per_unit = sign * if p == q { 1.0 } else { 2.0 };
            for (row, &(i, j)) in COMPONENTS.iter().enumerate() {
                voigt[row][col] = dsigma[(i, j)] / per_unit;
            }
            columns.push(ColumnReport {
                component: COMPONENT_LABELS[col].to_string(),
                sign,
                residual: solved.residual,
                iterations: solved.iterations,
                krylov_iterations: solved.krylov_iterations,
                settled: solved.settled,
                undecided: solved.undecided,
                unloading: solved.sets.iter().filter(|s| s.0).count(),
                sliding: solved.sets.iter().filter(|s| s.1).count(),
            });
        }
        let residual = columns.iter().fold(0.0f64, |m, c| m.max(c.residual));
        out.push(LinearResponse {
            branch,
            voigt,
            columns,
            load_bearing: load_bearing_count,
            rattlers: net.particles - load_bearing_count,
            contacts: kept.len(),
            rattler_contacts: net.contacts.len() - kept.len(),
            at_limit,
            may_slide,
            unknowns: u.count,
            solver: SOLVER.to_string(),
            residual,
        });
    }
    Ok(out)
}

/// The solve, in words (for provenance).
pub const SOLVER: &str = "GMRES(300), right-preconditioned by the sparse LDL^T factor in single precision (faer 0.24, sequential, nested-dissection order from the particles' positions) of the symmetric part of the elastic tangent with every contact sticking and none unloading, on the sliding branch with each sliding set's rank-one terms by the Woodbury identity (in double precision); a branch's six columns in lockstep, sharing each application; every solve's matrix summed in place on one sparsity pattern; sets found at relative residual 1e-6 (a cycle of sets of any length holding its changing contacts sticking), the last solve at 1e-12";

/// Relative residual |K x + b|_2 / |b|_2 the Krylov solve stops at.
pub const TOLERANCE: f64 = 1e-12;
/// The same for the solves that only find the sets of unloading and
/// sliding contacts (the last solve, with the settled sets, is tight).
const SET_TOLERANCE: f64 = 1e-6;
/// Krylov iterations per solve before giving up.
pub const MAX_KRYLOV_ITERATIONS: usize = 2000;
const RESTART: usize = 300;
/// What a floored pivot of the preconditioner's factor becomes, relative
/// to the largest diagonal entry (see [`Preconditioner::new`]).
const SHIFT: f64 = 1e-9;
/// A pivot of the preconditioner's factor within this fraction of the
/// largest diagonal entry of zero is a zero to rounding and is set to
/// SHIFT times that entry, with its sign (measured with a double-precision
/// factor whose diagonal was raised by SHIFT of itself): on
/// the paper's N = 4000 state (in faer's AMD order), floors from 1e-14 to
/// 1e-12 all gave the fewest Krylov iterations (2e-16: a third more;
/// 1e-10: 40% more).
const PIVOT_FLOOR: f64 = 1e-12;

/// What every solve of one network reads: the network, its kept contacts,
/// where the unknowns sit, and on the sliding branch the sliding rule's
/// correction to the preconditioner.
struct Problem<'a> {
    net: &'a Network,
    kept: &'a [usize],
    u: &'a Unknowns,
    pattern: Pattern,
    slip: Option<SlipCorrection>,
}

/// Where [`assemble`]'s entries go in the sparse matrix: the same for
/// every set of tangents (a contact's blocks are pushed whatever their
/// values), so that each solve sums its entries straight into the values
/// of one matrix of this shape, with no triplets sorted again.
struct Pattern {
    /// Every solve's matrix, its values zero.
    template: SparseColMat<usize, f64>,
    /// Each assembled entry's place among the values, in [`assemble`]'s order.
    slot: Vec<usize>,
    /// Each value's transposed partner (K_rc -> K_cr; the pattern is
    /// symmetric, a contact coupling its two particles both ways); a
    /// diagonal entry is its own.
    mirror: Vec<usize>,
}

impl Pattern {
    /// The pattern of `net`'s kept contacts, with the matrix of the elastic
    /// tangent at which every contact sticks and none unloads.
    fn new(
        net: &Network,
        kept: &[usize],
        u: &Unknowns,
    ) -> Result<(Self, SparseColMat<usize, f64>), String> {
        let sticking: Vec<Tangent> = kept
            .iter()
            .map(|&k| tangent(&net.contacts[k], false, false, net))
            .collect();
        // one assembly gives both the places and the sticking tangent's
        // values (summed below in the order every later fill sums them)
        let mut places = Vec::with_capacity(kept.len() * 144);
        let mut values = Vec::with_capacity(kept.len() * 144);
        assemble(net, kept, &sticking, u, &Matrix3::zeros(), |r, c, v| {
            places.push(Pair::new(r, c));
            values.push(v);
        });
        let (symbolic, _) = SymbolicSparseColMat::try_new_from_indices(u.count, u.count, &places)
            .map_err(|e| format!("assembly: {e:?}"))?;
        let (col_ptr, row_idx) = (symbolic.col_ptr(), symbolic.row_idx());
        let place = |r: usize, c: usize| {
            let start = col_ptr[c];
            row_idx[start..col_ptr[c + 1]]
                .binary_search(&r)
                .map(|k| start + k)
                .map_err(|_| format!("assembly: no entry ({r}, {c}) in the pattern"))
        };
        let slot = places
            .iter()
            .map(|p| place(p.row, p.col))
            .collect::<Result<Vec<_>, _>>()?;
        let mut mirror = Vec::with_capacity(row_idx.len());
        for c in 0..u.count {
            for &r in &row_idx[col_ptr[c]..col_ptr[c + 1]] {
                mirror.push(place(c, r)?);
            }
        }
        let entries = row_idx.len();
        let template = SparseColMat::new(symbolic, vec![0.0; entries]);
        let mut k = template.clone();
        let kv = k.val_mut();
        for (&at, v) in slot.iter().zip(values) {
            kv[at] += v;
        }
        let pattern = Self {
            template,
            slot,
            mirror,
        };
        Ok((pattern, k))
    }

    /// K of `tangents` summed into `k` (a matrix of this pattern), and b.
    fn fill(
        &self,
        k: &mut SparseColMat<usize, f64>,
        net: &Network,
        kept: &[usize],
        tangents: &[Tangent],
        u: &Unknowns,
        eps: &Matrix3<f64>,
    ) -> Vec<f64> {
        let values = k.val_mut();
        values.fill(0.0);
        let mut slots = self.slot.iter();
        assemble(net, kept, tangents, u, eps, |_, _, v| {
            values[*slots.next().expect("the pattern's entries")] += v
        })
    }
}

/// The LDL^T factor of the symmetric part of the elastic tangent with
/// every contact sticking and none unloading, pre-stress included:
/// -(K + K^T) / 2, eliminated in the order of [`elimination_order`].
/// Close enough to each column's tangent that a few Krylov iterations
/// finish its solve (on the sliding branch with [`SlipCorrection`]). The
/// springs alone (k_n n n and k_t P, no stored forces), factored before,
/// leave the rolling modes of the particles with few contacts, which only
/// the pre-stress resists, to the Krylov solve: three to four times the
/// iterations on the paper's state. The pre-stress can make the matrix
/// indefinite (a frictionless cubic lattice, whose planes slide under
/// their load), so the pivots may have either sign; on the paper's state
/// forcing them positive changed nothing.
///
/// The factor is computed and applied in single precision: it only
/// preconditions, while every residual the Krylov solve tests is of the
/// true tangent in double precision, so the answer meets the same
/// tolerance. On the paper's N = 4000 state (gamma/Delta0 = 0.4) every
/// column of both branches took the same Krylov iterations as with a
/// double-precision factor, the factor's time fell from 1.27 to 0.70 s
/// and the tensors moved by at most 6e-13 (elastic) and 2e-11 (sliding)
/// of their largest modulus (docs/linear-response.md, "Cost").
struct Preconditioner {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f32>,
}

impl Preconditioner {
    /// From the pattern, the sticking tangent K and the elimination order
    /// (new position -> unknown, [`elimination_order`]).
    fn new(
        pattern: &Pattern,
        k: &SparseColMat<usize, f64>,
        order: &[usize],
    ) -> Result<Self, String> {
        // K is d(net force)/dx: factor -(K + K^T)/2 (summed in double
        // precision, then rounded to single), a pivot within PIVOT_FLOOR
        // of zero set to SHIFT (both relative to the largest diagonal
        // entry, with its sign) so that a zero mode the pre-stress leaves
        // (a particle with two contacts rolling between them) does not
        // stop the factorization. Only the preconditioner changes, not the
        // answer.
        let kv = k.val();
        let mut largest = 0.0f64;
        let mut values = Vec::with_capacity(kv.len());
        for (idx, &m) in pattern.mirror.iter().enumerate() {
            let v = -0.5 * (kv[idx] + kv[m]);
            if m == idx {
                largest = largest.max(v);
            }
            values.push(v as f32);
        }
        let a = SparseColMatRef::new(pattern.template.symbolic(), &values);
        let mut inverse = vec![0; order.len()];
        for (new, &old) in order.iter().enumerate() {
            inverse[old] = new;
        }
        let symbolic = factorize_symbolic_cholesky(
            a.symbolic(),
            Side::Lower,
            SymmetricOrdering::Custom(PermRef::new_checked(order, &inverse, order.len())),
            Default::default(),
        )
        .map_err(|e| format!("ordering: {e:?}"))?;
        let mut values = vec![0.0f32; symbolic.len_val()];
        let regularization = LdltRegularization {
            dynamic_regularization_signs: None,
            dynamic_regularization_delta: (SHIFT * largest) as f32,
            dynamic_regularization_epsilon: (PIVOT_FLOOR * largest) as f32,
        };
        let mut scratch = MemBuffer::try_new(
            symbolic.factorize_numeric_ldlt_scratch::<f32>(Par::Seq, Default::default()),
        )
        .map_err(|e| format!("factorization: {e:?}"))?;
        symbolic
            .factorize_numeric_ldlt(
                &mut values,
                a,
                Side::Lower,
                regularization,
                Par::Seq,
                MemStack::new(&mut scratch),
                Default::default(),
            )
            .map_err(|e| format!("the sticking tangent cannot be factored ({e:?})"))?;
        Ok(Self { symbolic, values })
    }

    /// rhs <- (-(K + K^T)/2)^-1 rhs, every column at once (in single
    /// precision).
    fn solve_in_place(&self, mut rhs: MatMut<'_, f64>) {
        let mut single = Mat::<f32>::from_fn(rhs.nrows(), rhs.ncols(), |r, c| rhs[(r, c)] as f32);
        let mut scratch = MemBuffer::new(
            self.symbolic
                .solve_in_place_scratch::<f32>(rhs.ncols(), Par::Seq),
        );
        LdltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            single.as_mut(),
            Par::Seq,
            MemStack::new(&mut scratch),
        );
        for c in 0..rhs.ncols() {
            for r in 0..rhs.nrows() {
                rhs[(r, c)] = f64::from(single[(r, c)]);
            }
        }
    }

    /// z = K_0^-1 r, K_0 = (K + K^T)/2 with its floored pivots, for
    /// every r at once (one triangular solve with a right-hand side per
    /// vector).
    fn apply(&self, rs: &[&[f64]]) -> Vec<Vec<f64>> {
        let n = rs.first().map_or(0, |r| r.len());
        let mut z = Mat::<f64>::from_fn(n, rs.len(), |k, c| rs[c][k]);
        self.solve_in_place(z.as_mut());
        (0..rs.len())
            .map(|c| (0..n).map(|k| -z[(k, c)]).collect())
            .collect()
    }
}

/// The sliding rule's change to the tangent, folded into the
/// preconditioner's K_0 (the sticking tangent's symmetric part,
/// [`Preconditioner`]) by the Sherman-Morrison-Woodbury identity. A sliding
/// contact keeps its sticking increment across its slip direction t and
/// replaces the part along t by mu dF_n: the change is t s on the force
/// (and a n x t s on each torque), s = -(t.dF_t(sticking) + mu k_n n.dl),
/// one rank-one term g h^T per contact (t.dF_t is that of the bare spring:
/// the stored force's terms have no part along t). With G and H the terms
/// of a column's sliding set S and Y = K_0^-1 G (every contact that may
/// slide, computed once),
///   (K_0 + G H^T)^-1 r = z - Y (I + H^T Y)^-1 H^T z,  z = K_0^-1 r,
/// so the sliding branch's solves see the tangent with their sliding
/// contacts freed, not the sticking one (with the springs' factor of
/// before 2026-12-21, that took them six times the Krylov iterations).
struct SlipCorrection {
    /// Term of each kept contact (by position in `kept`), if it may slide.
    term: Vec<Option<usize>>,
    /// Each term's h: unknown index and coefficient.
    h: Vec<Vec<(usize, f64)>>,
    /// Y = K_0^-1 G, a column per term (n x terms doubles: 61 MB at
    /// N = 4000 with 317 terms).
    y: Mat<f64>,
}

/// A sliding set's small system I + H^T Y, factored, and its terms.
struct SlipFactor {
    terms: Vec<usize>,
    lu: nalgebra::LU<f64, nalgebra::Dyn, nalgebra::Dyn>,
}

impl SlipCorrection {
    fn new(problem: &Problem, pre: &Preconditioner) -> Self {
        let Problem { net, kept, u, .. } = *problem;
        let mut term = vec![None; kept.len()];
        let (mut g, mut h) = (Vec::new(), Vec::new());
        // G's few entries per term, then Y in one dense solve in place
        for (pos, &k) in kept.iter().enumerate() {
            let c = &net.contacts[k];
            if !c.may_slide() {
                continue;
            }
            let n = c.branch / c.branch.norm();
            let t = c.tangential / c.tangential.norm();
            let (t_l, t_i, t_j) = sticking(&bare(c), false, net.rescale);
            // s = h_l.dl + h_i.theta_i + h_j.theta_j, dl = u_j - u_i
            let h_l = -(t_l.transpose() * t + n * (net.friction * c.k_n));
            let h_i = -(t_i.transpose() * t);
            let h_j = -(t_j.transpose() * t);
            let nt = n.cross(&t);
            let mut gc = Vec::with_capacity(12);
            let mut hc = Vec::with_capacity(12);
            let (i, j) = (c.i as usize, c.j as usize);
            for (offset, gv, hv) in [
                (u.translation[i], t, -h_l),
                (u.rotation[i], nt * c.arm_i, h_i),
                (u.translation[j], -t, h_l),
                (u.rotation[j], nt * c.arm_j, h_j),
            ] {
                if let Some(o) = offset {
                    for a in 0..3 {
                        gc.push((o + a, gv[a]));
                        hc.push((o + a, hv[a]));
                    }
                }
            }
            term[pos] = Some(g.len());
            g.push(gc);
            h.push(hc);
        }
        // Y = K_0^-1 G = (-K_0)^-1 (-G), the factor being of -K_0
        let mut y = Mat::<f64>::zeros(u.count, g.len());
        for (col, entries) in g.iter().enumerate() {
            for &(r, v) in entries {
                y[(r, col)] = -v;
            }
        }
        pre.solve_in_place(y.as_mut());
        Self { term, h, y }
    }

    /// The factored small system of the contacts `sets` lets slide; None
    /// where none slides or it is singular (the solve then goes on with
    /// K_0 alone: only the preconditioner changes, not the answer).
    fn factor(&self, sets: &[(bool, bool)]) -> Option<SlipFactor> {
        let terms: Vec<usize> = sets
            .iter()
            .zip(&self.term)
            .filter_map(|(s, t)| if s.1 { *t } else { None })
            .collect();
        if terms.is_empty() {
            return None;
        }
        let m = terms.len();
        let small = nalgebra::DMatrix::from_fn(m, m, |a, b| {
            let hy: f64 = self.h[terms[a]]
                .iter()
                .map(|&(r, v)| v * self.y[(r, terms[b])])
                .sum();
            if a == b { 1.0 + hy } else { hy }
        });
        let lu = small.lu();
        lu.is_invertible().then_some(SlipFactor { terms, lu })
    }

    /// z <- z - Y (I + H^T Y)^-1 H^T z over each factor's terms, for every
    /// (factor, z) at once: one product Z -= Y C, C holding each column's
    /// coefficients at its terms and zeros elsewhere, so that Y (61 MB at
    /// N = 4000) is read once for all columns, by a blocked matrix product.
    /// One column at a time, term by term, this took 13% of the sliding
    /// branch's time on the paper's state (perf), the product 6%.
    fn correct(&self, columns: &mut [(&SlipFactor, &mut [f64])]) {
        let mut c = Mat::<f64>::zeros(self.y.ncols(), columns.len());
        for (col, (f, z)) in columns.iter().enumerate() {
            let w = nalgebra::DVector::from_iterator(
                f.terms.len(),
                f.terms
                    .iter()
                    .map(|&t| self.h[t].iter().map(|&(r, v)| v * z[r]).sum::<f64>()),
            );
            if let Some(coef) = f.lu.solve(&w) {
                for (&t, &v) in f.terms.iter().zip(coef.iter()) {
                    c[(t, col)] = v;
                }
            }
        }
        let mut zs = Mat::<f64>::from_fn(self.y.nrows(), columns.len(), |r, col| columns[col].1[r]);
        faer::linalg::matmul::matmul(zs.as_mut(), Accum::Add, &self.y, &c, -1.0, Par::Seq);
        for (col, (_, z)) in columns.iter_mut().enumerate() {
            for (r, v) in z.iter_mut().enumerate() {
                *v = zs[(r, col)];
            }
        }
    }
}

/// Run the columns' solves until every one is done, each application of
/// the preconditioner shared by the solves waiting for one. Which solves
/// share an application depends only on the solves themselves, so the
/// bits do too.
fn solve_in_lockstep(problem: &Problem, solves: &mut [ColumnSolve], pre: &Preconditioner) {
    loop {
        let waiting: Vec<usize> = (0..solves.len())
            .filter(|&c| solves[c].pending().is_some())
            .collect();
        if waiting.is_empty() {
            return;
        }
        let rs: Vec<&[f64]> = waiting
            .iter()
            .map(|&c| solves[c].pending().expect("waiting"))
            .collect();
        let mut zs = pre.apply(&rs);
        if let Some(slip) = &problem.slip {
            let mut corrected: Vec<(&SlipFactor, &mut [f64])> = waiting
                .iter()
                .zip(zs.iter_mut())
                .filter_map(|(&c, z)| solves[c].slip.as_ref().map(|f| (f, z.as_mut_slice())))
                .collect();
            slip.correct(&mut corrected);
        }
        for (c, z) in waiting.into_iter().zip(zs) {
            solves[c].resume(problem, z);
        }
    }
}

/// One column solved: the unknowns, the final sets and tangents, and how.
struct Solved {
    x: Vec<f64>,
    sets: Vec<(bool, bool)>,
    tangents: Vec<Tangent>,
    residual: f64,
    iterations: u32,
    krylov_iterations: usize,
    settled: bool,
    undecided: usize,
}

/// One strain column's solve as a state that waits wherever its Krylov
/// solve needs the preconditioner. It starts from the sets the affine
/// motion implies, then takes those of each solution, found with loose
/// solves (SET_TOLERANCE) and finished with a tight one.
struct ColumnSolve {
    eps: Matrix3<f64>,
    branch: Branch,
    sets: Vec<(bool, bool)>,
    /// The sets of every solve so far (the current one last).
    history: Vec<Vec<(bool, bool)>>,
    held: Vec<bool>,
    iterations: u32,
    krylov_iterations: usize,
    settled: bool,
    undecided: usize,
    /// Whether the solve under way is the tight, last one.
    last: bool,
    tangents: Vec<Tangent>,
    k: SparseColMat<usize, f64>,
    b: Vec<f64>,
    /// The sliding set's correction to the preconditioner (sliding branch).
    slip: Option<SlipFactor>,
    gmres: Gmres,
    /// Set once the column is done.
    outcome: Option<Result<Solved, String>>,
}

impl ColumnSolve {
    fn new(problem: &Problem, eps: Matrix3<f64>, branch: Branch) -> Self {
        let Problem { net, kept, u, .. } = *problem;
        let x = vec![0.0; u.count];
        let sets = contact_sets(net, kept, &x, u, &eps, branch);
        let mut s = Self {
            eps,
            branch,
            history: vec![sets.clone()],
            sets,
            held: vec![false; kept.len()],
            iterations: 0,
            krylov_iterations: 0,
            settled: false,
            undecided: 0,
            last: false,
            tangents: Vec::new(),
            k: problem.pattern.template.clone(),
            b: Vec::new(),
            slip: None,
            gmres: Gmres::done(x),
            outcome: None,
        };
        s.begin_solve(problem);
        s.advance(problem);
        s
    }

    /// The vector waiting for the preconditioner, if any.
    fn pending(&self) -> Option<&[f64]> {
        if self.outcome.is_some() {
            None
        } else {
            self.gmres.pending()
        }
    }

    /// Go on with the preconditioned vector `z` (with the sliding set's
    /// correction, [`solve_in_lockstep`]), until the next wait or the end.
    fn resume(&mut self, problem: &Problem, z: Vec<f64>) {
        self.gmres.resume(&self.k, z);
        self.advance(problem);
    }

    /// Finish every Krylov solve that needs no more applications (one
    /// whose start is already within tolerance needs none).
    fn advance(&mut self, problem: &Problem) {
        while self.outcome.is_none() && self.gmres.pending().is_none() {
            self.finish_solve(problem);
        }
    }

    /// A solve with the current sets: their tangents, K and b, and a Krylov
    /// solve of K x = -b from the last solution.
    fn begin_solve(&mut self, problem: &Problem) {
        let Problem { net, kept, u, .. } = *problem;
        self.iterations += 1;
        self.last = self.settled || self.iterations >= MAX_SET_ITERATIONS;
        // settled: the sets are the last solve's, and so are its tangents,
        // K, b and sliding factor; only the tolerance tightens
        if !self.settled {
            self.tangents = kept
                .iter()
                .zip(&self.sets)
                .map(|(&k, s)| tangent(&net.contacts[k], s.0, s.1, net))
                .collect();
            self.b = problem
                .pattern
                .fill(&mut self.k, net, kept, &self.tangents, u, &self.eps);
            self.slip = match (&problem.slip, self.branch) {
                (Some(slip), Branch::Sliding) => slip.factor(&self.sets),
                _ => None,
            };
        }
        let minus_b: Vec<f64> = self.b.iter().map(|v| -v).collect();
        let tolerance = if self.last { TOLERANCE } else { SET_TOLERANCE };
        let x0 = std::mem::take(&mut self.gmres.x);
        self.gmres = Gmres::new(&self.k, minus_b, x0, tolerance);
    }

    /// The Krylov solve is done: check it, then finish the column or find
    /// the sets of its solution and begin the next solve.
    fn finish_solve(&mut self, problem: &Problem) {
        let Problem { net, kept, u, .. } = *problem;
        self.krylov_iterations += self.gmres.used;
        let x = &self.gmres.x;
        if x.iter().any(|v| !v.is_finite()) {
            self.outcome = Some(Err("the solution is not finite (a zero mode?)".into()));
            return;
        }
        let kx = multiply(&self.k, x);
        let scale = norm(&self.b);
        let residual = norm(
            &kx.iter()
                .zip(&self.b)
                .map(|(a, c)| a + c)
                .collect::<Vec<_>>(),
        ) / scale.max(f64::MIN_POSITIVE);
        let tolerance = if self.last { TOLERANCE } else { SET_TOLERANCE };
        if residual > 1e3 * tolerance {
            self.outcome = Some(Err(format!(
                "relative residual {residual:.2e} after {} Krylov iterations",
                self.krylov_iterations
            )));
            return;
        }
        if self.last {
            self.outcome = Some(Ok(Solved {
                x: std::mem::take(&mut self.gmres.x),
                sets: std::mem::take(&mut self.sets),
                tangents: std::mem::take(&mut self.tangents),
                residual,
                iterations: self.iterations,
                krylov_iterations: self.krylov_iterations,
                settled: self.settled,
                undecided: self.undecided,
            }));
            return;
        }
        let mut next = contact_sets(net, kept, x, u, &self.eps, self.branch);
        hold_cycle(&self.history, &next, &mut self.held);
        for (n, &h) in next.iter_mut().zip(&self.held) {
            if h {
                *n = (false, false);
            }
        }
        self.undecided = self.held.iter().filter(|&&h| h).count();
        self.settled = next == self.sets;
        self.history.push(next.clone());
        self.sets = next;
        self.begin_solve(problem);
    }
}

/// A cycle of the set iteration: the solution's sets `next` are those of
/// an earlier solve in `history` (not the last one's: that is settling).
/// The contacts that change around the cycle are `held` sticking (not
/// sliding, not rescaled) from then on. Before 2026-12-21 only cycles of
/// two were caught; at gamma/Delta0 = 0.6 of the paper's scene two sliding
/// columns cycled longer and stopped at the cap of solves.
fn hold_cycle(history: &[Vec<(bool, bool)>], next: &[(bool, bool)], held: &mut [bool]) {
    let earlier = &history[..history.len().saturating_sub(1)];
    if let Some(start) = earlier.iter().rposition(|h| h == next) {
        for (c, h) in held.iter_mut().enumerate() {
            *h |= history[start..].iter().any(|s| s[c] != next[c]);
        }
    }
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|a| a * a).sum::<f64>().sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn multiply(k: &SparseColMat<usize, f64>, x: &[f64]) -> Vec<f64> {
    let m = Mat::<f64>::from_fn(x.len(), 1, |r, _| x[r]);
    let y = k * &m;
    (0..x.len()).map(|r| y[(r, 0)]).collect()
}

/// Restarted GMRES for K x = rhs, right-preconditioned (Saad, Iterative
/// Methods for Sparse Linear Systems, 9.3.2), modified Gram-Schmidt and
/// Givens rotations; sequential, so the same bits every time. Written as
/// a state that stops wherever it needs the preconditioner
/// ([`Gmres::pending`], [`Gmres::resume`]), so that several solves can
/// share an application.
struct Gmres {
    rhs: Vec<f64>,
    /// |r| to stop at.
    target: f64,
    x: Vec<f64>,
    /// Iterations so far.
    used: usize,
    /// The cycle's Arnoldi basis: the last vector waits for the
    /// preconditioner while the solve is not done.
    v: Vec<Vec<f64>>,
    /// The preconditioned basis vectors.
    z: Vec<Vec<f64>>,
    /// Hessenberg matrix, Givens rotations and the rotated residual.
    h: Vec<Vec<f64>>,
    cs: Vec<f64>,
    sn: Vec<f64>,
    g: Vec<f64>,
    done: bool,
}

impl Gmres {
    /// A finished solve at `x` (a placeholder before the first).
    fn done(x: Vec<f64>) -> Self {
        Self {
            rhs: Vec::new(),
            target: 0.0,
            x,
            used: 0,
            v: Vec::new(),
            z: Vec::new(),
            h: Vec::new(),
            cs: Vec::new(),
            sn: Vec::new(),
            g: Vec::new(),
            done: true,
        }
    }

    fn new(k: &SparseColMat<usize, f64>, rhs: Vec<f64>, x0: Vec<f64>, tolerance: f64) -> Self {
        let mut s = Self {
            target: tolerance * norm(&rhs),
            rhs,
            done: false,
            ..Self::done(x0)
        };
        s.restart(k);
        s
    }

    /// A new cycle from the current x, unless its residual is small enough
    /// or the iterations are spent.
    fn restart(&mut self, k: &SparseColMat<usize, f64>) {
        if self.used >= MAX_KRYLOV_ITERATIONS {
            self.done = true;
            return;
        }
        let kx = multiply(k, &self.x);
        let r: Vec<f64> = self.rhs.iter().zip(&kx).map(|(a, b)| a - b).collect();
        let beta = norm(&r);
        if beta <= self.target {
            self.done = true;
            return;
        }
        self.v = vec![r.iter().map(|a| a / beta).collect()];
        self.z.clear();
        self.h = vec![vec![0.0; RESTART]; RESTART + 1];
        (self.cs, self.sn) = (vec![0.0; RESTART], vec![0.0; RESTART]);
        self.g = vec![0.0; RESTART + 1];
        self.g[0] = beta;
    }

    fn pending(&self) -> Option<&[f64]> {
        if self.done {
            None
        } else {
            self.v.last().map(Vec::as_slice)
        }
    }

    /// One Arnoldi step with z, the preconditioned last basis vector;
    /// at the cycle's end, x moves by the least-squares combination.
    fn resume(&mut self, k: &SparseColMat<usize, f64>, z: Vec<f64>) {
        let j = self.z.len();
        let mut w = multiply(k, &z);
        self.z.push(z);
        let h = &mut self.h;
        for (i, vi) in self.v.iter().enumerate() {
            h[i][j] = dot(&w, vi);
            for (a, b) in w.iter_mut().zip(vi) {
                *a -= h[i][j] * b;
            }
        }
        h[j + 1][j] = norm(&w);
        let (cs, sn, g) = (&mut self.cs, &mut self.sn, &mut self.g);
        for i in 0..j {
            let t = cs[i] * h[i][j] + sn[i] * h[i + 1][j];
            h[i + 1][j] = -sn[i] * h[i][j] + cs[i] * h[i + 1][j];
            h[i][j] = t;
        }
        let d = h[j][j].hypot(h[j + 1][j]);
        (cs[j], sn[j]) = if d > 0.0 {
            (h[j][j] / d, h[j + 1][j] / d)
        } else {
            (1.0, 0.0)
        };
        h[j][j] = d;
        h[j + 1][j] = 0.0;
        g[j + 1] = -sn[j] * g[j];
        g[j] *= cs[j];
        self.used += 1;
        let next_norm = norm(&w);
        let cycle_over = g[j + 1].abs() <= self.target
            || next_norm == 0.0
            || self.used >= MAX_KRYLOV_ITERATIONS
            || j + 1 == RESTART;
        if !cycle_over {
            self.v.push(w.iter().map(|a| a / next_norm).collect());
            return;
        }
        // back substitution for the least-squares coefficients
        let steps = j + 1;
        let mut y = vec![0.0; steps];
        for i in (0..steps).rev() {
            let s: f64 = (i + 1..steps).map(|l| h[i][l] * y[l]).sum();
            y[i] = (g[i] - s) / h[i][i];
        }
        for (yi, zi) in y.iter().zip(&self.z) {
            for (a, b) in self.x.iter_mut().zip(zi) {
                *a += yi * b;
            }
        }
        self.restart(k);
    }
}

/// Each kept contact's (unloading, sliding) for the motion `x`: unloading
/// where the overlap falls (-n.dl < 0; only with the rescale variant), and
/// on the sliding branch, sliding where a contact at the limit is loaded
/// past it (t.dF_t of the sticking increment > mu dF_n).
fn contact_sets(
    net: &Network,
    kept: &[usize],
    x: &[f64],
    u: &Unknowns,
    eps: &Matrix3<f64>,
    branch: Branch,
) -> Vec<(bool, bool)> {
    kept.iter()
        .map(|&k| {
            let c = &net.contacts[k];
            let (dl, th_i, th_j) = contact_motion(c, x, u, eps);
            let n = c.branch / c.branch.norm();
            let d_delta = -n.dot(&dl);
            let unloading = net.rescale && d_delta < 0.0;
            let sliding = branch == Branch::Sliding && net.frictional() && c.may_slide() && {
                let (t_l, t_i, t_j) = sticking(c, unloading, net.rescale);
                let dft = t_l * dl + t_i * th_i + t_j * th_j;
                let t = c.tangential / c.tangential.norm();
                t.dot(&dft) > net.friction * c.k_n * d_delta
            };
            (unloading, sliding)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cell::Cell;
    use crate::contact::{
        ContactHistory, ContactLaw, HertzMindlin, PairKinematics, TangentialVariant, hertz,
    };
    use crate::material::{Material, effective_shear, effective_young};
    use crate::particles::Particles;
    use crate::system::{EngineParams, System};

    const R: f64 = 1e-4;

    fn law(variant: TangentialVariant, friction: f64) -> HertzMindlin {
        let g = Material::GLASS;
        HertzMindlin {
            e_star: effective_young(&g, &g),
            g_star: effective_shear(&g, &g),
            friction,
            damping: None,
            variant,
        }
    }

    /// Two glass spheres of radius R touching along a tilted branch, with
    /// a stored tangential force `ft_share` of the Coulomb limit.
    fn pair(hm: &HertzMindlin, ft_share: f64) -> NetworkContact {
        let delta = 1e-7;
        let dir = Vector3::new(0.6, 0.48, 0.64).normalize();
        let r_star = R / 2.0;
        let hz = hertz(hm.e_star, r_star, delta);
        let t = dir.cross(&Vector3::new(0.0, 0.0, 1.0)).normalize();
        NetworkContact {
            i: 0,
            j: 1,
            branch: dir * (2.0 * R - delta),
            delta,
            arm_i: R - delta / 2.0,
            arm_j: R - delta / 2.0,
            k_n: hm.normal_stiffness(r_star, delta),
            k_t: hm.tangential_stiffness(r_star, delta),
            normal_force: hz.force,
            tangential: t * (ft_share * hm.friction * hz.force),
            at_limit: ft_share >= 1.0,
            slid_on_path: false,
        }
    }

    /// The force on i and the torques on i and j after the pair moves by
    /// (u_i, theta_i, u_j, theta_j) in one step of the engine's law.
    fn law_after(
        hm: &HertzMindlin,
        c: &NetworkContact,
        motion: &[Vector3<f64>; 4],
    ) -> [Vector3<f64>; 3] {
        let [ui, thi, uj, thj] = *motion;
        let l = c.branch + uj - ui;
        let n = l / l.norm();
        let delta = 2.0 * R - l.norm();
        let k = PairKinematics {
            normal: n,
            delta,
            r_star: R / 2.0,
            inv_m_star: 0.0,
            arm_i: R - delta / 2.0,
            arm_j: R - delta / 2.0,
            dv: uj - ui,
            wi: thi,
            wj: thj,
        };
        let h = ContactHistory {
            tangential: c.tangential,
            delta: c.delta,
        };
        let f = hm.contact(&k, &h, 1.0);
        let lever = n.cross(&f.tangential);
        [
            f.tangential - n * f.normal,
            lever * k.arm_i,
            lever * k.arm_j,
        ]
    }

    /// The same from the linearisation.
    fn linear(
        hm: &HertzMindlin,
        c: &NetworkContact,
        motion: &[Vector3<f64>; 4],
        sliding: bool,
    ) -> [Vector3<f64>; 3] {
        let net = Network {
            particles: 2,
            volume: 1.0,
            friction: hm.friction,
            rescale: hm.variant == TangentialVariant::Rescale,
            contacts: vec![*c],
            positions: vec![Vector3::zeros(), c.branch],
        };
        let [ui, thi, uj, thj] = *motion;
        let dl = uj - ui;
        let unloading = c.branch.dot(&dl) > 0.0;
        let t = tangent(c, unloading, sliding, &net);
        [
            t.f_l * dl + t.t_i * thi + t.t_j * thj,
            t.ti_l * dl + t.ti_i * thi + t.ti_j * thj,
            t.tj_l * dl + t.tj_i * thi + t.tj_j * thj,
        ]
    }

    /// The increments of one contact against the engine's own law moved by
    /// a small step (forward differences at h and h/2, extrapolated), for
    /// approach and separation, a stored tangential force, both variants,
    /// and at the Coulomb limit loaded further. Before that, the analytic
    /// stiffnesses: Hertz k_n = 2 E* a along n and Mindlin k_t = 8 G* a
    /// across it, for a contact without stored force.
    #[test]
    fn two_spheres_follow_the_engines_law_to_first_order() {
        let hm = law(TangentialVariant::Rescale, 0.5);
        let bare = pair(&hm, 0.0);
        let a = (R / 2.0 * bare.delta).sqrt();
        let n = bare.branch.normalize();
        let h = 1e-11;
        let approach = linear(
            &hm,
            &bare,
            &[Vector3::zeros(), Vector3::zeros(), -n * h, Vector3::zeros()],
            false,
        );
        // -F n grows by k_n h along -n
        let k_n = -approach[0].dot(&n) / h;
        assert!(
            (k_n / (2.0 * hm.e_star * a) - 1.0).abs() < 1e-12,
            "k_n {k_n}"
        );
        let across = n.cross(&Vector3::new(0.0, 0.0, 1.0)).normalize();
        let slid = linear(
            &hm,
            &bare,
            &[
                Vector3::zeros(),
                Vector3::zeros(),
                across * h,
                Vector3::zeros(),
            ],
            false,
        );
        // the tangential force on i follows j, less the normal force turning
        let k_t = slid[0].dot(&across) / h + bare.normal_force / bare.branch.norm();
        assert!(
            (k_t / (8.0 * hm.g_star * a) - 1.0).abs() < 1e-12,
            "k_t {k_t}"
        );

        let motions = [
            // j approaches and rolls, i turns about an oblique axis
            [
                Vector3::new(0.2, -0.1, 0.3),
                Vector3::new(1e4, -2e4, 0.5e4),
                Vector3::new(-0.5, 0.4, -0.2),
                Vector3::new(-0.3e4, 0.1e4, 2e4),
            ],
            // the pair separates along n, with a twist about it
            [
                -n * 0.6,
                n * 1e4,
                Vector3::new(0.1, 0.2, -0.1) + n * 0.4,
                n * 3e4 + Vector3::new(0.0, 1e4, 0.0),
            ],
        ];
        for variant in [TangentialVariant::Rescale, TangentialVariant::Plain] {
            let hm = law(variant, 0.5);
            for share in [0.0, 0.6] {
                let c = pair(&hm, share);
                for m in &motions {
                    let what = format!("{variant:?}, F_t {share} of the limit");
                    agrees_with_the_law(&hm, &c, &m.map(|v| v * h), false, &what);
                }
            }
            // at the limit, slipping further along F_t while approaching
            let c = pair(&hm, 1.0);
            let t = c.tangential.normalize();
            let further = [
                Vector3::zeros(),
                n * (2e3 * h),
                (t - n * 0.3) * h,
                Vector3::zeros(),
            ];
            agrees_with_the_law(&hm, &c, &further, true, &format!("{variant:?}, sliding"));
        }
    }

    /// The increments `linear` gives for `motion` against the law's, by
    /// forward differences at the motion and half of it, extrapolated
    /// (Richardson), within 1e-6 of the force increment.
    fn agrees_with_the_law(
        hm: &HertzMindlin,
        c: &NetworkContact,
        motion: &[Vector3<f64>; 4],
        sliding: bool,
        what: &str,
    ) {
        let lin = linear(hm, c, motion, sliding);
        let before = law_after(hm, c, &[Vector3::zeros(); 4]);
        let difference = |s: f64| {
            let after = law_after(hm, c, &motion.map(|v| v * s));
            [0, 1, 2].map(|k| (after[k] - before[k]) / s)
        };
        let (d1, d2) = (difference(1.0), difference(0.5));
        for k in 0..3 {
            let fd = d2[k] * 2.0 - d1[k];
            let scale = lin[0].norm().max(lin[k].norm());
            assert!(
                (fd - lin[k]).norm() <= 1e-6 * scale,
                "{what}, row {k}: {fd:?} against {:?}",
                lin[k]
            );
        }
    }

    /// A simple cubic lattice of spheres under isotropic compression (every
    /// particle a centre of symmetry, so the response is affine), against
    /// its analytic tensor with the pre-stress terms: A1111 = k_n / L,
    /// A2211 = A1122 = F / L^2, A1212 = k_t / (2 L) - F / L^2, for spacing L
    /// and contact force F (with friction; A1212 = -F / L^2 without).
    #[test]
    fn a_cubic_lattice_has_its_analytic_tensor() {
        let (m, delta) = (4usize, 2e-7);
        let spacing = 2.0 * R - delta;
        let side = spacing * m as f64;
        let mut positions = Vec::new();
        for a in 0..m {
            for b in 0..m {
                for c in 0..m {
                    positions.push(Vector3::new(a as f64, b as f64, c as f64) / m as f64);
                }
            }
        }
        let g = Material::GLASS;
        for friction in [0.0, 0.5] {
            let particles =
                Particles::new(positions.clone(), vec![R; positions.len()], &g).unwrap();
            let sys = System::new(
                Cell::cubic(side).unwrap(),
                particles,
                g,
                friction,
                EngineParams::default(),
            )
            .unwrap();
            let net = sys.network();
            assert_eq!(net.contacts.len(), 3 * m * m * m);
            let hm = law(TangentialVariant::Rescale, friction);
            let r_star = R / 2.0;
            let (k_n, f) = (
                hm.normal_stiffness(r_star, delta),
                hertz(hm.e_star, r_star, delta).force,
            );
            let k_t = if friction > 0.0 {
                hm.tangential_stiffness(r_star, delta)
            } else {
                0.0
            };
            let l = spacing;
            let signs = [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
            let r = linear_response(&net, Branch::Elastic, signs).unwrap();
            let close = |got: f64, want: f64, what: &str| {
                assert!(
                    (got - want).abs() <= 1e-9 * (k_n / l),
                    "mu {friction} {what}: {got:e} against {want:e}"
                );
            };
            close(r.modulus(0, 0, 0, 0), k_n / l, "A1111");
            close(r.modulus(2, 2, 2, 2), k_n / l, "A3333");
            close(r.modulus(1, 1, 0, 0), f / (l * l), "A2211");
            close(r.modulus(0, 0, 1, 1), f / (l * l), "A1122");
            close(
                r.modulus(0, 1, 0, 1),
                k_t / (2.0 * l) - f / (l * l),
                "A1212",
            );
            close(
                r.modulus(1, 2, 1, 2),
                k_t / (2.0 * l) - f / (l * l),
                "A2323",
            );
            close(r.modulus(0, 1, 0, 0), 0.0, "A1211");
            assert_eq!(r.rattlers, 0);
            assert!(r.residual < 1e-10, "{:?}", r.columns);
        }
    }

    /// The sliding branch's preconditioner is the exact inverse of the
    /// sticking tangent's symmetric part with the sliding set's terms:
    /// (K_0 + sum_S dK) z = r, with dK each sliding contact's tangent less
    /// its sticking one as the solve assembles them, on a jittered
    /// frictional lattice with every contact at the limit and every other
    /// one sliding.
    #[test]
    fn the_sliding_correction_inverts_the_sticking_tangent_with_its_sliding_contacts() {
        let (m, delta) = (3usize, 2e-7);
        let spacing = 2.0 * R - delta;
        let side = spacing * m as f64;
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut positions = Vec::new();
        for a in 0..m {
            for b in 0..m {
                for c in 0..m {
                    let jitter = Vector3::new(rng.uniform(), rng.uniform(), rng.uniform());
                    let p = Vector3::new(a as f64, b as f64, c as f64) / m as f64;
                    positions.push(p + (jitter * 2.0 - Vector3::repeat(1.0)) * 1e-4);
                }
            }
        }
        let g = Material::GLASS;
        let particles = Particles::new(positions.clone(), vec![R; positions.len()], &g).unwrap();
        let sys = System::new(
            Cell::cubic(side).unwrap(),
            particles,
            g,
            0.5,
            EngineParams::default(),
        )
        .unwrap();
        let mut net = sys.network();
        assert_eq!(net.contacts.len(), 3 * m * m * m);
        for (k, c) in net.contacts.iter_mut().enumerate() {
            let n = c.branch.normalize();
            let t = n.cross(&Vector3::new(0.3, -0.5, 0.8)).normalize();
            c.tangential = t * (net.friction * c.normal_force);
            c.at_limit = k % 3 != 0;
        }
        let keep = load_bearing(&net, contacts_needed(true));
        let kept: Vec<usize> = (0..net.contacts.len()).collect();
        assert!(keep.iter().all(|&k| k));
        let u = Unknowns::new(&keep, true);
        let (pattern, sticking) = Pattern::new(&net, &kept, &u).unwrap();
        let order = elimination_order(&net, &kept, &keep, &u);
        let pre = Preconditioner::new(&pattern, &sticking, &order).unwrap();
        let problem = Problem {
            net: &net,
            kept: &kept,
            u: &u,
            pattern,
            slip: None,
        };
        let slip = SlipCorrection::new(&problem, &pre);
        let sets: Vec<(bool, bool)> = (0..kept.len())
            .map(|k| (false, net.contacts[k].may_slide() && k % 2 == 0))
            .collect();
        let sliding = sets.iter().filter(|s| s.1).count();
        assert!(sliding > 20, "{sliding}");
        let factor = slip.factor(&sets).expect("a regular small system");
        let dense = |tangents: &[Tangent]| {
            let mut k = nalgebra::DMatrix::<f64>::zeros(u.count, u.count);
            assemble(&net, &kept, tangents, &u, &Matrix3::zeros(), |r, c, v| {
                k[(r, c)] += v
            });
            k
        };
        let of = |f: &dyn Fn(&NetworkContact, bool) -> Tangent| -> Vec<Tangent> {
            kept.iter()
                .zip(&sets)
                .map(|(&k, s)| f(&net.contacts[k], s.1))
                .collect()
        };
        let sticking = dense(&of(&|c, _| tangent(c, false, false, &net)));
        let change = dense(&of(&|c, s| tangent(c, false, s, &net))) - &sticking;
        // the preconditioner factors -K_0, K_0 = (K + K^T)/2
        let k0 = (&sticking + sticking.transpose()) * 0.5;
        assert!(
            (&k0 - &sticking).norm() > 1e-6 * sticking.norm(),
            "the stored forces' turning should make K unsymmetric here"
        );
        let target = &k0 + change;
        // against dense LU solves in double precision: the factor is single
        // precision (a preconditioner), so the corrected solve can be only
        // as exact as the factor's own solve of K_0 (a few 1e-7 here), and
        // the sliding set's solves must be that close, not K_0's (order 1)
        let r: Vec<f64> = (0..u.count).map(|_| rng.uniform() - 0.5).collect();
        let rv = nalgebra::DVector::from_column_slice(&r);
        let error = |z: &[f64], exact: &nalgebra::DVector<f64>| {
            (nalgebra::DVector::from_column_slice(z) - exact).norm() / exact.norm()
        };
        let exact_k0 = k0.lu().solve(&rv).expect("K_0 regular");
        let exact = target.lu().solve(&rv).expect("the sliding tangent regular");
        let mut z = pre.apply(&[&r]).remove(0);
        let of_factor = error(&z, &exact_k0);
        let uncorrected = error(&z, &exact);
        slip.correct(&mut [(&factor, z.as_mut_slice())]);
        let corrected = error(&z, &exact);
        assert!(of_factor < 1e-5, "the factor's own error {of_factor:e}");
        assert!(
            corrected < 100.0 * of_factor,
            "corrected {corrected:e}, the factor's own {of_factor:e}"
        );
        // and the correction mattered: K_0 alone is far from it
        assert!(uncorrected > 1e-2, "sticking alone: {uncorrected:e}");
    }

    /// The set iteration's cycles: back to the sets of two solves ago
    /// holds what flips between the two; back to three solves ago holds
    /// what changes around all three; the last solve's sets again (settling)
    /// hold nothing.
    #[test]
    fn a_cycle_of_sets_holds_the_contacts_that_change_around_it() {
        let (f, s, u) = ((false, false), (false, true), (true, false));
        let a = vec![f, f, f, f];
        let b = vec![s, f, f, f];
        let c = vec![s, u, f, f];
        let held = |history: &[Vec<(bool, bool)>], next: &[(bool, bool)]| {
            let mut h = vec![false; 4];
            hold_cycle(history, next, &mut h);
            h
        };
        let history = vec![a.clone(), b.clone(), c.clone()];
        assert_eq!(held(&history, &c), vec![false; 4]);
        assert_eq!(held(&history, &b), vec![false, true, false, false]);
        assert_eq!(held(&history, &a), vec![true, true, false, false]);
        let other = vec![f, f, u, f];
        assert_eq!(held(&history, &other), vec![false; 4]);
    }

    /// Spheres that touch no one carry no load: a clear error, not a NaN.
    #[test]
    fn a_loose_packing_is_refused_by_name() {
        let g = Material::GLASS;
        let particles = Particles::new(
            vec![Vector3::new(0.1, 0.1, 0.1), Vector3::new(0.6, 0.6, 0.6)],
            vec![R; 2],
            &g,
        )
        .unwrap();
        let sys = System::new(
            Cell::cubic(1e-2).unwrap(),
            particles,
            g,
            0.5,
            EngineParams::default(),
        )
        .unwrap();
        let err = linear_response(&sys.network(), Branch::Elastic, [1.0; 6]).unwrap_err();
        assert!(
            matches!(
                err,
                LinearError::NoNetwork {
                    particles: 2,
                    needed: 2
                }
            ),
            "{err}"
        );
        assert!(
            err.to_string().contains("no load-bearing particles"),
            "{err}"
        );
    }
}
