// expect: line 3: functions nest deeper than
fn down(n) { down(n + 1) }
down(0);
