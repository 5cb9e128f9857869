// expect-file: modules/cycle_b.rhai
// expect: line 2: import cycle: modules/cycle_a -> modules/cycle_b -> modules/cycle_a
import "modules/cycle_a" as a;
grid(8, 8, 8);
