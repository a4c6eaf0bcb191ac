//! Writes the starting corpus (`viwo_fuzz::seeds`) into `fuzz/corpus/<target>/`:
//!
//! ```text
//! cargo run -p viwo-fuzz --example make_corpus
//! ```
//!
//! Files are only added or replaced, never deleted (inputs libFuzzer found and that
//! were committed stay). Every seed is run through its target first.

use std::path::Path;
use std::process::ExitCode;

const MAX_SEED_BYTES: usize = 64 * 1024;

fn main() -> ExitCode {
    let seeds = match viwo_fuzz::seeds::all() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("make_corpus: {e}");
            return ExitCode::FAILURE;
        }
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus");
    for s in &seeds {
        if s.bytes.len() > MAX_SEED_BYTES {
            eprintln!(
                "make_corpus: {}/{} is {} bytes, more than {MAX_SEED_BYTES}",
                s.target,
                s.name,
                s.bytes.len()
            );
            return ExitCode::FAILURE;
        }
        let Some(target) = viwo_fuzz::target(s.target) else {
            eprintln!("make_corpus: no target {}", s.target);
            return ExitCode::FAILURE;
        };
        target(&s.bytes);
        let dir = root.join(s.target);
        let path = dir.join(&s.name);
        if let Err(e) = std::fs::create_dir_all(&dir).and_then(|()| std::fs::write(&path, &s.bytes))
        {
            eprintln!("make_corpus: {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
        println!("{}/{}: {} bytes", s.target, s.name, s.bytes.len());
    }
    ExitCode::SUCCESS
}
