// expect: line 2: eval
let x = eval("40 + 2");
