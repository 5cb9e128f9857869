// expect: line 2: camera target equals its origin
camera(#{origin: [1, 2, 3], target: [1, 2, 3]});
