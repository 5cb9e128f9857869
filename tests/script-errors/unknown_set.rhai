// set: sigma=3
// expect: the script declares no parameter 'sigma'
let s = param("sigma_t", 20.0);
medium(#{sigma_t: s});
