//! The final name of a finished recording, never given over a file that appeared
//! meanwhile.

use anyhow::{Context, Result};
use std::path::Path;

/// Gives the finished `part` its final name `out`. Unless `replace` (`--force`), never
/// over a file that appeared at `out` meanwhile (another recorder, a recover, a copy):
/// an atomic rename that refuses an existing target (`RENAME_NOREPLACE`); where the
/// file system has none, a hard link, which fails on an existing target too; where it
/// has neither (FAT, some FUSE), a rename after a last check.
pub fn move_into_place(part: &Path, out: &Path, replace: bool) -> Result<()> {
    let named = || format!("cannot name {} {}", part.display(), out.display());
    if replace {
        return std::fs::rename(part, out).with_context(named);
    }
    let exists = || anyhow::anyhow!("{} appeared meanwhile; not replacing it", out.display());
    match rename_noreplace(part, out) {
        Ok(()) => return Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => return Err(exists()),
        Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS)) => {}
        Err(e) => return Err(e).with_context(named),
    }
    match std::fs::hard_link(part, out) {
        Ok(()) => std::fs::remove_file(part).with_context(|| {
            format!(
                "{} is in place; cannot remove {}",
                out.display(),
                part.display()
            )
        }),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Err(exists()),
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::PermissionDenied | std::io::ErrorKind::Unsupported
            ) =>
        {
            if out.exists() {
                return Err(exists());
            }
            std::fs::rename(part, out).with_context(named)
        }
        Err(e) => Err(e).with_context(named),
    }
}

fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let c = |p: &Path| {
        std::ffi::CString::new(p.as_os_str().as_bytes())
            .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))
    };
    let (f, t) = (c(from)?, c(to)?);
    // SAFETY: two valid NUL-terminated paths; renameat2 reads them and nothing else.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            f.as_ptr(),
            libc::AT_FDCWD,
            t.as_ptr(),
            libc::RENAME_NOREPLACE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_final_name_never_replaces_a_file_unless_told_to() {
        let dir = std::env::temp_dir().join(format!("sg-move-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (part, out) = (dir.join("r.mcap.part"), dir.join("r.mcap"));
        std::fs::write(&part, b"new").unwrap();
        move_into_place(&part, &out, false).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"new");
        assert!(!part.exists());
        // A file that appeared at OUT meanwhile is kept, and so is the finished part.
        std::fs::write(&part, b"newer").unwrap();
        let e = format!("{:#}", move_into_place(&part, &out, false).unwrap_err());
        assert!(e.contains("appeared meanwhile"), "{e}");
        assert_eq!(std::fs::read(&out).unwrap(), b"new");
        assert_eq!(std::fs::read(&part).unwrap(), b"newer");
        // --force: replaced.
        move_into_place(&part, &out, true).unwrap();
        assert_eq!(std::fs::read(&out).unwrap(), b"newer");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
