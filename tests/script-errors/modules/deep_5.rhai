// Link 5 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_6" as next;
fn f() { 5 }
