// expect: line 4: automaton steps; at most 1000000
grid(8, 8, 8);
automaton_rate(10000);
frames(1000000);
frame_rate(1);
