// expect: line 3: wrong arguments in grid
// grid takes three sizes.
grid(64, 64);
