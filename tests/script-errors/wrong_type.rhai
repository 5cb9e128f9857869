// expect: line 3: medium sigma_t must be a number, got "thick" (string)
// sigma_t is a number per world unit.
medium(#{sigma_t: "thick", albedo: 0.9});
