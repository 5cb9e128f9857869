//! The sandbox's memory backstop, in a test binary of its own: it reads the process's resident
//! memory, which other tests running beside it in one process would disturb.

/// A loop of map index assignments: Rhai checks a map's size only when the map is read, so
/// before the backstop this grew until the machine ran out of memory (tens of GB within the
/// operation budget).
#[test]
fn a_script_growing_a_map_by_index_assignment_is_stopped_with_its_line() {
    if !std::path::Path::new("/proc/self/status").exists() {
        eprintln!("no resident-memory reading on this system: the backstop is off, nothing to test");
        return;
    }
    let src = "let s = \"x\";\ns.pad(60000, \"x\");\nlet m = #{};\nfor i in 0..200000 { m[\"k\" + i] = s + i; }\ngrid(8, 8, 8);\n";
    let dir = std::env::temp_dir().join(format!("nimbus-script-memory-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("grow.rhai");
    std::fs::write(&path, src).unwrap();
    let e = match nimbus_script::compile_file(&path, &nimbus_script::Options::default()) {
        Ok(_) => panic!("the script compiled: it holds gigabytes"),
        Err(e) => e,
    };
    let _ = std::fs::remove_dir_all(&dir);
    assert!(e.message.contains("grew past 512 MiB"), "{e}");
    let loc = e.location.as_ref().expect("a location");
    assert_eq!(loc.line, Some(4), "{e}");
    assert!(e.to_string().contains("keeps adding to a map"), "{e}");
}
