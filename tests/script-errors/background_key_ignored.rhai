// expect: line 4: background zenith applies to sky: "gradient", not the ambient sky
// The zenith colour of a gradient sky, given to the default ambient sky, used to be ignored.
grid(8, 8, 8);
background(#{ zenith: [0.2, 0.3, 0.8] });
