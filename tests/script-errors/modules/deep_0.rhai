// Link 0 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_1" as next;
fn f() { 0 }
