// Link 1 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_2" as next;
fn f() { 1 }
