//! The plan of a pipeline: every task, keyed by the blake3 of its kind, its
//! parameters, its inputs and the physics version, in dependency order:
//! prepare, the chain of shear stretches (whose ends are the frozen states),
//! then per state a reference relaxation, the probe sweep and the assembled
//! tensor, and one evaluation of them all.

use super::spec::PipelineSpec;
use crate::analysis::acoustic::LocalizationParams;
use crate::analysis::plateau::PlateauParams;
use crate::physics::PHYSICS_VERSION;
use crate::stages::assemble::PlateauChoice;
use crate::stages::probe::{Direction, ProbeParams, Sign};
use crate::stages::shear::ShearParams;
use crate::store::{Manifest, ObjectId};
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// The key of one stretch of shear: the protocol and where it ends; where it
/// starts is its input.
#[derive(Serialize)]
pub(crate) struct SegmentKey<'a> {
    pub protocol: &'a ShearParams,
    pub end_gamma_over_delta0: f64,
}

/// The key of a reference relaxation: the tolerance of the smallest
/// amplitude (the frozen state is its input).
#[derive(Serialize)]
pub(crate) struct ReferenceKey<'a> {
    pub relax: &'a ProbeParams,
    pub amplitude: f64,
}

/// The key of one probe (its reference is its input).
#[derive(Serialize)]
pub(crate) struct ProbeKey<'a> {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
    pub relax: &'a ProbeParams,
}

/// The key of an assembled tensor (its probes are its inputs).
#[derive(Serialize)]
pub(crate) struct AssembleKey<'a> {
    pub analysis_version: u32,
    pub plateau: &'a PlateauParams,
    pub plateau_used: PlateauChoice,
}

/// The key of the evaluation (prepare, every shear stretch and every
/// assembled tensor are its inputs; the snapshot targets fix their order).
#[derive(Serialize)]
pub(crate) struct EvaluateKey<'a> {
    pub analysis_version: u32,
    pub localization: &'a LocalizationParams,
    pub snapshots: &'a [f64],
}

/// One probe of a sweep.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeJob {
    pub direction: Direction,
    pub sign: Sign,
    pub amplitude: f64,
}

/// One task of the plan.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Task {
    /// Readable name, e.g. `prepare`, `shear@0.300`, `probe@0.300/11+/1.00e-8`.
    pub name: String,
    pub kind: String,
    pub id: ObjectId,
    pub inputs: Vec<ObjectId>,
    /// The parameters that enter the key, as JSON (for `status` and audits).
    pub params: serde_json::Value,
    /// gamma/Delta0 where a shear stretch ends, or of the state a reference,
    /// probe or assembled tensor belongs to.
    pub end: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe: Option<ProbeJob>,
}

impl Task {
    fn new(
        name: String,
        kind: &str,
        key: &impl Serialize,
        inputs: Vec<ObjectId>,
        end: Option<f64>,
    ) -> Result<Self> {
        let m = Manifest::new(kind, key, &inputs, PHYSICS_VERSION)?;
        Ok(Self {
            name,
            kind: kind.to_string(),
            id: m.id,
            inputs,
            params: m.params,
            end,
            probe: None,
        })
    }
}

/// The localization parameters of a pipeline (Gs from its material).
pub fn localization_params(spec: &PipelineSpec) -> LocalizationParams {
    LocalizationParams {
        shear_modulus_gs: spec.prepare.material.shear_modulus,
        isotropy_rel_tol: spec.analysis.isotropy_rel_tol,
        double_root_rel_tol: spec.analysis.double_root_rel_tol,
    }
}

/// The frozen states: sorted, distinct snapshot targets.
pub fn snapshot_targets(spec: &PipelineSpec) -> Vec<f64> {
    let mut g = spec.states.snapshots.clone();
    g.sort_by(f64::total_cmp);
    g.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    g
}

/// `+` for forward, `-` for reverse, in task names.
pub fn sign_mark(sign: Sign) -> char {
    match sign {
        Sign::Forward => '+',
        Sign::Reverse => '-',
    }
}

/// Every task of a pipeline, in dependency order.
pub fn plan(spec: &PipelineSpec) -> Result<Vec<Task>> {
    let prepare = Task::new("prepare".into(), "prepare", &spec.prepare, vec![], None)?;
    let prepare_id = prepare.id;
    let mut tasks = vec![prepare];
    let mut previous = prepare_id;
    let mut segments = Vec::new();
    for end in spec.segment_ends() {
        let key = SegmentKey {
            protocol: &spec.shear,
            end_gamma_over_delta0: end,
        };
        let t = Task::new(
            format!("shear@{end:.3}"),
            "shear",
            &key,
            vec![previous],
            Some(end),
        )?;
        previous = t.id;
        segments.push((end, t.id));
        tasks.push(t);
    }
    let probe = &spec.probe;
    if probe.directions.is_empty() {
        return Ok(tasks);
    }
    let amplitudes = probe.amplitudes();
    let targets = snapshot_targets(spec);
    let mut assembled = Vec::new();
    for &g in &targets {
        let snapshot = if g == 0.0 {
            prepare_id
        } else {
            segments
                .iter()
                .find(|(end, _)| (end - g).abs() < 1e-9)
                .map(|&(_, id)| id)
                .expect("every snapshot ends a stretch")
        };
        let reference = Task::new(
            format!("reference@{g:.3}"),
            "reference",
            &ReferenceKey {
                relax: &probe.relax,
                amplitude: amplitudes[0],
            },
            vec![snapshot],
            Some(g),
        )?;
        let reference_id = reference.id;
        tasks.push(reference);
        let mut probe_ids = Vec::new();
        for &direction in &probe.directions {
            for &sign in &probe.signs {
                for &amplitude in &amplitudes {
                    let key = ProbeKey {
                        direction,
                        sign,
                        amplitude,
                        relax: &probe.relax,
                    };
                    let mut t = Task::new(
                        format!(
                            "probe@{g:.3}/{}{}/{amplitude:.2e}",
                            direction.label(),
                            sign_mark(sign)
                        ),
                        "probe",
                        &key,
                        vec![reference_id],
                        Some(g),
                    )?;
                    t.probe = Some(ProbeJob {
                        direction,
                        sign,
                        amplitude,
                    });
                    probe_ids.push(t.id);
                    tasks.push(t);
                }
            }
        }
        let a = Task::new(
            format!("assemble@{g:.3}"),
            "assemble",
            &AssembleKey {
                analysis_version: crate::analysis::ANALYSIS_VERSION,
                plateau: &spec.analysis.plateau,
                plateau_used: spec.analysis.plateau_used,
            },
            probe_ids,
            Some(g),
        )?;
        assembled.push(a.id);
        tasks.push(a);
    }
    let mut inputs = vec![prepare_id];
    inputs.extend(segments.iter().map(|&(_, id)| id));
    inputs.extend(assembled);
    tasks.push(Task::new(
        "evaluate".into(),
        "evaluate",
        &EvaluateKey {
            analysis_version: crate::analysis::ANALYSIS_VERSION,
            localization: &localization_params(spec),
            snapshots: &targets,
        },
        inputs,
        None,
    )?);
    Ok(tasks)
}
