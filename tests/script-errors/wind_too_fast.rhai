// expect: line 5: wind speed 6.667e29 cells per step
grid(8, 8, 8);
bbox(0, 0, 0, 1, 1, 1);
cloud_source(#{ center: [0.5, 0.5, 0.5], radii: [0.3, 0.3, 0.2] });
wind(#{ direction: [1, 0], speed: 1e30 });
