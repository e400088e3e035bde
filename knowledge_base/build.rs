//! Lists the knowledge-base data files for `KnowledgeBase::embedded()`, so every file under
//! the data folders is compiled in and none can be forgotten.

use std::fmt::Write as _;
use std::path::Path;

include!("src/data_dirs.rs");

fn main() {
    println!("cargo:rerun-if-changed=src/data_dirs.rs");
    let root = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let mut out = String::from(
        "/// (path relative to the knowledge-base root, contents)\npub(crate) const FILES: &[(&str, &str)] = &[\n",
    );
    for dir in DATA_DIRS {
        let path = Path::new(&root).join(dir);
        println!("cargo:rerun-if-changed={}", path.display());
        let mut names: Vec<String> = std::fs::read_dir(&path)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        names.retain(|n| {
            if dir == "prompts" {
                n.ends_with(".txt")
            } else {
                n.ends_with(".toml")
            }
        });
        names.sort();
        for name in names {
            let full = path.join(&name);
            println!("cargo:rerun-if-changed={}", full.display());
            let _ = writeln!(
                out,
                "    ({:?}, include_str!({:?})),",
                format!("{dir}/{name}"),
                full.display().to_string()
            );
        }
    }
    out.push_str("];\n");
    let dest = Path::new(&std::env::var("OUT_DIR").unwrap_or_else(|_| ".".into()))
        .join("embedded_files.rs");
    if let Err(e) = std::fs::write(&dest, out) {
        panic!("cannot write {}: {e}", dest.display());
    }
}
