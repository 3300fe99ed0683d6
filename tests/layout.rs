//! The crate's layout rules, checked on its sources: Python only in `rust/py/`, and every
//! refusal through `CoreError` with one conversion to a Python exception.

use std::fs;
use std::path::{Path, PathBuf};

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).expect("rust/ is readable") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// (path relative to the crate, source without `//` comments) of every file under rust/.
fn sources() -> Vec<(String, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("rust"), &mut files);
    assert!(files.len() >= 10, "found only {files:?}");
    files
        .into_iter()
        .map(|p| {
            let text = fs::read_to_string(&p).expect("a source file is UTF-8");
            let code: Vec<&str> = text
                .lines()
                .map(|l| l.split("//").next().unwrap_or(""))
                .collect();
            let rel = p
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .replace('\\', "/");
            (rel, code.join("\n"))
        })
        .collect()
}

#[test]
fn python_lives_only_in_rust_py() {
    for (path, code) in sources() {
        if path.starts_with("rust/py/") {
            continue;
        }
        for needle in ["pyo3", "numpy::", "PyErr", "#[py"] {
            assert!(
                !code.contains(needle),
                "{path} uses {needle} outside rust/py/"
            );
        }
    }
}

#[test]
fn every_error_goes_through_core_error() {
    let mut conversions = Vec::new();
    for (path, code) in sources() {
        if code.contains("impl From<CoreError> for PyErr") {
            conversions.push(path.clone());
        }
        // Python exceptions are made in one place; everything else returns a CoreError.
        let raw = code.matches("new_err(").count();
        let allowed = usize::from(path == "rust/py/mod.rs");
        assert_eq!(
            raw, allowed,
            "{path}: a Python exception made outside the conversion"
        );
        for needle in [", String>", "panic!(", "unimplemented!(", "todo!("] {
            assert!(!code.contains(needle), "{path} contains {needle}");
        }
    }
    assert_eq!(conversions, vec!["rust/py/mod.rs".to_string()]);
}
