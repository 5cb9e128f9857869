// Imports cycle_b, which imports this module back (tests/script-errors/import_cycle.rhai).
import "modules/cycle_b" as b;
fn one() { 1 }
