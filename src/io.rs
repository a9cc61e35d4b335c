//! File I/O shared by every stage: reading JSON/TOML with errors that name the
//! file, and atomic writes (temporary file in the same directory, then rename),
//! so an existing output is never left half-written.

use crate::error::{Error, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Read a whole file, naming it in the error.
pub fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Read and deserialize a JSON file. Syntax errors, unknown fields and wrong
/// types become one-line `Parse` errors naming the file, line and column.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = read_bytes(path)?;
    serde_json::from_slice(&bytes).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        msg: format!("invalid JSON: {e}{}", json_hint(&bytes, &e)),
    })
}

/// A hint for the most common reason a hand-made or exported JSON file fails:
/// NaN and infinities (which Python's `json` writes) are not JSON numbers, and
/// serde_json only says "expected value" there.
fn json_hint(bytes: &[u8], e: &serde_json::Error) -> &'static str {
    if e.line() == 0 {
        return "";
    }
    let Some(line) = bytes.split(|&b| b == b'\n').nth(e.line() - 1) else {
        return "";
    };
    // serde_json's column is 1-based and points at the offending character.
    let rest = &line[e.column().saturating_sub(1).min(line.len())..];
    let rest = rest.strip_prefix(b"-").unwrap_or(rest);
    if rest.starts_with(b"NaN") || rest.starts_with(b"nan") {
        " (NaN is not a JSON number; every value must be finite)"
    } else if rest.starts_with(b"Infinity") || rest.starts_with(b"inf") {
        " (infinity is not a JSON number; every value must be finite)"
    } else {
        ""
    }
}

/// Read and deserialize a TOML file.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = read_bytes(path)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| Error::Parse {
        path: path.to_path_buf(),
        msg: "not UTF-8 text".into(),
    })?;
    toml::from_str(text).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        msg: format!("invalid TOML: {}", one_line(&e.to_string())),
    })
}

/// Collapse a multi-line message (TOML errors draw a caret diagram) into one line.
pub fn one_line(s: &str) -> String {
    // A lone carriage return (a file with old Mac line ends quoted back in an
    // error) breaks a line on a terminal just as a newline does.
    s.split(['\n', '\r'])
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('|') && !l.chars().all(|c| c == '^' || c == ' '))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Serialize `value` as pretty JSON (with a trailing newline) and write it atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    write_atomic(path, &json_bytes(path, value)?)
}

/// Pretty JSON bytes (with a trailing newline) of `value`, for [`write_files`].
pub fn json_bytes<T: Serialize>(path: &Path, value: &T) -> Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        msg: format!("cannot serialize: {e}"),
    })?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// Write `bytes` to `path` atomically: a temporary file beside it, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_files(&[(path, bytes)])
}

/// The temporary file beside `path` that [`write_files`] stages it in.
fn staging_path(path: &Path) -> Result<PathBuf> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::Usage(format!("{}: not a file path", path.display())))?;
    Ok(dir.join(format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id())))
}

/// The folder `path` goes into (`.` for a bare file name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Refuse `path` (given with `flag`) unless its parent folder exists:
/// missing folders are never created.
pub fn check_parent(flag: &str, path: &Path) -> Result<()> {
    let parent = parent_of(path);
    if !parent.is_dir() {
        // The system's words too, as a failed write would report it.
        let why = if parent.exists() { "is not a folder (Not a directory)" } else { "does not exist (No such file or directory); create it first" };
        return Err(Error::Usage(format!("{}: {flag}: the folder {} {why}", path.display(), parent.display())));
    }
    Ok(())
}

/// Refuse output paths that cannot all be written: a path with no file
/// name, one whose folder does not exist, an existing directory, or two
/// outputs naming the same file (the second would overwrite the first).
/// `outputs` pairs each path with the flag that named it, so the error says
/// which. Commands call this before any work, and [`write_files`] checks the
/// same again before it stages anything.
pub fn check_outputs(outputs: &[(&str, &Path)]) -> Result<()> {
    let mut seen: Vec<(&str, PathBuf)> = Vec::with_capacity(outputs.len());
    for &(flag, path) in outputs {
        if path.file_name().is_none() {
            return Err(Error::Usage(format!("{}: {flag}: not a file path", path.display())));
        }
        check_parent(flag, path)?;
        if path.is_dir() {
            return Err(Error::Usage(format!("{}: {flag}: is a directory; give a file path", path.display())));
        }
        let key = same_file_key(path);
        if let Some((other, _)) = seen.iter().find(|(_, k)| *k == key) {
            let who = if *other == flag { "two outputs".to_string() } else { format!("{other} and {flag}") };
            return Err(Error::Usage(format!("{}: {who} name the same file; give each output its own path", path.display())));
        }
        seen.push((flag, key));
    }
    Ok(())
}

