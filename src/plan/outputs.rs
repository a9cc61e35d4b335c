//! Output paths checked before any work: a command that would fail to write
//! its output at the end (a missing folder, a directory where the file goes,
//! two outputs on one path) is refused at the start, before its journal
//! exists or a unit runs, so a refused run leaves nothing behind. Missing
//! folders are never created: a mistyped `-o /nonexist/p.json` is an error,
//! as it is for every other command, not a new folder at the filesystem root.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The folder `path` goes into (`.` for a bare file name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Refuse `path` (given with `flag`) unless its parent folder exists.
pub fn check_parent(flag: &str, path: &Path) -> Result<()> {
    let parent = parent_of(path);
    if !parent.is_dir() {
        // The system's words too, as segment and simulate report it.
        let why = if parent.exists() { "is not a folder (Not a directory)" } else { "does not exist (No such file or directory); create it first" };
        return Err(Error::Usage(format!("{}: {flag}: the folder {} {why}", path.display(), parent.display())));
    }
    Ok(())
}

/// Where a path points, for comparing two outputs: its existing parent
/// resolved (symbolic links, `.`, `..`) joined to its file name.
fn resolved(path: &Path) -> PathBuf {
    let parent = parent_of(path);
    let parent = std::fs::canonicalize(&parent).unwrap_or(parent);
    match path.file_name() {
        Some(n) => parent.join(n),
        None => parent,
    }
}

/// Refuse output files that cannot be written: each (flag, path) needs an
/// existing parent folder, must name a file (not a directory), and no two
/// may be the same file.
pub fn check_files(outputs: &[(&str, &Path)]) -> Result<()> {
    for (i, &(flag, path)) in outputs.iter().enumerate() {
        if path.file_name().is_none() {
            return Err(Error::Usage(format!("{}: {flag}: not a file path", path.display())));
        }
        check_parent(flag, path)?;
        if path.is_dir() {
            return Err(Error::Usage(format!("{}: {flag}: is a directory; give a file path", path.display())));
        }
        if let Some(&(other, _)) = outputs[..i].iter().find(|(_, p)| resolved(p) == resolved(path)) {
            return Err(Error::Usage(format!("{}: {other} and {flag} name the same file; give each its own", path.display())));
        }
    }
    Ok(())
}

/// Refuse an output directory (given with `flag`) that cannot be created: its
/// parent folder must exist, and the path must not be a file.
pub fn check_dir(flag: &str, dir: &Path) -> Result<()> {
    if dir.file_name().is_none() && !dir.is_dir() {
        return Err(Error::Usage(format!("{}: {flag}: not a directory path", dir.display())));
    }
    check_parent(flag, dir)?;
    if dir.exists() && !dir.is_dir() {
        return Err(Error::Usage(format!("{}: {flag}: exists and is not a directory", dir.display())));
    }
    Ok(())
}

/// Create the output directory `dir` if absent (its parent must exist: it is
/// not created).
pub fn create_dir(flag: &str, dir: &Path) -> Result<()> {
    check_dir(flag, dir)?;
    match std::fs::create_dir(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && dir.is_dir() => Ok(()),
        Err(source) => Err(Error::Io { path: dir.to_path_buf(), source }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_need_an_existing_folder_a_file_name_and_their_own_path() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path();
        std::fs::create_dir(p.join("sub")).unwrap();
        let f = |s: &str| p.join(s);
        check_files(&[("--output", &f("a.json")), ("--plot", &f("sub/a.png"))]).unwrap();
        let cases: [(&[(&str, PathBuf)], &str); 4] = [
            (&[("--output", f("nodir/a.json"))], "does not exist"),
            (&[("--output", f("sub"))], "is a directory"),
            (&[("--output", f("a.json")), ("--plot", f("sub/../a.json"))], "--output and --plot name the same file"),
            (&[("--plot", f("a.json/x.png"))], "does not exist"),
        ];
        for (outs, needle) in cases {
            let outs: Vec<(&str, &Path)> = outs.iter().map(|(k, v)| (*k, v.as_path())).collect();
            let e = check_files(&outs).unwrap_err().to_string();
            assert!(e.contains(needle) && !e.contains('\n'), "{outs:?}: {e}");
        }
        assert!(!f("nodir").exists(), "a check created a folder");
        // A directory output may be created, but not its missing parent.
        create_dir("--output", &f("out")).unwrap();
        create_dir("--output", &f("out")).unwrap();
        let e = create_dir("--output", &f("nodir/out")).unwrap_err().to_string();
        assert!(e.contains("nodir") && e.contains("does not exist"), "{e}");
        assert!(!f("nodir").exists());
        std::fs::write(f("file"), b"x").unwrap();
        assert!(check_dir("--output", &f("file")).unwrap_err().to_string().contains("not a directory"));
    }
}
