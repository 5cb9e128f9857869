// Link 8 of a chain of nested imports (import_too_deep.rhai).
import "modules/deep_9" as next;
fn f() { 8 }
