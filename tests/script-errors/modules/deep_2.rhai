// Link 2 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_3" as next;
fn f() { 2 }
