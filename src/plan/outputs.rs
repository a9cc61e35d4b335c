//! Output directories checked before any work (output files are checked by
//! [`crate::io::check_outputs`]): a command that would fail to write at the
//! end (a missing folder, a file where the directory goes) is refused at the
//! start, before its journal exists or a unit runs, so a refused run leaves
//! nothing behind. Missing parent folders are never created: a mistyped
//! `-o /nonexist/job` is an error, not a new folder at the filesystem root.

use crate::error::{Error, Result};
use crate::io::check_parent;
use std::path::Path;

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
    use std::path::PathBuf;

    #[test]
    fn outputs_need_an_existing_folder_a_file_name_and_their_own_path() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path();
        std::fs::create_dir(p.join("sub")).unwrap();
        let f = |s: &str| p.join(s);
        crate::io::check_outputs(&[("--output", &f("a.json")), ("--plot", &f("sub/a.png"))]).unwrap();
        let cases: [(&[(&str, PathBuf)], &str); 4] = [
            (&[("--output", f("nodir/a.json"))], "does not exist"),
            (&[("--output", f("sub"))], "is a directory"),
            (&[("--output", f("a.json")), ("--plot", f("sub/../a.json"))], "--output and --plot name the same file"),
            (&[("--plot", f("a.json/x.png"))], "does not exist"),
        ];
        for (outs, needle) in cases {
            let outs: Vec<(&str, &Path)> = outs.iter().map(|(k, v)| (*k, v.as_path())).collect();
            let e = crate::io::check_outputs(&outs).unwrap_err().to_string();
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
