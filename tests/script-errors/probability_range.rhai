// expect: line 2: activation_source strength = 2 is out of range; allowed: 0 to 1
activation_source(#{center: [8, 8, 4], radii: [4, 4, 2], strength: 2});
