// Link 6 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_7" as next;
fn f() { 6 }
