//! Fuzz the pipeline-file parser through its entry point, `PipelineSpec::load`
//! (the input written to a file first, as a user's file would be).
use std::io::Write;

fn main() {
    let path =
        std::env::temp_dir().join(format!("shearband-fuzz-spec-{}.toml", std::process::id()));
    afl::fuzz!(|data: &[u8]| {
        let mut f = std::fs::File::create(&path).unwrap();
        f.write_all(data).unwrap();
        drop(f);
        let _ = shearband::pipeline::spec::PipelineSpec::load(&path);
    });
}
