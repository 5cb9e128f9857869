// expect: line 5: grew beyond what the sandbox allows
// Arrays are capped; this one would grow forever.
let a = [];
for i in 0..100000000 {
    a.push(i);
}
