//! README.md's tour works as written: every `nimbus` line of its "A tour" block (the `bench`
//! lines aside: they take minutes) runs the real binary from a folder holding a copy of
//! `scripts/`, as a newcomer would from the repository root, and exits 0.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The tour's command lines, without their comments.
fn tour_lines(readme: &str) -> Vec<String> {
    let start = readme.find("## A tour").expect("README.md has an 'A tour' section");
    let rest = &readme[start..];
    let end = rest[3..].find("\n## ").map_or(rest.len(), |e| e + 3);
    rest[..end]
        .lines()
        .filter_map(|l| l.strip_prefix("    nimbus"))
        .map(|l| format!("nimbus{}", l.split("  #").next().unwrap_or(l).trim_end()))
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &p);
        } else {
            std::fs::copy(e.path(), p).unwrap();
        }
    }
}

#[test]
fn every_tour_command_runs() {
    let readme = std::fs::read_to_string(repo().join("README.md")).unwrap();
    let lines = tour_lines(&readme);
    assert!(lines.len() >= 8, "the tour lost its commands: {lines:?}");
    let dir = std::env::temp_dir().join(format!("nimbus-readme-tour-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    copy_dir(&repo().join("scripts"), &dir.join("scripts"));
    let mut ran = 0;
    for line in &lines {
        let args: Vec<&str> = line.split_whitespace().skip(1).collect();
        if args.first() == Some(&"bench") {
            continue;
        }
        let out = Command::new(env!("CARGO_BIN_EXE_nimbus")).args(&args).current_dir(&dir).output().unwrap();
        assert!(
            out.status.success(),
            "README tour line `{line}` failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        ran += 1;
    }
    assert!(ran >= 7, "only {ran} tour lines ran");
    // What the lines promise to write.
    for f in ["out/nimbus.png", "out/single", "out/v.exr", "out/state/state.json", "out/density.vol"] {
        assert!(dir.join(f).exists(), "the tour wrote no {f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
