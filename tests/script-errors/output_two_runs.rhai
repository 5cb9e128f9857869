// expect: line 4: output name 'f_##_##' has 2 runs of #
// Read as one run from the first # to the last before: frames named f_00000.
grid(4, 4, 4);
output(#{ dir: "out", pattern: "f_##_##", format: "png" });
