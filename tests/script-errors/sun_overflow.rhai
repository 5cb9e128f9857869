// expect: line 4: sun irradiance × color = 9.000000000000001e38 at t = 0 is above 1e9
// Each value finite, their product overflowed f32: ∞ and NaN pixels, exit 0.
grid(8, 8, 8);
sun(#{ elevation: 30.0, azimuth: 0.0, irradiance: 3.0, color: [3e38, 3e38, 3e38] });
