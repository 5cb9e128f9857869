// expect-file: modules/deep_7.rhai
// expect: line 2: imports nested more than 8 deep
import "modules/deep_0" as d;
grid(8, 8, 8);
