// expect: line 3: unknown phase 'hg'
// Phase functions are chosen by their registered name.
phase("hg", #{g: 0.5});
