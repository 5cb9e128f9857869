// expect: line 4: a closure was called with arguments (f64) it does not take
// phase_fn calls its closure with the cosine alone; Rhai named the mismatch `anon$<hash>`.
grid(8, 8, 8);
phase_fn(|a, b| 1.0);
