//! One error type for every user-facing failure: a message, where it happened, and what to do.

use std::fmt;
use std::path::Path;

/// Where an error happened: a file, and for scripts a line and column.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Location {
    pub file: String,
    pub line: Option<u32>,
    pub column: Option<u32>,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(l) = self.line {
            write!(f, ":{l}")?;
            if let Some(c) = self.column {
                write!(f, ":{c}")?;
            }
        }
        Ok(())
    }
}

/// A failure the user can act on. Never a panic: every fallible public function returns this.
#[derive(Debug, Clone, PartialEq)]
pub struct Error {
    pub message: String,
    pub location: Option<Location>,
    /// What the user can do about it.
    pub help: Option<String>,
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn new(message: impl Into<String>) -> Self {
        Error { message: message.into(), location: None, help: None }
    }

    /// Attach a file (keeps an existing, more precise location).
    pub fn in_file(mut self, path: impl AsRef<Path>) -> Self {
        if self.location.is_none() {
            self.location =
                Some(Location { file: path.as_ref().display().to_string(), line: None, column: None });
        }
        self
    }

    pub fn at(mut self, location: Location) -> Self {
        self.location = Some(location);
        self
    }

    pub fn with_help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }

    /// Prefix the message with context, e.g. the plug-in or option being processed.
    pub fn context(mut self, what: impl fmt::Display) -> Self {
        self.message = format!("{what}: {}", self.message);
        self
    }

    /// An I/O failure on `path`, with the operation that failed.
    pub fn io(op: &str, path: impl AsRef<Path>, err: std::io::Error) -> Self {
        let p = path.as_ref();
        let help = match err.kind() {
            std::io::ErrorKind::NotFound => "check the path; it does not exist",
            std::io::ErrorKind::PermissionDenied => "check the permissions of the file or folder",
            _ => "check the path, free disk space and permissions",
        };
        Error::new(format!("cannot {op} '{}': {err}", p.display())).in_file(p).with_help(help)
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(loc) = &self.location {
            write!(f, "{loc}: ")?;
        }
        write!(f, "error: {}", self.message)?;
        if let Some(h) = &self.help {
            write!(f, "\n  help: {h}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Error {}

/// `bail!(...)`-style helper: `return Err(err!("..."))`.
#[macro_export]
macro_rules! err {
    ($($t:tt)*) => { $crate::Error::new(format!($($t)*)) };
}
