//! Turning Rhai's errors into nimbus errors that name the script's file, line and column, the
//! offending value and what is allowed.

use crate::sandbox;
use nimbus_core::{Error, Location};
use rhai::{EvalAltResult, NativeCallContext, ParseError, Position};

/// A nimbus error raised by a scene-API function, carried through Rhai as a runtime error value.
#[derive(Debug, Clone)]
pub struct ScriptError(pub Error);

pub type RhaiResult<T> = Result<T, Box<EvalAltResult>>;

/// Location of a Rhai position in `file`.
pub fn location(file: &str, pos: Position) -> Location {
    Location {
        file: file.to_string(),
        line: pos.line().map(|l| l as u32),
        column: pos.position().map(|c| c as u32),
    }
}

/// Where a native API function was called from.
pub fn call_site(ctx: &NativeCallContext, main_file: &str) -> Location {
    let file = ctx.call_source().filter(|s| !s.is_empty()).unwrap_or(main_file);
    location(file, ctx.call_position())
}

/// Raise `e` from a native API function at its call site.
pub fn raise(ctx: &NativeCallContext, main_file: &str, e: Error) -> Box<EvalAltResult> {
    let loc = call_site(ctx, main_file);
    let e = if e.location.is_none() { e.at(loc) } else { e };
    Box::new(EvalAltResult::ErrorRuntime(rhai::Dynamic::from(ScriptError(e)), ctx.call_position()))
}

/// A syntax error.
pub fn from_parse(file: &str, e: &ParseError) -> Error {
    let ParseError(kind, pos) = e;
    Error::new(format!("syntax error: {kind}"))
        .at(location(file, *pos))
        .with_help("see docs/script.md for the scene API and https://rhai.rs/book for the language")
}

/// A Rhai evaluation error, unwrapped to where it really happened.
pub fn from_eval(file: &str, e: &EvalAltResult) -> Error {
    let mut file = file.to_string();
    let mut e = e;
    // Errors inside script functions and imported modules are wrapped; the innermost one has the
    // real position, in the source of the function or module it happened in.
    loop {
        match e {
            EvalAltResult::ErrorInFunctionCall(_, src, inner, _) => {
                if !src.is_empty() {
                    file = src.clone();
                }
                e = inner;
            }
            EvalAltResult::ErrorInModule(path, inner, _) => {
                if !path.is_empty() {
                    file = path.clone();
                }
                e = inner;
            }
            _ => break,
        }
    }
    if let EvalAltResult::ErrorRuntime(v, pos) = e {
        if let Some(ScriptError(err)) = v.clone().try_cast::<ScriptError>() {
            let mut err = err;
            if err.location.is_none() {
                err = err.at(location(&file, *pos));
            }
            return err;
        }
    }
    let pos = e.position();
    let here = location(&file, pos);
    let (msg, help): (String, String) = match e {
        EvalAltResult::ErrorParsing(kind, _) => (
            format!("syntax error: {kind}"),
            "see docs/script.md for the scene API and https://rhai.rs/book for the language".into(),
        ),
        EvalAltResult::ErrorTooManyOperations(_) => (
            format!("the script ran more than {} operations and was stopped", sandbox::MAX_OPERATIONS),
            "look for a loop that never ends; scenes must finish building quickly".into(),
        ),
        EvalAltResult::ErrorStackOverflow(_) => (
            format!("functions nest deeper than {} calls", sandbox::MAX_CALL_LEVELS),
            "look for a function that calls itself without stopping".into(),
        ),
        EvalAltResult::ErrorDataTooLarge(what, _) => (
            format!("{what} grew beyond what the sandbox allows"),
            format!(
                "scripts may hold arrays of at most {} elements, maps of {} and strings of {} characters",
                sandbox::MAX_ARRAY,
                sandbox::MAX_MAP,
                sandbox::MAX_STRING
            ),
        ),
        EvalAltResult::ErrorTerminated(token, _) if token.is::<sandbox::MemoryExceeded>() => (
            format!(
                "the script's data grew past {} MiB of memory and it was stopped",
                sandbox::MAX_SCRIPT_MEMORY >> 20
            ),
            format!(
                "look for a loop that keeps adding to a map or string; scripts may hold maps of at most {} entries and strings of {} characters",
                sandbox::MAX_MAP,
                sandbox::MAX_STRING
            ),
        ),
        EvalAltResult::ErrorDataRace(..) => (
            "a closure reached a captured variable that is in use: most likely the closure calls itself through it".into(),
            "Rhai closures cannot call themselves; write a named function (fn f(t) { ... f(t - 1) ... }) and pass Fn(\"f\") or |t| f(t)".into(),
        ),
        EvalAltResult::ErrorTooManyModules(_) => (
            format!("more than {} modules imported", sandbox::MAX_MODULES),
            "look for modules that import each other".into(),
        ),
        EvalAltResult::ErrorFunctionNotFound(sig, _) => {
            let name = sig.split(['(', ' ']).next().unwrap_or(sig);
            let args = sig.get(name.len()..).unwrap_or("").trim();
            match crate::api::usage(name) {
                // Rhai names closures `anon$<hash>`: the user wrote `|x| ...`, not that name.
                None if name.starts_with("anon$") => (
                    format!("a closure was called with arguments {args} it does not take"),
                    "check how many parameters the closure declares (|t| takes one, |t, z| two) against how it is called".into(),
                ),
                Some(u) => (format!("wrong arguments in {sig}"), format!("call it as {u}")),
                None => (format!("unknown function {sig}"), "see docs/script.md for the scene API".into()),
            }
        }
        EvalAltResult::ErrorModuleNotFound(m, _) => (
            format!("module '{m}' not found"),
            "modules are looked up beside the script and in scripts/lib/ (name them without .rhai)".into(),
        ),
        EvalAltResult::ErrorVariableNotFound(v, _) => {
            (format!("unknown variable '{v}'"), "declare it with `let` first, or check the spelling".into())
        }
        EvalAltResult::ErrorRuntime(v, _) => {
            (format!("script stopped: {v}"), "the script threw this error itself".into())
        }
        other => {
            let mut m = other.to_string();
            if let Some(i) = m.rfind(" (line ") {
                m.truncate(i);
            }
            (m, "see docs/script.md".into())
        }
    };
    Error::new(msg).at(here).with_help(help)
}
