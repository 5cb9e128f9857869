//! Result tables: printed aligned on stdout, and written as CSV and JSON. Every speed figure can
//! carry the "measured | target | paper | ok?" columns so a reader sees at once what was asked.

use serde_json::{json, Map, Value as Json};

/// One table cell.
#[derive(Debug, Clone, PartialEq)]
pub enum Cell {
    Text(String),
    /// A number printed with `digits` decimals (raw in CSV/JSON).
    Num(f64, usize),
    /// No figure (not measured, or no target).
    Empty,
}

impl Cell {
    pub fn text(s: impl Into<String>) -> Cell {
        Cell::Text(s.into())
    }

    /// A number with a sensible number of decimals for its size (3 significant digits or more).
    pub fn num(v: f64) -> Cell {
        let a = v.abs();
        let digits = if !v.is_finite() || a >= 100.0 || a == 0.0 {
            0
        } else if a >= 10.0 {
            1
        } else if a >= 1.0 {
            2
        } else if a >= 0.01 {
            3
        } else {
            5
        };
        Cell::Num(v, digits)
    }

    pub fn opt(v: Option<f64>) -> Cell {
        v.map_or(Cell::Empty, Cell::num)
    }

    fn display(&self) -> String {
        match self {
            Cell::Text(s) => s.clone(),
            Cell::Num(v, d) if v.is_finite() => format!("{v:.*}", d),
            Cell::Num(v, _) => format!("{v}"),
            Cell::Empty => "-".to_string(),
        }
    }

    fn csv(&self) -> String {
        match self {
            Cell::Text(s) => csv_escape(s),
            Cell::Num(v, _) => format!("{v}"),
            Cell::Empty => String::new(),
        }
    }

    fn json(&self) -> Json {
        match self {
            Cell::Text(s) => Json::String(s.clone()),
            // JSON has no infinity/NaN: those become null.
            Cell::Num(v, _) => serde_json::Number::from_f64(*v).map_or(Json::Null, Json::Number),
            Cell::Empty => Json::Null,
        }
    }

    fn is_numeric(&self) -> bool {
        matches!(self, Cell::Num(..) | Cell::Empty)
    }
}

fn csv_escape(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// A target a measurement should meet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Larger is better (fps, cells/s).
    AtLeast(f64),
    /// Smaller is better (ms, error).
    AtMost(f64),
}

impl Goal {
    pub fn met(&self, v: f64) -> bool {
        match *self {
            Goal::AtLeast(t) => v >= t,
            Goal::AtMost(t) => v <= t,
        }
    }

    pub fn describe(&self) -> String {
        let n = |t: f64| Cell::num(t).display();
        match *self {
            Goal::AtLeast(t) => format!(">= {}", n(t)),
            Goal::AtMost(t) => format!("<= {}", n(t)),
        }
    }
}

/// The "measured | target | paper | ok?" cells of one figure.
pub fn check_cells(measured: f64, goal: Option<Goal>, paper: Option<f64>) -> Vec<Cell> {
    vec![
        Cell::num(measured),
        goal.map_or(Cell::Empty, |g| Cell::Text(g.describe())),
        Cell::opt(paper),
        match goal {
            Some(g) if g.met(measured) => Cell::text("ok"),
            Some(_) => Cell::text("MISS"),
            None => Cell::Empty,
        },
    ]
}

/// Column names matching [`check_cells`], prefixed by what is measured.
pub fn check_columns(what: &str) -> Vec<String> {
    vec![what.to_string(), "target".into(), "paper".into(), "ok?".into()]
}

/// A titled table of rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Short machine name used for file names, e.g. `scenes`.
    pub name: String,
    pub title: String,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<Cell>>,
    /// Lines printed under the table (how figures were obtained, caveats).
    pub notes: Vec<String>,
}

impl Table {
    pub fn new(name: &str, title: &str, columns: Vec<String>) -> Table {
        Table { name: name.into(), title: title.into(), columns, rows: Vec::new(), notes: Vec::new() }
    }

    pub fn with_columns(name: &str, title: &str, columns: &[&str]) -> Table {
        Table::new(name, title, columns.iter().map(|c| c.to_string()).collect())
    }

    /// Append a row; it must have one cell per column.
    pub fn push(&mut self, row: Vec<Cell>) {
        assert_eq!(row.len(), self.columns.len(), "row width for table '{}'", self.name);
        self.rows.push(row);
    }

    pub fn note(&mut self, line: impl Into<String>) {
        self.notes.push(line.into());
    }

