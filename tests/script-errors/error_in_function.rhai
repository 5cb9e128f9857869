// expect: line 4: unknown light 'glow'
// The location is where the bad value is, inside the function.
fn look() {
    light("glow");
}
look();
