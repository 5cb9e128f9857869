// expect: line 2: unknown kernel 'blurry'
kernel("blurry");
