// expect: line 4: grew beyond what the sandbox allows
let s = "cloud";
loop {
    s += s;
}
