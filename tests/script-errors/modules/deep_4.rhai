// Link 4 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_5" as next;
fn f() { 4 }
