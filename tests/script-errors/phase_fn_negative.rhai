// expect: line 3: the phase function is -1 at cos θ = -1.0000
// A phase function cannot be negative.
phase_fn(|c| c);
