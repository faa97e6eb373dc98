//! The task graph as other workflow engines read it: `shearband plan
//! PIPELINE --format json` (data-schema/plan.schema.json). Each task names
//! its key, its inputs by key, what its worker reads from the store, its
//! estimated cost and the command that computes it, so that Snakemake,
//! Nextflow or a shell loop can drive `shearband task`.
//!
//! The graph is the plan as far as the store tells: with
//! `states.refine_onset`, each evaluation may add a state in the onset's
//! bracket, so a driver computes the graph, runs what is missing, and asks
//! again until nothing is (`complete` says whether the last evaluation is
//! in the store and asked for nothing more).

use super::estimate::{self, Estimate};
use super::plan;
use super::{Runner, worker};
use anyhow::Result;
use serde::Serialize;
use std::path::Path;

/// Version of the plan file's layout.
pub const PLAN_FORMAT: &str = "shearband-plan/1";

#[derive(Debug, Clone, Serialize)]
pub struct PlanFile {
    pub format: &'static str,
    pub pipeline: String,
    /// The pipeline file, as given.
    pub pipeline_file: String,
    /// The store's root, absolute.
    pub store: String,
    pub tasks: Vec<GraphTask>,
    /// Tasks the store lacks.
    pub missing: usize,
    /// Whether the graph is final: nothing is missing, and so no
    /// evaluation can add a state.
    pub complete: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct GraphTask {
    /// 64 hex digits: the object id, and what `shearband task` takes.
    pub key: String,
    pub name: String,
    pub kind: &'static str,
    /// The seed of an ensemble's pipeline this task belongs to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// gamma/Delta0 where a stretch ends or of the task's state.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gamma_over_delta0: Option<f64>,
    /// Keys of the tasks whose objects this one is computed from.
    pub inputs: Vec<String>,
    /// Keys of every object its worker reads (inputs and their ancestors).
    pub reads: Vec<String>,
    /// Whether the store holds it.
    pub cached: bool,
    pub estimate: Estimate,
    /// The command that computes it (run in the folder `plan` ran in).
    pub command: Vec<String>,
}

/// The graph of `runners` (one per seed of an ensemble, with its seed).
pub fn plan_file(
    runners: &[(Option<u64>, &Runner)],
    pipeline_file: &Path,
    store_root: &Path,
) -> Result<PlanFile> {
    let store = std::path::absolute(store_root)?.display().to_string();
    let mut tasks = Vec::new();
    let mut name = String::new();
    for &(seed, runner) in runners {
        name.clone_from(&runner.spec.name);
        if let Some(s) = seed {
            name = name.trim_end_matches(&format!("-seed{s}")).to_string();
        }
        let (plan, _) = plan::plan_in_store(&runner.spec, &runner.store)?;
        for t in &plan.tasks {
            let key = t.id.to_hex();
            tasks.push(GraphTask {
                command: vec![
                    "shearband".into(),
                    "task".into(),
                    pipeline_file.display().to_string(),
                    key.clone(),
                    "--store".into(),
                    store.clone(),
                ],
                key,
                name: t.name.clone(),
                kind: t.kind.label(),
                seed,
                gamma_over_delta0: t.kind.end(),
                inputs: t.inputs.iter().map(|i| i.to_hex()).collect(),
                reads: worker::reads(&plan, t).iter().map(|i| i.to_hex()).collect(),
                cached: runner.store.contains(t.id),
                estimate: estimate::of(&runner.spec, t),
            });
        }
    }
    let missing = tasks.iter().filter(|t| !t.cached).count();
    Ok(PlanFile {
        format: PLAN_FORMAT,
        pipeline: name,
        pipeline_file: pipeline_file.display().to_string(),
        store,
        tasks,
        missing,
        complete: missing == 0,
    })
}
