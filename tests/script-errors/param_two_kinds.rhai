// expect: line 4: param 'size' is declared as a string here but as a number at
grid(8, 8, 8);
let a = param("size", 1.5);
let b = param("size", "large");
