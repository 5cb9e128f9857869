// expect: line 3: syntax error
// A missing comma between arguments.
grid(64, 64 32);
