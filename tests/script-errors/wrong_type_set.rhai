// set: sigma_t=abc
// expect: line 4: --set sigma_t=abc: 'abc' is not a finite number
// --set values are parsed to the type of the default.
let s = param("sigma_t", 20.0);
