//! `shearband explain PIPELINE.toml A1111@0.4`: the provenance of one
//! modulus at one state: the probes whose plateau gave it (direction, sign,
//! amplitude, hash, relaxation figures), their reference, the snapshot, the
//! shear stretches and the preparation, with parameters and the MCAP logs.

use super::{Runner, StateRef, Task, TaskKind};
use crate::physics::linear_response::component_index;
use crate::stages::assemble::{PlateauChoice, StateTensor};
use crate::stages::evaluate::component_indices;
use crate::stages::linear::LinearTensor;
use crate::stages::probe::ProbeResult;
use crate::store::{Lookup, ObjectId};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::fmt::Write;

/// A modulus at a state, e.g. `A1111@0.4`.
#[derive(Debug, Clone, PartialEq)]
pub struct ModulusQuery {
    pub component: String,
    pub gamma_over_delta0: f64,
}

impl std::str::FromStr for ModulusQuery {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!(
                "`{s}`: expected COMPONENT@STATE, e.g. A1111@0.4 (a component Aijpq with indices 1-3, a state gamma/Delta0 >= 0)"
            )
        };
        let (c, g) = s.split_once('@').ok_or_else(bad)?;
        let digits = c.strip_prefix('A').ok_or_else(bad)?;
        if digits.len() != 4 || !digits.chars().all(|d| ('1'..='3').contains(&d)) {
            return Err(bad());
        }
        let g: f64 = g.parse().map_err(|_| bad())?;
        if !(g >= 0.0 && g.is_finite()) {
            return Err(bad());
        }
        Ok(Self {
            component: c.to_string(),
            gamma_over_delta0: g,
        })
    }
}

/// The provenance report, as text.
pub fn explain(runner: &Runner, query: &ModulusQuery) -> Result<String> {
    let plan = runner.plan()?;
    let tasks = &plan.tasks;
    let by_id: BTreeMap<ObjectId, &Task> = tasks.iter().map(|t| (t.id, t)).collect();
    let by_name: BTreeMap<&str, &Task> = tasks.iter().map(|t| (t.name.as_str(), t)).collect();
    let assembled: Vec<(StateRef, &Task)> = tasks
        .iter()
        .filter_map(|t| match t.kind {
            TaskKind::Assemble { state, .. } => Some((state, t)),
            _ => None,
        })
        .collect();
    let linears: Vec<(StateRef, &Task)> = tasks
        .iter()
        .filter_map(|t| match t.kind {
            TaskKind::Linear { state } => Some((state, t)),
            _ => None,
        })
        .collect();
    if assembled.is_empty() && linears.is_empty() {
        bail!(
            "pipeline {} probes nothing (probe.directions is empty) and computes no linear response (analysis.linear): no modulus to explain",
            runner.spec.name
        );
    }
    let states: Vec<f64> = plan.states.iter().map(|s| s.target).collect();
    // the state the user typed: the one within 1e-6 of it (0.3625 as
    // printed names 0.3625; states lie further apart than that)
    let at_state = |list: &[(StateRef, &Task)]| {
        list.iter()
            .position(|(state, _)| (state.target - query.gamma_over_delta0).abs() < 1e-6)
    };
    let assemble = at_state(&assembled).map(|k| assembled[k].1);
    let linear = at_state(&linears).map(|k| linears[k].1);
    if assemble.is_none() && linear.is_none() {
        bail!(
            "no frozen state at gamma/Delta0 = {} in pipeline {}; its states are {:?} (states.snapshots)",
            query.gamma_over_delta0,
            runner.spec.name,
            states
        );
    }
    let mut out = String::new();
    let w = &mut out;
    writeln!(
        w,
        "{} at gamma/Delta0 = {} (pipeline {}, store {})",
        query.component,
        query.gamma_over_delta0,
        runner.spec.name,
        runner.store.root().display()
    )?;
    let mut reference = None;
    if let Some(assemble) = assemble {
        reference = probes_section(runner, query, assemble, &by_name, w)?;
    }
    if let Some(linear) = linear {
        reference = Some(linear_section(runner, query, linear, w)?);
    }
    // the chain back to the preparation
    writeln!(w, "\nfrom:")?;
    let mut next = reference;
    while let Some(id) = next {
        let Some(task) = by_id.get(&id) else {
            writeln!(w, "  {id} (not in this plan)")?;
            break;
        };
        let m = runner.store.manifest(id)?;
        writeln!(w, "  {:<14} {}", task.name, task.id)?;
        writeln!(w, "    params {}", task.params)?;
        if let Some(m) = m {
            writeln!(
                w,
                "    status {:?}, {:.2} s on {} threads, physics {}, shearband {}, log {}",
                m.status,
                m.wall_time_s,
                m.threads,
                m.physics_version,
                m.crate_version,
                m.log.as_deref().unwrap_or("-")
            )?;
        }
        next = task.inputs.first().copied();
    }
    writeln!(
        w,
        "\nlogs are in {} (open them in Foxglove)",
        runner.store.log_path("").display()
    )?;
    Ok(out)
}

