//! The session lock: an `flock` on the session's folder itself, held exclusively by its
//! recorder for as long as it records.
//!
//! Why the folder and not a `.lock` file or `session.json`: every session folder has itself
//! (a copied or an old folder needs no lock file created in it, and an export has nothing to
//! skip), and `session.json` is replaced by a rename every few seconds, which would leave a lock
//! on its old inode behind. `flock` locks belong to an open file description, so two opens
//! conflict even within one process: the same lock tells this process's store and every other
//! process's that a session is being recorded, and the kernel drops it when the recorder's
//! process dies however it dies (SIGKILL included) — no stale lock to clean up.
//!
//! - The recorder takes it exclusively right after creating its folder ([`SessionLock::new_session`]).
//! - [`is_locked`]: a shared probe (taken and released at once): held by someone = running.
//! - Deleting (an operator's DELETE, the disk budget) takes it exclusively and without waiting
//!   ([`SessionLock::try_exclusive`]) and holds it while deleting: a recorder never starts
//!   writing into a folder being deleted, and a recorded one is never deleted.
//!
//! A local file system is assumed (`flock` on a folder is refused by some network ones: then
//! recording fails to start, it does not run unlocked).

use std::fs::{File, OpenOptions, TryLockError};
use std::io;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::Path;

/// An `flock` held on a session folder; released when dropped.
#[derive(Debug)]
pub struct SessionLock {
    folder: File,
}

/// Opens a folder for locking, refusing a symbolic link (the lock must be on the folder the
/// path names, not on a link's target).
fn open_folder(dir: &Path) -> io::Result<File> {
    OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_DIRECTORY | libc::O_NOFOLLOW)
        .open(dir)
}

impl SessionLock {
    /// The recorder's lock on the folder it has just created. Waits out a probe's momentary
    /// shared lock; fails if the folder was deleted before the lock was taken (another
    /// process's budget can see a folder in the instant between its creation and this lock).
    pub fn new_session(dir: &Path) -> io::Result<SessionLock> {
        let folder = open_folder(dir)?;
        folder.lock()?;
        let lock = SessionLock { folder };
        if lock.deleted()? {
            return Err(io::Error::new(
                io::ErrorKind::NotFound,
                "the new session folder was deleted as it was created",
            ));
        }
        Ok(lock)
    }

    /// The exclusive lock, if nobody holds the folder's lock (`None` if someone does).
    pub fn try_exclusive(dir: &Path) -> io::Result<Option<SessionLock>> {
        let folder = open_folder(dir)?;
        match folder.try_lock() {
            Ok(()) => Ok(Some(SessionLock { folder })),
            Err(TryLockError::WouldBlock) => Ok(None),
            Err(TryLockError::Error(e)) => Err(e),
        }
    }

    /// Has the locked folder been removed (by someone who ignored the lock)?
    pub fn deleted(&self) -> io::Result<bool> {
        Ok(self.folder.metadata()?.nlink() == 0)
    }
}

/// Is the folder's lock held (by a recorder in this or any other process)? A folder that
/// cannot be opened is not.
pub fn is_locked(dir: &Path) -> bool {
    let Ok(folder) = open_folder(dir) else {
        return false;
    };
    matches!(folder.try_lock_shared(), Err(TryLockError::WouldBlock))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lock_conflicts_across_opens_and_ends_with_its_holder() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("s");
        std::fs::create_dir(&dir).unwrap();
        assert!(!is_locked(&dir));
        let held = SessionLock::new_session(&dir).unwrap();
        assert!(is_locked(&dir), "a second open sees the lock");
        assert!(SessionLock::try_exclusive(&dir).unwrap().is_none());
        assert!(!held.deleted().unwrap());
        drop(held);
        assert!(!is_locked(&dir));
        let deleting = SessionLock::try_exclusive(&dir).unwrap().unwrap();
        assert!(is_locked(&dir), "held while deleting");
        std::fs::remove_dir(&dir).unwrap();
        assert!(deleting.deleted().unwrap());
        // A link to a folder is not locked through.
        let target = root.path().join("t");
        std::fs::create_dir(&target).unwrap();
        std::os::unix::fs::symlink(&target, &dir).unwrap();
        assert!(SessionLock::try_exclusive(&dir).is_err());
    }
}
