// expect: line 4: output pattern 'f_####.png' has an extension
// With format "both" it gave f_0000.png.png and f_0000.png.exr.
grid(4, 4, 4);
output(#{ dir: "out", pattern: "f_####.png", format: "both" });
