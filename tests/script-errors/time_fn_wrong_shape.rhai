// expect: line 3: humidity_source center at t = 0 must have 3 numbers
grid(16, 16, 8);
humidity_source(#{center: |t| [t, 0], radii: [4, 4, 2], strength: 0.1});
