// Link 7 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_8" as next;
fn f() { 7 }