/// The probes whose plateau gave the modulus, with their assembled tensor;
/// returns their reference.
fn probes_section(
    runner: &Runner,
    query: &ModulusQuery,
    assemble: &Task,
    by_name: &BTreeMap<&str, &Task>,
    w: &mut String,
) -> Result<Option<ObjectId>> {
    let tensor: StateTensor = match runner.store.get(assemble.id)? {
        Lookup::Found(t, _) => t,
        Lookup::Missing => bail!(
            "{} is not computed yet: run `shearband run` on this pipeline first",
            assemble.name
        ),
        Lookup::Corrupt { reason } => bail!(
            "{} is corrupt in the store ({reason}): rerun the pipeline",
            assemble.name
        ),
    };
    let Some(sweep) = tensor.forward(&query.component) else {
        let measured: Vec<&str> = tensor.sweeps.iter().map(|s| s.component.as_str()).collect();
        bail!(
            "{} is not measured at this state; the measured components are {:?} (probe.directions)",
            query.component,
            measured
        );
    };
    writeln!(
        w,
        "assembled by {} {} (plateau used: {:?})",
        assemble.name, assemble.id, tensor.plateau_used
    )?;
    for (choice, plateau) in [
        (PlateauChoice::Elastic, &sweep.plateaus.elastic),
        (PlateauChoice::Inelastic, &sweep.plateaus.inelastic),
    ] {
        let used = if choice == tensor.plateau_used {
            " <- used"
        } else {
            ""
        };
        match plateau {
            None => writeln!(w, "  {choice:?} plateau: none found{used}")?,
            Some(p) => writeln!(
                w,
                "  {choice:?} plateau: {:.5e} Pa, amplitudes {:.2e} .. {:.2e}, spread {:.2}%, {} probes{used}",
                p.value,
                p.first_amplitude,
                p.last_amplitude,
                100.0 * p.spread,
                p.indices.len()
            )?,
        }
    }
    if tensor.plateau_used == PlateauChoice::AtReference {
        match sweep.plateau_value(PlateauChoice::AtReference) {
            Some(v) => writeln!(w, "  value at the reference amplitude: {v:.5e} Pa <- used")?,
            None => writeln!(
                w,
                "  no converged probe near the reference amplitude <- used"
            )?,
        }
    }
    for n in &sweep.plateaus.notes {
        writeln!(w, "  note: {n}")?;
    }
    writeln!(w, "\nprobes of the used plateau:")?;
    let used = sweep.plateau_points(tensor.plateau_used);
    if used.is_empty() {
        writeln!(w, "  (none: no {:?} plateau)", tensor.plateau_used)?;
    }
    let mut reference = None;
    for point in used {
        let task = by_name
            .get(point.probe.as_str())
            .with_context(|| format!("probe {} is not in the plan", point.probe))?;
        reference = task.inputs.first().copied();
        let manifest = runner.store.manifest(task.id)?;
        let result: Option<ProbeResult> = match runner.store.get(task.id)? {
            Lookup::Found(r, _) => Some(r),
            _ => None,
        };
        writeln!(w, "  {}  {}", task.name, task.id)?;
        if let Some(r) = result {
            writeln!(
                w,
                "    direction {} {}, amplitude {:.2e} (dEps = {:+.3e}): value {:.5e} Pa; {} iterations to unbalanced {:.2e} (converged {}); {}",
                r.direction.label(),
                match r.sign {
                    crate::stages::probe::Sign::Forward => "forward",
                    crate::stages::probe::Sign::Reverse => "reverse",
                },
                r.amplitude,
                r.increment,
                point.value,
                r.probed.iterations,
                r.probed.unbalanced,
                r.converged(),
                r.changes
            )?;
        }
        if let Some(m) = manifest {
            writeln!(
                w,
                "    {:.2} s on {} threads, log {}",
                m.wall_time_s,
                m.threads,
                m.log.as_deref().unwrap_or("-")
            )?;
        }
    }
    Ok(reference)
}

