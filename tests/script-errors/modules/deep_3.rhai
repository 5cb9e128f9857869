// Link 3 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_4" as next;
fn f() { 3 }