/// A path's folder (resolved where it exists: links, `.`, `..`) joined with
/// its file name, so `a.json` and `./a.json` compare equal.
fn same_file_key(path: &Path) -> PathBuf {
    let dir = parent_of(path);
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    match path.file_name() {
        Some(n) => dir.join(n),
        None => path.to_path_buf(),
    }
}

/// Write several outputs of one command as a group, all or nothing: every
/// file is first staged in a temporary file beside its target (created,
/// written, fsynced), and only when all are staged are they renamed into
/// place. A command whose second output cannot be written (missing
/// directory, a directory in the way, no permission, full disk) thus leaves
/// every existing file as it was and no new one behind. Before the renames
/// each existing target is hard-linked to a backup beside it, so should a
/// rename still fail after another succeeded, the files already replaced
/// get their old content back (and new ones are removed).
pub fn write_files(files: &[(&Path, &[u8])]) -> Result<()> {
    let named: Vec<(&str, &Path)> = files.iter().map(|(p, _)| ("the output", *p)).collect();
    check_outputs(&named)?;
    let mut staged: Vec<PathBuf> = Vec::with_capacity(files.len());
    let cleanup = |staged: &[PathBuf]| {
        for t in staged {
            let _ = std::fs::remove_file(t);
        }
    };
    for (path, bytes) in files {
        let tmp = match staging_path(path) {
            Ok(t) => t,
            Err(e) => {
                cleanup(&staged);
                return Err(e);
            }
        };
        if let Err(source) = stage(&tmp, bytes) {
            let _ = std::fs::remove_file(&tmp);
            cleanup(&staged);
            return Err(Error::Io { path: path.to_path_buf(), source });
        }
        staged.push(tmp);
    }
    // Backups of the targets that exist, for the (rare) failure of a rename
    // after an earlier one succeeded. Only groups need them.
    let mut backups: Vec<Option<PathBuf>> = Vec::with_capacity(files.len());
    for ((path, _), tmp) in files.iter().zip(&staged) {
        let b = if files.len() > 1 && path.is_file() {
            let b = tmp.with_extension("bak");
            let _ = std::fs::remove_file(&b);
            std::fs::hard_link(path, &b).ok().map(|()| b)
        } else {
            None
        };
        backups.push(b);
    }
    let drop_backups = |backups: &[Option<PathBuf>]| {
        for b in backups.iter().flatten() {
            let _ = std::fs::remove_file(b);
        }
    };
    for (k, ((path, _), tmp)) in files.iter().zip(&staged).enumerate() {
        if let Err(source) = std::fs::rename(tmp, path) {
            cleanup(&staged[k..]);
            for ((done, _), backup) in files[..k].iter().zip(&backups) {
                match backup {
                    Some(b) => {
                        let _ = std::fs::rename(b, done);
                    }
                    None => {
                        let _ = std::fs::remove_file(done);
                    }
                }
            }
            drop_backups(&backups);
            return Err(Error::Io { path: path.to_path_buf(), source });
        }
    }
    drop_backups(&backups);
    Ok(())
}

/// A float for an error message: plain from 1e-4 up to a million (`0.001`,
/// `250`), in exponent form otherwise (`1e8`, `1e308`, not 309 digits).
pub fn num(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 || !v.is_finite() || (1e-4..1e6).contains(&a) {
        return format!("{v}");
    }
    // Seven significant digits, trailing zeros dropped: 8e300, not
    // 7.999999999999999e300.
    let s = format!("{v:.6e}");
    let (mantissa, exp) = s.split_once('e').unwrap_or((&s, "0"));
    let mantissa = if mantissa.contains('.') { mantissa.trim_end_matches('0').trim_end_matches('.') } else { mantissa };
    format!("{mantissa}e{exp}")
}

