// expect: line 2: grid nx = 0 is out of range; allowed: 1 to 65536
grid(0, 16, 16);
