// expect: line 2: cannot import '../outside'
import "../outside" as o;