/// Create, write and fsync the staging file `tmp`.
fn stage(tmp: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(tmp)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// Create `path` with `bytes` unless it exists, atomically, when several
/// processes (on this or other hosts sharing the filesystem) may do so at
/// the same moment: the bytes are staged in a temporary file whose name no
/// other process uses (host, process id, time), then hard-linked to `path`,
/// which fails if another process published it first; either way `path` is
/// then whole. On a filesystem without hard links it falls back to a rename.
pub fn write_new(path: &Path, bytes: &[u8]) -> Result<()> {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let host: String = host.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
    let tmp = staging_path(path)?.with_extension(format!("{host}.{nanos}.tmp"));
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    if let Err(e) = stage(&tmp, bytes) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    let linked = match std::fs::hard_link(&tmp, path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(()),
        Err(_) if path.exists() => Ok(()),
        Err(_) => std::fs::rename(&tmp, path),
    };
    let _ = std::fs::remove_file(&tmp);
    linked.map_err(io)
}

/// Default memory limit of one command, bytes: 8 GB, or three quarters of
/// the machine's physical memory where that is less, so a long unattended
/// batch can never push the machine into swap or the OOM killer.
pub fn default_memory_limit() -> u64 {
    const CAP: u64 = 8_000_000_000;
    physical_memory().map_or(CAP, |m| CAP.min(m / 4 * 3))
}

/// Physical memory from `/proc/meminfo` (Linux), bytes.
fn physical_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// A `--max-memory-gb` value as bytes (finite, > 0).
pub fn memory_limit_from_gb(flag: &str, gb: f64) -> Result<u64> {
    if !(gb.is_finite() && gb > 0.0 && gb <= 1.0e6) {
        return Err(Error::invalid("", flag, gb, "must be in (0, 1000000] GB"));
    }
    Ok((gb * 1e9) as u64)
}

/// Create a directory (and parents), naming it in the error.
pub fn create_dir(path: &Path) -> Result<()> {
    std::fs::create_dir_all(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_write_replaces_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_json(&p, &serde_json::json!({"x": 1})).unwrap();
        write_json(&p, &serde_json::json!({"x": 2})).unwrap();
        let v: serde_json::Value = read_json(&p).unwrap();
        assert_eq!(v["x"], 2);
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
    }

    #[test]
    fn write_into_missing_dir_fails_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nope").join("a.json");
        let e = write_json(&p, &1).unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }

    #[test]
    fn a_group_with_an_unwritable_member_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.json");
        let bad = dir.path().join("missing").join("b.png");
        let e = write_files(&[(&a, b"1"), (&bad, b"2")]).unwrap_err().to_string();
        assert!(e.contains("b.png"), "{e}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        write_files(&[(&a, b"1"), (&dir.path().join("c"), b"3")]).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"1");
    }

    #[test]
    fn a_failing_member_leaves_existing_files_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.json");
        std::fs::write(&a, b"ORIGINAL").unwrap();
        let sub = dir.path().join("somedir");
        std::fs::create_dir(&sub).unwrap();
        let e = write_files(&[(&a, b"new"), (&sub, b"png")]).unwrap_err().to_string();
        assert!(e.contains("somedir") && e.contains("directory"), "{e}");
        assert_eq!(std::fs::read(&a).unwrap(), b"ORIGINAL");
        // Two outputs naming one file are refused before anything is written.
        let same = dir.path().join("./a.json");
        let e = write_files(&[(&a, b"new"), (&same, b"other")]).unwrap_err().to_string();
        assert!(e.contains("same file"), "{e}");
        assert_eq!(std::fs::read(&a).unwrap(), b"ORIGINAL");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
        // A successful group replaces and leaves no backup or temporary file.
        write_files(&[(&a, b"1"), (&dir.path().join("b"), b"2")]).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), b"1");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
    }

    #[test]
    fn numbers_in_messages_are_compact() {
        assert_eq!(num(1e308), "1e308");
        assert_eq!(num(1e-300), "1e-300");
        assert_eq!(num(0.001), "0.001");
        assert_eq!(num(250.0), "250");
        assert_eq!(num(1e8), "1e8");
        assert_eq!(num(-6.0), "-6");
        assert_eq!(num(f64::NAN), "NaN");
        assert_eq!(num(7.999999999999999e300), "8e300");
        assert_eq!(num(-1.25e-7), "-1.25e-7");
    }

    #[test]
    fn nan_in_json_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("n.json");
        std::fs::write(&p, "{\"x\": [1,\n NaN]}").unwrap();
        let e = read_json::<serde_json::Value>(&p).unwrap_err().to_string();
        assert!(e.contains("NaN is not a JSON number") && e.contains("line 2"), "{e}");
        std::fs::write(&p, "{\"x\": -Infinity}").unwrap();
        let e = read_json::<serde_json::Value>(&p).unwrap_err().to_string();
        assert!(e.contains("infinity is not a JSON number"), "{e}");
    }

    #[test]
    fn one_line_strips_caret_diagrams() {
        let s = "TOML parse error at line 1, column 3\n  |\n1 | a = \n  |   ^\nexpected value\n";
        let l = one_line(s);
        assert!(!l.contains('\n'));
        assert!(l.contains("expected value"), "{l}");
        assert_eq!(one_line("a\rb\r\nc"), "a b c");
    }
}
