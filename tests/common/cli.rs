//! Running the `shearband` binary from a test: in a folder of the test's own,
//! with no store, backtrace or fault-injection setting inherited from the
//! environment of the test run.

use std::path::Path;
use std::process::{Command, Output};

/// The binary with `args`, in `dir`, not yet started.
pub fn command(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_shearband"));
    c.current_dir(dir)
        .args(args)
        .env_remove("SHEARBAND_STORE")
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .env_remove(shearband::store::DISK_FULL_ENV);
    c
}

/// Run it to the end.
pub fn shearband(dir: &Path, args: &[&str]) -> Output {
    command(dir, args).output().expect("run shearband")
}

/// Its stdout and stderr together.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Run it, fail the test unless it succeeds, and return its output.
pub fn run_ok(dir: &Path, args: &[&str]) -> String {
    let o = shearband(dir, args);
    let t = text(&o);
    assert!(o.status.success(), "shearband {args:?} failed:\n{t}");
    t
}

/// Every file of the store at `store`'s `sub` folder (objects or
/// manifests), by file name (its id), with its bytes, sorted. A store
/// without that folder holds none.
pub fn store_files(store: &Path, sub: &str) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let Ok(shards) = std::fs::read_dir(store.join(sub)) else {
        return out;
    };
    for shard in shards {
        for f in std::fs::read_dir(shard.unwrap().path()).unwrap() {
            let p = f.unwrap().path();
            out.push((
                p.file_name().unwrap().to_string_lossy().to_string(),
                std::fs::read(&p).unwrap(),
            ));
        }
    }
    out.sort();
    out
}

/// Every object of a store: two stores are the same when these are equal.
pub fn objects(store: &Path) -> Vec<(String, Vec<u8>)> {
    store_files(store, "objects")
}
