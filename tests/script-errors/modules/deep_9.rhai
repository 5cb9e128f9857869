// The end of the chain of nested imports (import_too_deep.rhai).
fn f() { 9 }
