// expect: line 3: ambient color component 1e30 is above 1000000
grid(8, 8, 8);
ambient(#{ radiance: 1.0, color: [1e30, 1.0, 1.0] });
