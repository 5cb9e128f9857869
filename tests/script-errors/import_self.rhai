// expect: line 3: import cycle: import_self -> import_self
// A scene that imports itself (it used to recurse until the stack overflowed).
import "import_self" as me;
grid(8, 8, 8);
