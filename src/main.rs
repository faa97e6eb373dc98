//! The command line: a thin layer over the library.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use shearband::pipeline::explain::{ModulusQuery, explain, probe_snapshot};
use shearband::pipeline::spec::PipelineSpec;
use shearband::pipeline::{Runner, TaskState, ensemble, graph, plan, slurm, tradeoff, worker};
use shearband::store::Store;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(
    name = "shearband",
    version,
    about = "Shear-band prediction from DEM simulations of granular packings"
)]
struct Cli {
    /// The store of checkpoints and logs (default: $SHEARBAND_STORE, else ./.shearband).
    #[arg(long, global = true)]
    store: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compute what a pipeline is missing and write results/<name>/.
    Run {
        pipeline: PathBuf,
        /// Threads (default: all cores), 1 to 1024.
        #[arg(long, value_parser = shearband::pipeline::spec::parse_jobs)]
        jobs: Option<usize>,
        /// Only say what would be computed.
        #[arg(long)]
        dry_run: bool,
        /// Where results go.
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Where the tasks run: here, or as Slurm jobs over a store on a
        /// shared file system (docs/cluster.md).
        #[arg(long, value_enum, default_value_t = Executor::Local)]
        executor: Executor,
        /// Slurm: the partition (else the pipeline's `slurm.partition`, else
        /// the cluster's default).
        #[arg(long)]
        partition: Option<String>,
        /// Slurm: a further `sbatch` argument for every job (repeatable),
        /// e.g. `--sbatch-arg=--account=geo`.
        #[arg(long = "sbatch-arg", allow_hyphen_values = true)]
        sbatch_args: Vec<String>,
        /// Slurm: at most this many tasks of one job array at once.
        #[arg(long)]
        max_jobs: Option<usize>,
    },
    /// Compute one task of a pipeline from stored inputs and commit it: the
    /// worker every executor runs (`shearband plan` lists the tasks).
    Task {
        pipeline: PathBuf,
        /// The task's key (64 hex digits, or a unique prefix of at least 8)
        /// or its name (`shear@0.300`; with `--seed` in an ensemble).
        task: String,
        /// The seed of an ensemble whose task a name means.
        #[arg(long)]
        seed: Option<u64>,
        /// Threads (default: all cores), 1 to 1024.
        #[arg(long, value_parser = shearband::pipeline::spec::parse_jobs)]
        jobs: Option<usize>,
    },
    /// The task graph as far as the store tells: ids, kinds, inputs, keys
    /// and estimated work, for other workflow engines.
    Plan {
        pipeline: PathBuf,
        /// `text`: a line per task; `json`: data-schema/plan.schema.json.
        #[arg(long, value_enum, default_value_t = PlanFormat::Text)]
        format: PlanFormat,
    },
    /// Each task of a pipeline: cached, or why it would be computed.
    Status {
        pipeline: PathBuf,
        #[arg(long, default_value = "results")]
        results: PathBuf,
    },
    /// The provenance of one modulus at one state, e.g. `A1111@0.4`.
    Explain {
        pipeline: PathBuf,
        /// COMPONENT@STATE: a stiffness component and a snapshot gamma/Delta0.
        modulus: ModulusQuery,
        /// The seed of an ensemble (`prepare.seeds`) whose modulus to trace.
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long, default_value = "results")]
        results: PathBuf,
    },
    /// Speed against accuracy: run a study's variants of a pipeline and
    /// tabulate cost and errors against its reference variant.
    Tradeoff {
        study: PathBuf,
        /// Threads (default: all cores), 1 to 1024.
        #[arg(long, value_parser = shearband::pipeline::spec::parse_jobs)]
        jobs: Option<usize>,
        #[arg(long, default_value = "results")]
        results: PathBuf,
    },
    /// Probe one stored frozen state by hand (read-only: nothing is stored).
    Probe {
        /// Object hash of the state (a prepare or shear task; see `status`).
        snapshot: String,
        /// Strain component: 11, 22, 33, 12 or 13.
        #[arg(long, value_parser = ["11", "22", "33", "12", "13"])]
        direction: String,
        /// forward (along the loading path) or reverse.
        #[arg(long, default_value = "forward", value_parser = ["forward", "reverse"])]
        sign: String,
        /// Strain amplitude, in (0, 0.1].
        #[arg(long)]
        amplitude: f64,
    },
    /// Check or clean the store.
    Store {
        #[command(subcommand)]
        action: StoreAction,
    },
    /// Time the engine on dense glass packings at ~200 kPa, frictional and
    /// frictionless, with the peak memory of each N.
    Bench {
        /// Particle counts.
        #[arg(long, value_delimiter = ',', default_values_t = vec![1000usize, 8000])]
        n: Vec<usize>,
        /// Thread counts.
        #[arg(long, value_delimiter = ',', default_values_t = vec![1usize, 2])]
        threads: Vec<usize>,
        /// Timed steps per case.
        #[arg(long, default_value_t = 2000)]
        steps: u64,
        /// Friction coefficients of the timed packings (0: the frictionless
        /// kernel), all from one compressed packing per N.
        #[arg(long, value_delimiter = ',', default_values_t = vec![0.5, 0.0])]
        friction: Vec<f64>,
        /// Target pressure (Pa).
        #[arg(long, default_value_t = 2e5)]
        pressure: f64,
        /// Rounds of the thread counts, interleaved (1, 2, 1, 2, ...); with
        /// more than one, a summary line per case gives the median and
        /// range of each count's time and of its speed-up within a round.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        rounds: u32,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Executor {
    Local,
    Slurm,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PlanFormat {
    Text,
    Json,
}

/// One runner per seed of an ensemble (with its seed), or the pipeline's one.
fn runners_of(
    spec: PipelineSpec,
    store: Option<&Path>,
    results: &Path,
    threads: usize,
) -> Result<Vec<(Option<u64>, Runner)>> {
    if spec.is_ensemble() {
        let root = Store::resolve_root(store);
        Ok(ensemble::seed_runners(&spec, &root, results, threads)?
            .into_iter()
            .map(|(s, r)| (Some(s), r))
            .collect())
    } else {
        let runner = Runner::new(spec, open_store(store)?, results, threads);
        Ok(vec![(None, runner)])
    }
}

#[derive(Subcommand)]
enum StoreAction {
    /// Check every object against its manifest's hash.
    Verify,
    /// Remove everything the named pipelines (and every variant of the named
    /// studies) do not reach.
    Gc { pipelines: Vec<PathBuf> },
}

fn open_store(cli: Option<&Path>) -> Result<Store> {
    let root = Store::resolve_root(cli);
    Ok(Store::open(&root)?)
}

/// The store's lock file (`<store>/lock`): every run holds it shared for its
/// whole length, `store gc` exclusive, so a gc never removes what a run on
/// the same store is computing or about to read, whatever pipelines it was
/// given: it waits for the runs to finish (and a run started meanwhile waits
/// for the gc). The kernel drops the lock of a killed process.
fn lock_store(store: &Store, exclusive: bool) -> Result<std::fs::File> {
    let path = store.root().join("lock");
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("cannot open the store's lock {}", path.display()))?;
    let tried = if exclusive {
        file.try_lock()
    } else {
        file.try_lock_shared()
    };
    match tried {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            eprintln!(
                "{}: waiting for {} on this store to finish",
                path.display(),
                if exclusive { "the runs" } else { "a store gc" }
            );
            if exclusive {
                file.lock()
            } else {
                file.lock_shared()
            }
            .with_context(|| format!("cannot lock {}", path.display()))?;
        }
        // a shared file system without locks (some NFS and Lustre mounts):
        // the store itself needs none (atomic rename is the commit), only gc
        // relies on the lock to see running work
        Err(std::fs::TryLockError::Error(e))
            if e.kind() == std::io::ErrorKind::Unsupported || e.raw_os_error() == Some(37) =>
        {
            eprintln!(
                "{}: this file system has no locks ({e}); the run goes on, but `store gc` cannot see it: run gc only when nothing runs on this store",
                path.display()
            );
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("cannot lock {}", path.display()));
        }
    }
    Ok(file)
}

