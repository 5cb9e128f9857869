// expect: line 2: medium albedo = 1.5 is out of range; allowed: 0 to 1
medium(#{sigma_t: 10.0, albedo: 1.5});
