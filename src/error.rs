//! The library's one error type. Every variant renders as a single line that
//! names the file (where there is one) and the problem, so the binary can print
//! it as is and exit with code 2.

use std::path::PathBuf;

/// Errors raised by selfwire's library code.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its content is malformed (JSON/TOML syntax,
    /// unknown fields, wrong types).
    #[error("{path}: {msg}")]
    Parse { path: PathBuf, msg: String },
    /// A value is out of its allowed range. `field` is a dotted path such as
    /// `somata[3].x_um`.
    #[error("{}{field} = {value}: {msg}", prefix(.path))]
    Invalid {
        path: PathBuf,
        field: String,
        value: String,
        msg: String,
    },
    /// An image could not be decoded or is unsupported.
    #[error("{path}: {msg}")]
    Image { path: PathBuf, msg: String },
    /// A run would exceed a resource limit (memory, lattice sites, pixels).
    #[error("{what}: needs {needed}, limit is {limit} ({hint})")]
    Resource {
        what: String,
        needed: String,
        limit: String,
        hint: String,
    },
    /// Anything else the user must fix (bad argument combination, unknown name).
    #[error("{0}")]
    Usage(String),
    /// Not a failure: a sharded sweep (`--shard K/N`) was handed a unit of
    /// another shard. The sweep runs its own units, then stops with this
    /// marker instead of aggregating (see `plan::run_parallel`).
    #[error("a unit of another shard (this sweep runs one shard of its units; gather them with --resume)")]
    OtherShard,
}

/// `"path: "`, or nothing for a value that came from the command line.
fn prefix(path: &std::path::Path) -> String {
    if path.as_os_str().is_empty() {
        String::new()
    } else {
        format!("{}: ", path.display())
    }
}

/// Shorthand result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// An `Invalid` error for a value that did not come from a file (a CLI flag).
    pub fn invalid(
        path: impl Into<PathBuf>,
        field: impl Into<String>,
        value: impl std::fmt::Display,
        msg: impl Into<String>,
    ) -> Self {
        Error::Invalid {
            path: path.into(),
            field: field.into(),
            value: value.to_string(),
            msg: msg.into(),
        }
    }

    /// Attach a file path to an error that was raised without one.
    pub fn with_path(self, p: &std::path::Path) -> Self {
        match self {
            Error::Invalid {
                path,
                field,
                value,
                msg,
            } if path.as_os_str().is_empty() => Error::Invalid {
                path: p.to_path_buf(),
                field,
                value,
                msg,
            },
            Error::Parse { path, msg } if path.as_os_str().is_empty() => Error::Parse {
                path: p.to_path_buf(),
                msg,
            },
            // A resource error names what it measured; the file it came
            // from goes in front, once.
            Error::Resource { what, needed, limit, hint } if !what.starts_with(&*p.to_string_lossy()) => Error::Resource {
                what: format!("{}: {what}", p.display()),
                needed,
                limit,
                hint,
            },
            other => other,
        }
    }
}
