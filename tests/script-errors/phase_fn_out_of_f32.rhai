// expect: line 4: the phase function is 1e-300 at cos θ = -1.0000, outside 1e-30 to 1e30
// Finite in f64, zero in the single-precision table: it read "has no positive value".
grid(4, 4, 4);
phase_fn(|c| 1e-300);
