// expect: line 2: memory
grid(60000, 60000, 60000);
