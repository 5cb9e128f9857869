// expect: line 5: operations and was stopped
// A runaway script stops with a clear message instead of hanging.
let x = 0;
loop {
    x += 1;
}
