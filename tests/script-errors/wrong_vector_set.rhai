// set: sun_dir=1,2
// expect: line 3: is not 3 numbers written x,y,z
let d = param("sun_dir", [0.0, 0.0, 1.0]);