    /// Aligned text: text columns left-aligned, numeric columns right-aligned.
    pub fn render(&self) -> String {
        let cells: Vec<Vec<String>> =
            self.rows.iter().map(|r| r.iter().map(Cell::display).collect()).collect();
        let ncol = self.columns.len();
        let mut width: Vec<usize> = self.columns.iter().map(|c| c.chars().count()).collect();
        for r in &cells {
            for (w, c) in width.iter_mut().zip(r) {
                *w = (*w).max(c.chars().count());
            }
        }
        let numeric: Vec<bool> =
            (0..ncol).map(|c| !self.rows.is_empty() && self.rows.iter().all(|r| r[c].is_numeric())).collect();
        let pad = |s: &str, w: usize, right: bool| {
            let n = w.saturating_sub(s.chars().count());
            if right {
                format!("{}{s}", " ".repeat(n))
            } else {
                format!("{s}{}", " ".repeat(n))
            }
        };
        let mut out = format!("{}\n", self.title);
        let line = |vals: &[String], out: &mut String| {
            let parts: Vec<String> = (0..ncol).map(|c| pad(&vals[c], width[c], numeric[c])).collect();
            out.push_str(parts.join(" | ").trim_end());
            out.push('\n');
        };
        line(&self.columns, &mut out);
        let rule: Vec<String> = width.iter().map(|w| "-".repeat(*w)).collect();
        out.push_str(&rule.join("-+-"));
        out.push('\n');
        for r in &cells {
            line(r, &mut out);
        }
        for n in &self.notes {
            out.push_str(&format!("  {n}\n"));
        }
        out
    }

    /// A Markdown table (as printed, rounded), with the title as a bold line and notes below,
    /// so BENCHMARKS.md is assembled from measured output rather than retyped.
    pub fn to_markdown(&self) -> String {
        let esc = |s: &str| s.replace('|', "\\|");
        let mut out = format!(
            "**{}**\n\n| {} |\n|",
            esc(&self.title),
            self.columns.iter().map(|c| esc(c)).collect::<Vec<_>>().join(" | ")
        );
        for _ in &self.columns {
            out.push_str(" --- |");
        }
        out.push('\n');
        for r in &self.rows {
            out.push_str(&format!(
                "| {} |\n",
                r.iter().map(|c| esc(&c.display())).collect::<Vec<_>>().join(" | ")
            ));
        }
        if !self.notes.is_empty() {
            out.push('\n');
            for n in &self.notes {
                out.push_str(&format!("- {}\n", esc(n)));
            }
        }
        out
    }

    /// CSV with a header row; numbers unrounded.
    pub fn to_csv(&self) -> String {
        let mut out = self.columns.iter().map(|c| csv_escape(c)).collect::<Vec<_>>().join(",");
        out.push('\n');
        for r in &self.rows {
            out.push_str(&r.iter().map(Cell::csv).collect::<Vec<_>>().join(","));
            out.push('\n');
        }
        out
    }

    /// `{name, title, columns, rows: [{column: value}], notes}`.
    pub fn to_json(&self) -> Json {
        let rows: Vec<Json> = self
            .rows
            .iter()
            .map(|r| {
                let mut m = Map::new();
                for (c, v) in self.columns.iter().zip(r) {
                    m.insert(c.clone(), v.json());
                }
                Json::Object(m)
            })
            .collect();
        json!({ "name": self.name, "title": self.title, "columns": self.columns, "rows": rows, "notes": self.notes })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Table {
        let mut cols = vec!["grid".to_string()];
        cols.extend(check_columns("fps"));
        let mut t = Table::new("t", "Frames", cols);
        let mut r = vec![Cell::text("64x64x64")];
        r.extend(check_cells(412.25, Some(Goal::AtLeast(350.0)), Some(211.0)));
        t.push(r);
        let mut r = vec![Cell::text("a,\"b\"")];
        r.extend(check_cells(12.5, Some(Goal::AtLeast(100.0)), None));
        t.push(r);
        t.note("median of 7");
        t
    }

    #[test]
    fn goals_and_check_cells() {
        assert!(Goal::AtLeast(2.0).met(2.0) && !Goal::AtLeast(2.0).met(1.9));
        assert!(Goal::AtMost(2.0).met(1.0) && !Goal::AtMost(2.0).met(2.1));
        let c = check_cells(1.0, Some(Goal::AtMost(0.5)), None);
        assert_eq!(c[3], Cell::text("MISS"));
        assert_eq!(check_cells(1.0, None, None)[3], Cell::Empty);
    }

    #[test]
    fn renders_aligned_and_escapes_csv() {
        let t = sample();
        let s = t.render();
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines[0], "Frames");
        assert!(lines[1].starts_with("grid"));
        assert!(lines[3].contains("412") && lines[3].contains(">= 350") && lines[3].contains("ok"));
        assert!(lines[4].contains("MISS") && lines[4].contains(" - "));
        assert!(s.ends_with("  median of 7\n"));
        let csv = t.to_csv();
        assert_eq!(csv.lines().next().unwrap(), "grid,fps,target,paper,ok?");
        assert_eq!(csv.lines().nth(1).unwrap(), "64x64x64,412.25,>= 350,211,ok");
        assert_eq!(csv.lines().nth(2).unwrap(), "\"a,\"\"b\"\"\",12.5,>= 100,,MISS");
        let md = t.to_markdown();
        assert!(md.starts_with("**Frames**\n\n| grid | fps | target | paper | ok? |\n| --- |"), "{md}");
        assert!(md.contains("| 64x64x64 | 412 | >= 350 | 211 | ok |"), "{md}");
        assert!(md.ends_with("- median of 7\n"));
        let j = t.to_json();
        assert_eq!(j["rows"][0]["fps"], 412.25);
        assert_eq!(j["rows"][1]["paper"], Json::Null);
        assert_eq!(Cell::Num(f64::INFINITY, 0).json(), Json::Null);
    }
}
