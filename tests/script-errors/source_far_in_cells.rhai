// expect: line 5: ellipsoid centre
// Fine in world units, 4e30 cells away in a box 1e-30 wide: caught by `check`, with the line.
grid(8, 8, 8);
bbox(0, 0, 0, 1e-30, 1e-30, 1e-30);
cloud_source(#{ center: [0.0, 0.0, 0.5], radii: [0.5, 0.5, 0.3], humidity: 0.05, activation: 0.002, extinction: 0.05 });