/// The linear-response tensors of the state: the modulus on each branch
/// and how it was solved; returns their reference.
fn linear_section(
    runner: &Runner,
    query: &ModulusQuery,
    task: &Task,
    w: &mut String,
) -> Result<ObjectId> {
    let linear: LinearTensor = match runner.store.get(task.id)? {
        Lookup::Found(t, _) => t,
        Lookup::Missing => bail!(
            "{} is not computed yet: run `shearband run` on this pipeline first",
            task.name
        ),
        Lookup::Corrupt { reason } => bail!(
            "{} is corrupt in the store ({reason}): rerun the pipeline",
            task.name
        ),
    };
    let [i, j, p, q] = component_indices(&query.component).expect("a checked component");
    let used = runner.spec.analysis.tensor.branch();
    writeln!(
        w,
        "\nlinear response of the contact network: {} {}",
        task.name, task.id
    )?;
    for r in &linear.responses {
        let column = &r.columns[component_index(p, q)];
        writeln!(
            w,
            "  {} branch: {:.5e} Pa{}",
            r.branch.label(),
            r.modulus(i, j, p, q),
            if used == Some(r.branch) {
                " <- used"
            } else {
                ""
            }
        )?;
        writeln!(
            w,
            "    {} load-bearing particles ({} rattlers removed, with {} contacts), {} contacts ({} at the Coulomb limit), {} unknowns",
            r.load_bearing, r.rattlers, r.rattler_contacts, r.contacts, r.at_limit, r.unknowns
        )?;
        writeln!(
            w,
            "    column {} solved for dEps {:+}: residual {:.1e}, {} solves ({} Krylov iterations) until the sets settled ({}; {} contacts that cycled held sticking), {} contacts unloading, {} sliding",
            column.component,
            column.sign,
            column.residual,
            column.iterations,
            column.krylov_iterations,
            column.settled,
            column.undecided,
            column.unloading,
            column.sliding
        )?;
        writeln!(w, "    solver: {}", r.solver)?;
    }
    Ok(task.inputs[0])
}

/// One probe of a stored frozen state (a `prepare` or `shear` object), for
/// trying a direction or amplitude by hand: read-only, nothing is stored.
pub fn probe_snapshot(
    store: &crate::store::Store,
    snapshot: &str,
    direction: crate::stages::probe::Direction,
    sign: crate::stages::probe::Sign,
    amplitude: f64,
    params: &crate::stages::probe::ProbeParams,
) -> Result<ProbeResult> {
    use crate::stages::prepare::Prepared;
    use crate::stages::probe::{ForwardSigns, probe, relax_reference};
    use crate::stages::shear::ShearSegment;
    let id: ObjectId = snapshot.parse().map_err(|e| {
        anyhow::anyhow!(
            "snapshot `{snapshot}`: {e} (a 64-digit hex object hash, as `shearband status` prints)"
        )
    })?;
    let Some(manifest) = store.manifest(id)? else {
        bail!(
            "snapshot {id} is not in the store {} (`shearband status PIPELINE` lists the hashes of its states)",
            store.root().display()
        );
    };
    let (state, forward) = match manifest.kind.as_str() {
        "prepare" => match store.get::<Prepared>(id)? {
            Lookup::Found(p, _) => (p.state, ForwardSigns::ISOTROPIC),
            _ => bail!("snapshot {id} is unreadable (corrupt): rerun its pipeline"),
        },
        "shear" => match store.get::<ShearSegment>(id)? {
            // the forward signs from the path that led to the state, as the
            // runner takes them: this stretch's rows after its predecessors'
            Lookup::Found(s, _) => {
                let path = path_to(store, manifest.inputs.first().copied(), s.rows)?;
                (s.state, ForwardSigns::along(&path))
            }
            _ => bail!("snapshot {id} is unreadable (corrupt): rerun its pipeline"),
        },
        other => bail!("object {id} is a {other}, not a frozen state (a prepare or shear object)"),
    };
    let reference = relax_reference(&state, amplitude, forward, params)?;
    Ok(probe(
        &reference,
        direction,
        sign,
        amplitude,
        params,
        |_, _| {},
    )?)
}

/// The trajectory rows that lead to the end of a stretch, as far back as
/// the forward signs read (`ForwardSigns::WINDOW`): the rows of the
/// stretches before it (following each one's input back towards the
/// preparation), then `rows`, the stretch's own.
fn path_to(
    store: &crate::store::Store,
    mut input: Option<ObjectId>,
    rows: Vec<crate::stages::shear::TrajectoryRow>,
) -> Result<Vec<crate::stages::shear::TrajectoryRow>> {
    use crate::stages::probe::ForwardSigns;
    use crate::stages::shear::ShearSegment;
    let mut count = rows.len();
    let mut stretches = vec![rows];
    while let Some(id) = input {
        if count > ForwardSigns::WINDOW {
            break;
        }
        let Some(m) = store.manifest(id)? else {
            bail!("stretch {id} before the snapshot is not in the store: rerun its pipeline");
        };
        if m.kind != "shear" {
            break;
        }
        match store.get::<ShearSegment>(id)? {
            Lookup::Found(s, _) => {
                count += s.rows.len();
                stretches.push(s.rows);
            }
            _ => bail!(
                "stretch {id} before the snapshot is unreadable (corrupt): rerun its pipeline"
            ),
        }
        input = m.inputs.first().copied();
    }
    Ok(stretches.into_iter().rev().flatten().collect())
}
