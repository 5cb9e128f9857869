// expect: line 4: cloud_source center at t = 0: the script ran more than 5000000 operations
// A limit hit inside a function of time has no position of its own: the declaration's line.
grid(8, 8, 8);
cloud_source(#{ center: |t| { let x = 0; loop { x += 1; } [0.5, 0.5, 0.5] }, radii: [1.0, 1.0, 1.0] });