/// Threads of `--jobs`, else every core.
fn threads(jobs: Option<usize>) -> usize {
    jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

fn main() -> std::process::ExitCode {
    match run_cli() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:?}");
            if is_disk_full(&e) {
                eprintln!(
                    "The disk is full. Every task finished before the error is in the store, whole; the one being written was discarded (`shearband store verify` checks). Free space and rerun: the run resumes from there."
                );
            }
            std::process::ExitCode::FAILURE
        }
    }
}

/// Whether an error comes from a full disk (ENOSPC, or a quota).
fn is_disk_full(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>().is_some_and(|io| {
            matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            )
        }) || c.to_string().contains("No space left on device")
    })
}

fn run_cli() -> Result<()> {
    let cli = Cli::parse();
    // a forced instruction-set path the CPU lacks is refused before any work
    shearband::physics::simd::isa_from_env()?;
    match cli.command {
        Command::Run {
            pipeline,
            jobs,
            dry_run,
            results,
            executor,
            partition,
            sbatch_args,
            max_jobs,
        } => {
            let spec = PipelineSpec::load(&pipeline)?;
            let threads = threads(jobs);
            if !dry_run && executor == Executor::Local {
                spec.check_memory(&pipeline.display().to_string(), threads)?;
            }
            let store = open_store(cli.store.as_deref())?;
            if executor == Executor::Slurm && !dry_run {
                let _lock = lock_store(&store, false)?;
                let runners = runners_of(spec.clone(), cli.store.as_deref(), &results, 1)?;
                let refs: Vec<(Option<u64>, &Runner)> =
                    runners.iter().map(|(s, r)| (*s, r)).collect();
                let opts = slurm::SlurmOptions {
                    partition,
                    sbatch_args,
                    max_jobs,
                    pipeline: std::path::absolute(&pipeline)?,
                    binary: std::env::current_exe()?,
                };
                let computed = slurm::run(&refs, &opts)?;
                eprintln!(
                    "slurm: the store holds every task ({computed} computed on the cluster); writing the results here"
                );
            }
            if spec.is_ensemble() {
                let root = Store::resolve_root(cli.store.as_deref());
                if dry_run {
                    for (seed, runner) in ensemble::seed_runners(&spec, &root, &results, threads)? {
                        println!("== seed {seed}");
                        print_status(&runner)?;
                    }
                    return Ok(());
                }
                let _lock = lock_store(&store, false)?;
                let (report, _) = ensemble::run_ensemble(&spec, &root, &results, threads)?;
                print!("{}", report.summary());
                println!("results in {}", results.join(&spec.name).display());
                return Ok(());
            }
            let runner = Runner::new(spec, store, &results, threads);
            if dry_run {
                print_status(&runner)?;
                return Ok(());
            }
            let _lock = lock_store(&runner.store, false)?;
            let out = runner.run()?;
            let record = &out.record;
            let computed = record.tasks.iter().filter(|t| t.computed).count();
            println!(
                "{}: {} tasks ({} computed, {} reused) in {:.2} s; results in {}",
                record.pipeline,
                record.tasks.len(),
                computed,
                record.tasks.len() - computed,
                record.wall_time_s,
                runner.results.display()
            );
            let prepared: serde_json::Value =
                serde_json::from_slice(&std::fs::read(runner.results.join("prepared.json"))?)?;
            println!(
                "prepared: phi = {:.4}, Z = {:.3}, Z* = {:.3}, p = {:.4e} Pa, Delta0 = {:.3e} ({:?})",
                prepared["phi"].as_f64().unwrap_or(f64::NAN),
                prepared["z"].as_f64().unwrap_or(f64::NAN),
                prepared["z_no_rattlers"].as_f64().unwrap_or(f64::NAN),
                prepared["pressure"].as_f64().unwrap_or(f64::NAN),
                record.delta0,
                record.delta0_choice
            );
            match (record.peak_q_over_p0, record.peak_gamma_over_delta0) {
                (Some(q), Some(g)) if record.peak_reached => {
                    println!("peak q/p0 = {q:.4} at gamma/Delta0 = {g:.3}")
                }
                (Some(q), Some(g)) => println!(
                    "peak not reached within the sheared range: the largest q/p0 = {q:.4} is at gamma/Delta0 = {g:.3}, near its end"
                ),
                _ => {}
            }
            match &out.report {
                Some(report) => print!("{}", report.summary()),
                None => {
                    for s in &record.snapshots {
                        println!(
                            "state gamma/Delta0 = {:.3} (asked {:.3}): q/p0 = {:.4}, {}",
                            s.gamma_over_delta0, s.target_gamma_over_delta0, s.q_over_p0, s.id
                        );
                    }
                }
            }
            if let Some(band) = &out.band {
                print!("{}", band.summary());
            }
        }
        Command::Explain {
            pipeline,
            modulus,
            seed,
            results,
        } => {
            let spec = PipelineSpec::load(&pipeline)?;
            let store = open_store(cli.store.as_deref())?;
            let seeds = spec.seed_list();
            let (spec, results) = match (spec.is_ensemble(), seed) {
                (true, Some(s)) if seeds.contains(&s) => {
                    (spec.for_seed(s), results.join(&spec.name).join("seeds"))
                }
                (false, Some(s)) if s == spec.prepare.seed => (spec, results),
                (_, Some(s)) => anyhow::bail!(
                    "{}: no seed {s} in this pipeline (its seeds: {seeds:?})",
                    pipeline.display()
                ),
                (true, None) => anyhow::bail!(
                    "{}: an ensemble of seeds {seeds:?}: name one with --seed",
                    pipeline.display()
                ),
                (false, None) => (spec, results),
            };
            let runner = Runner::new(spec, store, &results, 1);
            print!("{}", explain(&runner, &modulus)?);
        }
        Command::Task {
            pipeline,
            task,
            seed,
            jobs,
        } => {
            let spec = PipelineSpec::load(&pipeline)?;
            let store = open_store(cli.store.as_deref())?;
            let _lock = lock_store(&store, false)?;
            let runners = runners_of(
                spec,
                cli.store.as_deref(),
                Path::new("results"),
                threads(jobs),
            )?;
            for (s, runner) in &runners {
                if seed.is_some_and(|want| Some(want) != *s) {
                    continue;
                }
                let (plan, _) = plan::plan_in_store(&runner.spec, &runner.store)?;
                if let Some(t) = worker::find_task(&plan, &task) {
                    let rec = runner.compute_task(&t.id.to_hex())?;
                    println!(
                        "{} {} {} in {:.2} s{}",
                        if rec.computed { "computed" } else { "reused" },
                        rec.task.name,
                        rec.task.id,
                        rec.wall_time_s,
                        if rec.status == shearband::store::Status::Ok {
                            ""
                        } else {
                            " (NOT CONVERGED: see its manifest)"
                        }
                    );
                    return Ok(());
                }
            }
            anyhow::bail!(
                "{}: no task {task:?} in its plan{} (`shearband plan` lists them; a key prefix must be unique and at least 8 hex digits)",
                pipeline.display(),
                seed.map_or(String::new(), |s| format!(" for seed {s}"))
            );
        }
        Command::Plan { pipeline, format } => {
            let spec = PipelineSpec::load(&pipeline)?;
            let runners = runners_of(spec, cli.store.as_deref(), Path::new("results"), 1)?;
            let refs: Vec<(Option<u64>, &Runner)> = runners.iter().map(|(s, r)| (*s, r)).collect();
            let root = Store::resolve_root(cli.store.as_deref());
            let file = graph::plan_file(&refs, &pipeline, &root)?;
            match format {
                PlanFormat::Json => println!("{}", serde_json::to_string_pretty(&file)?),
                PlanFormat::Text => {
                    for t in &file.tasks {
                        println!(
                            "{} {}{:<24} {:>9.1} s  {}",
                            if t.cached { "cached " } else { "missing" },
                            t.seed.map_or(String::new(), |s| format!("seed {s} ")),
                            t.name,
                            t.estimate.seconds,
                            t.key
                        );
                    }
                    println!(
                        "{} tasks, {} missing{}",
                        file.tasks.len(),
                        file.missing,
                        if file.complete {
                            ""
                        } else {
                            " (an evaluation may add states once they are computed)"
                        }
                    );
                }
            }
        }
        Command::Status { pipeline, results } => {
            let spec = PipelineSpec::load(&pipeline)?;
            if spec.is_ensemble() {
                let root = Store::resolve_root(cli.store.as_deref());
                for (seed, runner) in ensemble::seed_runners(&spec, &root, &results, 1)? {
                    println!("== seed {seed}");
                    print_status(&runner)?;
                }
            } else {
                let store = open_store(cli.store.as_deref())?;
                print_status(&Runner::new(spec, store, &results, 1))?;
            }
        }
        Command::Tradeoff {
            study,
            jobs,
            results,
        } => {
            let threads = threads(jobs);
            for spec in tradeoff::StudySpec::load(&study)?.variant_pipelines(&study)? {
                spec.check_memory(&study.display().to_string(), threads)?;
            }
            let root = Store::resolve_root(cli.store.as_deref());
            let _lock = lock_store(&Store::open(&root)?, false)?;
            let (rows, scatter) = tradeoff::run_study(&study, &root, &results, threads)?;
            print!("{}", tradeoff::markdown(&rows, scatter.as_ref()));
        }
        Command::Probe {
            snapshot,
            direction,
            sign,
            amplitude,
        } => {
            use shearband::stages::probe::{Direction, ProbeParams, Sign};
            let direction = Direction::ALL
                .into_iter()
                .find(|d| d.label() == direction)
                .context("direction")?;
            let sign = if sign == "reverse" {
                Sign::Reverse
            } else {
                Sign::Forward
            };
            let store = open_store(cli.store.as_deref())?;
            let r = probe_snapshot(
                &store,
                &snapshot,
                direction,
                sign,
                amplitude,
                &ProbeParams::default(),
            )?;
            println!(
                "dEps{} = {:+e}: {} iterations, unbalanced {:.2e}, converged {}",
                direction.label(),
                r.increment,
                r.probed.iterations,
                r.probed.unbalanced,
                r.converged()
            );
            for i in 0..3 {
                for j in i..3 {
                    println!(
                        "  dSigma{}{} = {:+.6e} Pa  A{}{}{} = {:.6e} Pa",
                        i + 1,
                        j + 1,
                        r.dsigma[(i, j)],
                        i + 1,
                        j + 1,
                        direction.label(),
                        r.modulus(i, j)
                    );
                }
            }
        }
        Command::Store { action } => {
            let store = open_store(cli.store.as_deref())?;
            match action {
                StoreAction::Verify => {
                    let report = store.verify()?;
                    println!("{report:#?}");
                    println!(
                        "{} entries, {} valid, {} corrupt; {} orphan objects and {} temporary files left by interrupted runs (store gc removes them)",
                        report.entries,
                        report.valid,
                        report.corrupt.len(),
                        report.orphans.len(),
                        report.temp_files.len()
                    );
                    // leftovers of a killed run are harmless; damaged entries are not
                    if !report.corrupt.is_empty() || !report.missing_logs.is_empty() {
                        anyhow::bail!(
                            "store {} has damaged entries (see above)",
                            store.root().display()
                        );
                    }
                }
                StoreAction::Gc { pipelines } => {
                    let _lock = lock_store(&store, true)?;
                    let mut keep = BTreeSet::new();
                    for p in &pipelines {
                        // a study keeps every variant's objects
                        let specs = if tradeoff::is_study(p) {
                            tradeoff::StudySpec::load(p)?.all_pipelines(p)?
                        } else {
                            vec![PipelineSpec::load(p)?]
                        };
                        let seeded: Vec<PipelineSpec> = specs
                            .iter()
                            .flat_map(|spec| {
                                if spec.is_ensemble() {
                                    spec.seed_list()
                                        .into_iter()
                                        .map(|s| spec.for_seed(s))
                                        .collect()
                                } else {
                                    vec![spec.clone()]
                                }
                            })
                            .collect();
                        for spec in &seeded {
                            keep.extend(
                                plan::plan_in_store(spec, &store)?
                                    .0
                                    .tasks
                                    .into_iter()
                                    .map(|t| t.id),
                            );
                        }
                    }
                    println!("{:#?}", store.gc(&keep)?);
                }
            }
        }
        Command::Bench {
            n,
            threads,
            steps,
            friction,
            pressure,
            rounds,
        } => {
            use shearband::bench;
            use shearband::physics::simd;
            println!(
                "bench cpu=\"{}\" isa={} widest_here={}",
                simd::cpu_model(),
                simd::active().name(),
                simd::detected().name()
            );
            for &count in &n {
                // peak memory per N (packing construction included)
                bench::reset_peak_memory();
                // run inside the pool: parallel regions then start without
                // waking a pool thread from outside (a futex round trip each)
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(*threads.iter().max().unwrap_or(&1))
                    .build()?;
                let base = pool
                    .install(|| bench::compressed_glass_packing(count, pressure, 1))
                    .context("building the benchmark packing")?;
                for &mu in &friction {
                    let system = pool
                        .install(|| bench::with_friction(&base, mu, pressure))
                        .context("relaxing the benchmark packing")?;
                    let mut results = Vec::new();
                    for _ in 0..rounds {
                        let mut round = Vec::new();
                        for &t in &threads {
                            let r = bench::time_steps(&system, t, steps)?;
                            println!("{r}");
                            round.push(r);
                        }
                        results.push(round);
                    }
                    if rounds > 1 {
                        for line in bench::summarize_rounds(&results) {
                            println!("{line}");
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

fn print_status(runner: &Runner) -> Result<()> {
    for (task, state) in runner.status()? {
        match state {
            TaskState::Cached => println!("cached   {:<14} {}", task.name, task.id),
            TaskState::Compute(why) => println!("compute  {:<14} {}  ({why})", task.name, task.id),
        }
    }
    Ok(())
}
