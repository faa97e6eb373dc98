//! The linear-response tensor of every state of a pipeline's store against
//! its probes (docs/linear-response.md): loads each reference relaxation,
//! computes both branches, and prints them beside the elastic plateau and
//! the sweep read at 5e-5.
//! `cargo run --release --example linear_vs_probes -- pipelines/paper.toml STORE`
use shearband::physics::linear_response::{Branch, linear_response};
use shearband::pipeline::TaskKind;
use shearband::pipeline::plan::plan;
use shearband::pipeline::spec::PipelineSpec;
use shearband::stages::assemble::{PlateauChoice, StateTensor};
use shearband::stages::probe::Reference;
use shearband::store::{Lookup, Store};
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let spec = PipelineSpec::load(Path::new(&args[1])).unwrap();
    let store = Store::open(Path::new(&args[2])).unwrap();
    let plan = plan(&spec).unwrap();
    for t in &plan.tasks {
        let TaskKind::Reference { state, .. } = t.kind else {
            continue;
        };
        let Lookup::Found(reference, _) = store.get::<Reference>(t.id).unwrap() else {
            continue;
        };
        let assemble = plan
            .tasks
            .iter()
            .find(|a| matches!(a.kind, TaskKind::Assemble { state: s, .. } if s == state))
            .unwrap();
        let Lookup::Found(tensor, _) = store.get::<StateTensor>(assemble.id).unwrap() else {
            continue;
        };
        let net = reference.state.system.network();
        let f = reference.forward;
        let signs = [f.e11, f.e22, f.e33, f.e12, f.e13, 1.0];
        let t0 = std::time::Instant::now();
        let el = linear_response(&net, Branch::Elastic, signs).unwrap();
        let t1 = std::time::Instant::now();
        let sl = linear_response(&net, Branch::Sliding, signs).unwrap();
        let t2 = std::time::Instant::now();
        println!(
            "state {:.3}: N {} contacts {} at limit {} rattlers {} unknowns {}; elastic {:.2}s sliding {:.2}s residual {:.1e}",
            state.target,
            net.particles,
            el.contacts,
            el.at_limit,
            el.rattlers,
            el.unknowns,
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            el.residual.max(sl.residual)
        );
        for s in tensor
            .sweeps
            .iter()
            .filter(|s| s.sign == shearband::stages::probe::Sign::Forward)
        {
            let c: Vec<usize> = s.component[1..]
                .chars()
                .map(|ch| ch.to_digit(10).unwrap() as usize - 1)
                .collect();
            let (e, l) = (
                el.modulus(c[0], c[1], c[2], c[3]),
                sl.modulus(c[0], c[1], c[2], c[3]),
            );
            let pe = s.plateau_value(PlateauChoice::Elastic);
            let p1 = s.points.first().map(|p| p.value);
            let pr = s.plateau_value(PlateauChoice::AtReference);
            let rel = |a: f64, b: Option<f64>| {
                b.map_or("      -".into(), |b| {
                    format!("{:+7.2}%", 100.0 * (a / b - 1.0))
                })
            };
            println!(
                "  {} probe1e-8 {:>10.4e} plateau {:>10.4e} linear_elastic {:.4e} ({}) | at5e-5 {:>10.4e} linear_sliding {:.4e} ({})",
                s.component,
                p1.unwrap_or(f64::NAN),
                pe.unwrap_or(f64::NAN),
                e,
                rel(e, p1),
                pr.unwrap_or(f64::NAN),
                l,
                rel(l, pr)
            );
        }
    }
}
