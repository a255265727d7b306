//! Rebuilds the server when a migration is added: `sqlx::migrate!` embeds `migrations/` at
//! compile time but only tracks the files that existed at the last build. Also lists the
//! validation report's figures (every `docs/validation/*.svg`, whatever the report wrote) as
//! `$OUT_DIR/validation_figures.rs`, which `api/web.rs` embeds, so that no list of them is
//! kept by hand.

use std::fmt::Write;
use std::path::Path;

fn main() {
    println!("cargo:rerun-if-changed=../migrations");
    println!("cargo:rerun-if-changed=../docs/validation");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/validation");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".svg"))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    let mut out = String::from("&[\n");
    for n in &names {
        let path = dir.join(n);
        println!("cargo:rerun-if-changed={}", path.display());
        let _ = writeln!(
            out,
            "    ({n:?}, include_bytes!({:?})),",
            path.display().to_string()
        );
    }
    out.push(']');
    let target = Path::new(&std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"))
        .join("validation_figures.rs");
    std::fs::write(&target, out).expect("writing the list of the report's figures");
}
