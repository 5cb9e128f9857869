//! A benchmark run's record: the machine, the command, and its tables, printed as they are
//! produced and written at the end as `<out>/<bench>.json` plus one CSV per table, atomically.

use crate::{Machine, Table};
use nimbus_core::{fsio, Result};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct Report {
    /// The benchmark's name (`scenes`, `pareto`, …), used for file names.
    pub bench: String,
    /// The command line that produced it, for BENCHMARKS.md.
    pub command: String,
    pub machine: Machine,
    pub tables: Vec<Table>,
    /// Extra structured data (e.g. the Pareto verdict).
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Report {
    /// Start a report and print its header.
    pub fn start(bench: &str, command: &str) -> Report {
        let machine = Machine::detect();
        println!("nimbus bench {bench}");
        println!("{}", machine.summary());
        println!("command: {command}\n");
        Report {
            bench: bench.into(),
            command: command.into(),
            machine,
            tables: Vec::new(),
            extra: Default::default(),
        }
    }

    /// Print a finished table and keep it.
    pub fn add(&mut self, table: Table) {
        println!("{}", table.render());
        self.tables.push(table);
    }

    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "bench": self.bench,
            "command": self.command,
            "machine": self.machine.to_json(),
            "tables": self.tables.iter().map(Table::to_json).collect::<Vec<_>>(),
            "extra": self.extra,
        })
    }

    /// The report as Markdown: machine, command, then every table.
    pub fn to_markdown(&self) -> String {
        let mut out = format!("`{}`\n\n{}\n\n", self.command, self.machine.summary());
        for t in &self.tables {
            out.push_str(&t.to_markdown());
            out.push('\n');
        }
        out
    }

    /// Write `<dir>/<bench>.json`, `<dir>/<bench>.md` and `<dir>/<bench>_<table>.csv`; returns
    /// the paths written.
    pub fn write(&self, dir: &Path) -> Result<Vec<PathBuf>> {
        let mut written = Vec::new();
        let path = dir.join(format!("{}.json", self.bench));
        let text = serde_json::to_string_pretty(&self.to_json()).expect("report JSON serialises");
        fsio::write_atomic(&path, text.as_bytes())?;
        written.push(path);
        let md = dir.join(format!("{}.md", self.bench));
        fsio::write_atomic(&md, self.to_markdown().as_bytes())?;
        written.push(md);
        for t in &self.tables {
            let p = dir.join(format!("{}_{}.csv", self.bench, t.name));
            fsio::write_atomic(&p, t.to_csv().as_bytes())?;
            written.push(p);
        }
        Ok(written)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::Cell;

    #[test]
    fn writes_json_and_csv() {
        let dir = std::env::temp_dir().join(format!("nimbus-bench-report-{}", std::process::id()));
        let mut r = Report::start("demo", "nimbus bench demo");
        let mut t = Table::with_columns("frames", "Frames", &["grid", "fps"]);
        t.push(vec![Cell::text("64"), Cell::num(100.0)]);
        r.add(t);
        let files = r.write(&dir).unwrap();
        assert_eq!(files.len(), 3);
        assert!(std::fs::read_to_string(&files[1]).unwrap().contains("| 64 | 100 |"));
        let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&files[0]).unwrap()).unwrap();
        assert_eq!(j["tables"][0]["rows"][0]["fps"], 100.0);
        assert_eq!(j["machine"]["profile"], crate::machine::build_profile());
        assert_eq!(std::fs::read_to_string(&files[2]).unwrap(), "grid,fps\n64,100\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
