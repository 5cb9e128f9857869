// expect: line 3: names one file but the scene has 10 frames
frames(10);
output("out/still.png");
