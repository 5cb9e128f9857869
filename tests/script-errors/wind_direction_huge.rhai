// expect: line 5: wind speed
// A direction of [1e308, 1e308] is normalised without overflow (it used to become [0, 0]);
// the speed is what is wrong here.
grid(8, 8, 8);
wind(#{ direction: [1e308, 1e308], speed: 1e30 });
