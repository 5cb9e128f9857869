// expect: line 3: script stopped: no clouds today
let sky = "clear";
if sky == "clear" { throw "no clouds today"; }
