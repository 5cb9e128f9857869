// Imports cycle_a back: the cycle import_cycle.rhai expects.
import "modules/cycle_a" as a;
fn two() { 2 }
