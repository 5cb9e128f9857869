//! Data-driven script error tests: every `tests/script-errors/*.rhai` is a scene with one mistake.
//! Its header says what must be reported:
//!
//! ```text
//! // set: KEY=VALUE          (optional, any number: --set overrides)
//! // expect-file: NAME       (optional: the error is located in this file, default the case)
//! // expect: line N: TEXT    (the message contains TEXT and points at line N; omit "line N:" for
//!                              errors about the whole script)
//! ```

use std::path::{Path, PathBuf};

struct Case {
    path: PathBuf,
    sets: Vec<String>,
    file: Option<String>,
    line: Option<u32>,
    text: String,
}

fn parse(path: &Path) -> Case {
    let src = std::fs::read_to_string(path).unwrap();
    let mut c = Case { path: path.to_path_buf(), sets: vec![], file: None, line: None, text: String::new() };
    for l in src.lines().take_while(|l| l.starts_with("//")) {
        let l = l.trim_start_matches("//").trim();
        if let Some(s) = l.strip_prefix("set:") {
            c.sets.push(s.trim().to_string());
        } else if let Some(f) = l.strip_prefix("expect-file:") {
            c.file = Some(f.trim().to_string());
        } else if let Some(e) = l.strip_prefix("expect:") {
            let e = e.trim();
            match e.strip_prefix("line ").and_then(|r| r.split_once(':')) {
                Some((n, t)) => {
                    c.line = Some(n.trim().parse().expect("line number"));
                    c.text = t.trim().to_string();
                }
                None => c.text = e.to_string(),
            }
        }
    }
    assert!(!c.text.is_empty(), "{}: no `// expect:` header", path.display());
    c
}

#[test]
fn every_error_case_reports_its_message_and_location() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("script-errors");
    let mut cases: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "rhai"))
        .collect();
    cases.sort();
    assert!(cases.len() >= 20, "expected the error cases in {}", dir.display());
    let mut failures = Vec::new();
    for p in &cases {
        let c = parse(p);
        let mut opts = nimbus_script::Options::default();
        for s in &c.sets {
            opts.set(s).unwrap();
        }
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        let e = match nimbus_script::compile_file(&c.path, &opts) {
            Ok(_) => {
                failures.push(format!("{name}: compiled without error"));
                continue;
            }
            Err(e) => e,
        };
        let shown = e.to_string();
        if !e.message.contains(&c.text) {
            failures.push(format!("{name}: message does not contain {:?}:\n{shown}", c.text));
            continue;
        }
        let Some(loc) = &e.location else {
            failures.push(format!("{name}: no location:\n{shown}"));
            continue;
        };
        let want_file = c.file.clone().unwrap_or(name.clone());
        if !loc.file.ends_with(&want_file) {
            failures.push(format!("{name}: located in {} instead of {want_file}:\n{shown}", loc.file));
        }
        if loc.line != c.line {
            failures.push(format!("{name}: at line {:?} instead of {:?}:\n{shown}", loc.line, c.line));
        }
        if c.line.is_some() && loc.column.is_none() {
            failures.push(format!("{name}: no column:\n{shown}"));
        }
        if e.help.is_none() && !e.message.contains("syntax") {
            // Every error should say what to do or what is allowed; most carry help text and
            // the rest state the allowed range in the message itself.
            if !e.message.contains("allowed") && !e.message.contains("must") {
                failures.push(format!("{name}: neither help nor the allowed values:\n{shown}"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n\n")
    );
}
