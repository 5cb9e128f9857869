// expect: most likely the closure calls itself through it
// Rhai reports a closure calling itself through its captured variable as a "data race".
let f = 0;
f = |x| if x == 0 { 0 } else { f.call(x - 1) };
f.call(100);
grid(4, 4, 4);
