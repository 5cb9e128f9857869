// expect: line 2: camera fov = 200 degrees is out of range
camera(#{origin: [0, -5, 1], target: [0, 0, 1], fov: 200});
