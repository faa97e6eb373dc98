//! The linear-response task of one stored state, timed column by column:
//! `cargo run --release --example linear_timing -- pipelines/paper.toml STORE 0.4 [elastic|sliding|both] [moduli]`
//! (`moduli`: every modulus too, to compare solvers beyond the bits)
use shearband::physics::linear_response::Branch;
use shearband::pipeline::TaskKind;
use shearband::pipeline::plan::plan;
use shearband::pipeline::spec::PipelineSpec;
use shearband::stages::linear::linear;
use shearband::stages::probe::Reference;
use shearband::stages::shear::ShearSegment;
use shearband::store::{Lookup, Store};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let spec = PipelineSpec::load(Path::new(&args[1])).unwrap();
    let spec = match spec.seeds.first() {
        Some(&s) => spec.for_seed(s),
        None => spec,
    };
    let store = Store::open(Path::new(&args[2])).unwrap();
    let target: f64 = args[3].parse().unwrap();
    let plan = plan(&spec).unwrap();
    let t = plan
        .tasks
        .iter()
        .find(|t| matches!(t.kind, TaskKind::Linear { state } if (state.target - target).abs() < 1e-9))
        .expect("a linear task at that state");
    let Lookup::Found(reference, _) = store.get::<Reference>(t.inputs[0]).unwrap() else {
        panic!("no reference")
    };
    let Lookup::Found(segment, _) = store.get::<ShearSegment>(t.inputs[1]).unwrap() else {
        panic!("no snapshot")
    };
    // each branch alone (each pays its own factorization), or one of them,
    // or both in one call as the pipeline's task computes them
    let runs: Vec<Vec<Branch>> = match args.get(4).map(String::as_str) {
        None => vec![vec![Branch::Elastic], vec![Branch::Sliding]],
        Some("elastic") => vec![vec![Branch::Elastic]],
        Some("sliding") => vec![vec![Branch::Sliding]],
        Some("both") => vec![vec![Branch::Elastic, Branch::Sliding]],
        Some(other) => panic!("{other}: elastic, sliding or both"),
    };
    for branches in runs {
        let t0 = std::time::Instant::now();
        let l = linear(&reference, &segment.state, &branches).unwrap();
        let seconds = t0.elapsed().as_secs_f64();
        for r in &l.responses {
            println!(
                "{:?} (of {:?}): {:.2} s, at limit {}, may slide {}, unknowns {}",
                r.branch, branches, seconds, r.at_limit, r.may_slide, r.unknowns
            );
            // the tensor's bits, to compare builds: FNV-1a over the 36 moduli
            let bits = r
                .voigt
                .iter()
                .flatten()
                .fold(0xcbf29ce484222325u64, |h, v| {
                    (h ^ v.to_bits()).wrapping_mul(0x100000001b3)
                });
            println!("  tensor bits {bits:016x}");
            if args.get(5).map(String::as_str) == Some("moduli") {
                for row in &r.voigt {
                    let row: Vec<String> = row.iter().map(|v| format!("{v:.17e}")).collect();
                    println!("  moduli {}", row.join(" "));
                }
            }
            for c in &r.columns {
                println!(
                    "  {} sets {} krylov {} settled {} undecided {} unloading {} sliding {} residual {:.1e}",
                    c.component,
                    c.iterations,
                    c.krylov_iterations,
                    c.settled,
                    c.undecided,
                    c.unloading,
                    c.sliding,
                    c.residual
                );
            }
        }
    }
}
