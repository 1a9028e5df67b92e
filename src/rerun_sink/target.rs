//! `--rerun spawn | connect[=URL] | save=PATH`: parsing, printing, and the
//! checks made before any work.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::link::proxy_uri;
use super::DEFAULT_URL;
use crate::error::{Error, Result};

/// Where `--rerun` sends the stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RerunTarget {
    /// Start a viewer (`rerun` on PATH), or reuse one on the default port.
    Spawn,
    /// Stream to a running viewer or server at this gRPC URL
    /// (`rerun+http://HOST:PORT/proxy`, default [`DEFAULT_URL`]).
    Connect(String),
    /// Record to an `.rrd` file, written atomically.
    Save(PathBuf),
}

impl FromStr for RerunTarget {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        const EXPECTED: &str = "expected spawn, connect, connect=URL or save=PATH";
        let (head, value) = match s.split_once('=') {
            Some((h, v)) => (h, Some(v)),
            None => (s, None),
        };
        match (head, value) {
            ("spawn", None) => Ok(RerunTarget::Spawn),
            ("spawn", Some(_)) => Err(Error::invalid("--rerun", "spawn takes no value")),
            ("connect", None) => Ok(RerunTarget::Connect(DEFAULT_URL.to_string())),
            ("connect", Some(url)) => {
                proxy_uri(url)?;
                Ok(RerunTarget::Connect(url.to_string()))
            }
            ("save", Some(path)) if !path.is_empty() => Ok(RerunTarget::Save(PathBuf::from(path))),
            ("save", _) => Err(Error::invalid("--rerun", "save needs a path: save=PATH")),
            _ => Err(Error::invalid("--rerun", format!("'{s}': {EXPECTED}"))),
        }
    }
}

impl fmt::Display for RerunTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RerunTarget::Spawn => write!(f, "spawn"),
            RerunTarget::Connect(url) => write!(f, "connect={url}"),
            RerunTarget::Save(path) => write!(f, "save={}", path.display()),
        }
    }
}

impl RerunTarget {
    /// Fails early, before any work, if the stream could not be delivered for
    /// a reason the user must fix: a save path that is a directory, or whose
    /// directory does not exist or does not accept a new file. (A viewer that
    /// is not there is only warned about, by [`open`].)
    pub fn check(&self) -> Result<()> {
        match self {
            RerunTarget::Save(path) => crate::report::check_writable_as(path, "--rerun save path"),
            _ => Ok(()),
        }
    }
}

/// A temporary file next to `path`, deleted unless persisted.
pub(super) fn reserve_temp(path: &Path) -> std::io::Result<tempfile::TempPath> {
    let dir = crate::report::parent_dir(path);
    let stem = path
        .file_name()
        .map_or_else(|| "recording".into(), |n| n.to_string_lossy());
    Ok(tempfile::Builder::new()
        .prefix(&format!(".{stem}."))
        .suffix(".part")
        .tempfile_in(dir)?
        .into_temp_path())
}
