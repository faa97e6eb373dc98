//! The command line: a thin layer over the library.

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "shearband",
    version,
    about = "Shear-band prediction from DEM simulations of granular packings"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Time the engine on dense frictional glass packings at ~200 kPa.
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
        /// Friction coefficient of the timed packing (0: the frictionless kernel).
        #[arg(long, default_value_t = 0.5)]
        friction: f64,
        /// Target pressure (Pa).
        #[arg(long, default_value_t = 2e5)]
        pressure: f64,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Bench {
            n,
            threads,
            steps,
            friction,
            pressure,
        } => {
            for &count in &n {
                // run inside the pool: parallel regions then start without
                // waking a pool thread from outside (a futex round trip each)
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(*threads.iter().max().unwrap_or(&1))
                    .build()?;
                let system = pool.install(|| {
                    shearband::bench::dense_glass_packing(count, pressure, friction, 1)
                })?;
                for &t in &threads {
                    println!("{}", shearband::bench::time_steps(&system, t, steps)?);
                }
            }
        }
    }
    Ok(())
}
