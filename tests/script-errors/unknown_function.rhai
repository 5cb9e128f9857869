// expect: line 2: unknown function grdi
grdi(64, 64, 32);
