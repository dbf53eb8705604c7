//! An output folder's lock: one run at a time writes a folder. The lock is a file created with
//! `create_new` (atomic: of two runs, one creates it, the other finds it) holding the owner's
//! pid, host and start time; it is removed when the [`OutLock`] is dropped, which every return
//! of a command (signals included: the runs stop between queries and return) goes through. A
//! lock whose process is gone (killed, a second signal) is stale and taken over with a note.

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The lock file's name inside the locked folder.
pub const LOCK_FILE: &str = ".sccloc.lock";

/// Locking a folder failed.
#[derive(Debug, Error)]
pub enum LockError {
    /// Another live process holds the folder.
    #[error(
        "{dir} is in use by sccloc process {pid} on {host} (started {started}: {command}); wait for it to finish, or use another folder \
         (if that process is gone, remove {lock})"
    )]
    Held {
        /// The folder.
        dir: PathBuf,
        /// The owner's process id.
        pid: u32,
        /// The owner's host.
        host: String,
        /// When the owner started (RFC 3339, UTC).
        started: String,
        /// The owner's command line.
        command: String,
        /// The lock file.
        lock: PathBuf,
    },
    /// The folder or its lock file could not be created, read or removed.
    #[error("{path}: {source}")]
    Io {
        /// The folder or lock file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Another process kept taking the lock between our attempts (a stale lock contested).
    #[error("{lock}: the lock changed hands {attempts} times while taking it over; retry")]
    Contended {
        /// The lock file.
        lock: PathBuf,
        /// Attempts made.
        attempts: usize,
    },
}

/// What a lock file records about its owner.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LockOwner {
    /// Process id.
    pub pid: u32,
    /// Host name (a pid means nothing on another host of a shared file system).
    pub host: String,
    /// Start of the run, RFC 3339 UTC.
    pub started: String,
    /// The process's start, in clock ticks since boot (Linux `/proc/PID/stat` field 22), when
    /// known: a live pid with another start time is a reused pid, not the owner.
    pub proc_start: Option<u64>,
    /// The owner's command line, for the message.
    pub command: String,
}

impl LockOwner {
    /// This process.
    pub fn current() -> Self {
        let pid = std::process::id();
        Self {
            pid,
            host: host_name(),
            started: crate::util::time::now_rfc3339_utc(),
            proc_start: proc_start_ticks(pid),
            command: std::env::args().collect::<Vec<_>>().join(" "),
        }
    }

    /// Whether the owner may still be running. Only a process on this host can be checked;
    /// elsewhere (or where /proc is missing) the owner counts as alive, so no lock is broken on a guess.
    pub fn alive(&self) -> bool {
        if self.host != host_name() || !Path::new("/proc/self").exists() {
            return true;
        }
        match proc_start_ticks(self.pid) {
            None => false,
            Some(t) => self.proc_start.is_none_or(|own| own == t),
        }
    }
}

/// The host name (Linux: /proc/sys/kernel/hostname; else `HOSTNAME`, else "localhost").
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

/// Start time of process `pid` in clock ticks since boot, `None` when there is no such process
/// (or no /proc). The command name in field 2 may hold spaces and parentheses, so the fields
/// are counted from the last `)`.
fn proc_start_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    // After the name: state is field 3, so start time (field 22) is the 20th here.
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// How long an unreadable lock file counts as one being written rather than a stale one.
const WRITE_GRACE: std::time::Duration = std::time::Duration::from_secs(2);

/// Time since `path` was last modified (`None` when unknown).
fn age(path: &Path) -> Option<std::time::Duration> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok())
}

/// A held folder lock; dropping it removes the lock file.
#[derive(Debug)]
pub struct OutLock {
    path: PathBuf,
    owner: LockOwner,
    /// What was said about a stale lock taken over (for the command to print).
    pub note: Option<String>,
}

impl OutLock {
    /// Creates `dir` if needed and takes its lock. A live owner is [`LockError::Held`]; a stale
    /// lock (its process gone, or unreadable: a run killed while writing it) is replaced, and
    /// [`OutLock::note`] says so.
    pub fn acquire(dir: &Path) -> Result<Self, LockError> {
        std::fs::create_dir_all(dir).map_err(|source| LockError::Io { path: dir.to_path_buf(), source })?;
        let path = dir.join(LOCK_FILE);
        let owner = LockOwner::current();
        let text = serde_json::to_string_pretty(&owner).unwrap_or_default();
        let io = |source| LockError::Io { path: path.clone(), source };
        let mut note = None;
        // Enough for a young unreadable lock to be written or to age past the grace.
        const ATTEMPTS: usize = 12;
        for _ in 0..ATTEMPTS {
            match std::fs::OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(mut f) => {
                    f.write_all(text.as_bytes()).and_then(|()| f.sync_all()).map_err(|e| {
                        let _ = std::fs::remove_file(&path);
                        io(e)
                    })?;
                    return Ok(Self { path, owner, note });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(io(e)),
            }
            let found = match std::fs::read_to_string(&path) {
                Ok(t) => t,
                // Released between our create and our read: try again.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Err(io(e)),
            };
            let stale = match serde_json::from_str::<LockOwner>(&found) {
                Ok(o) if o.alive() => {
                    return Err(LockError::Held { dir: dir.to_path_buf(), pid: o.pid, host: o.host, started: o.started, command: o.command, lock: path })
                }
                Ok(o) => format!("process {} on {} (started {}) is gone", o.pid, o.host, o.started),
                // Between another run's create and its write the file is empty: a young
                // unreadable lock is being written, not stale.
                Err(_) if age(&path).is_some_and(|a| a < WRITE_GRACE) => {
                    std::thread::sleep(WRITE_GRACE / 8);
                    continue;
                }
                Err(_) => "its contents are unreadable".to_string(),
            };
            // Remove it only if it is still the lock we judged: another run may have taken it over meanwhile.
            if std::fs::read_to_string(&path).ok().as_deref() == Some(found.as_str()) {
                std::fs::remove_file(&path).or_else(|e| if e.kind() == std::io::ErrorKind::NotFound { Ok(()) } else { Err(io(e)) })?;
                note = Some(format!("took over the stale lock {} ({stale})", path.display()));
            }
        }
        Err(LockError::Contended { lock: path, attempts: ATTEMPTS })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// This lock's owner record.
    pub fn owner(&self) -> &LockOwner {
        &self.owner
    }
}

impl Drop for OutLock {
    fn drop(&mut self) {
        // Only our own lock: a folder removed and re-locked by someone else is theirs.
        let ours = std::fs::read_to_string(&self.path).ok().and_then(|t| serde_json::from_str::<LockOwner>(&t).ok()).is_some_and(|o| o == self.owner);
        if ours {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sccloc-lock-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_second_lock_is_refused_and_the_first_is_removed_on_drop() {
        let dir = temp_dir("live");
        let a = OutLock::acquire(&dir).unwrap();
        assert!(a.note.is_none());
        let e = OutLock::acquire(&dir).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, LockError::Held { pid, .. } if pid == std::process::id()), "{msg}");
        assert!(msg.contains(&dir.display().to_string()) && msg.contains(&std::process::id().to_string()), "{msg}");
        drop(a);
        assert!(!dir.join(LOCK_FILE).exists());
        let b = OutLock::acquire(&dir).unwrap();
        assert!(b.note.is_none());
        drop(b);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_stale_lock_is_taken_over_with_a_note() {
        if !Path::new("/proc/self/stat").exists() {
            return;
        }
        let dir = temp_dir("stale");
        std::fs::create_dir_all(&dir).unwrap();
        // Our own pid with another start time: a reused pid, so the owner is gone.
        let mut gone = LockOwner::current();
        gone.proc_start = gone.proc_start.map(|t| t + 1);
        std::fs::write(dir.join(LOCK_FILE), serde_json::to_string(&gone).unwrap()).unwrap();
        assert!(!gone.alive());
        let l = OutLock::acquire(&dir).unwrap();
        let note = l.note.clone().unwrap();
        assert!(note.contains("stale") && note.contains("is gone"), "{note}");
        assert_eq!(serde_json::from_str::<LockOwner>(&std::fs::read_to_string(l.path()).unwrap()).unwrap(), *l.owner());
        drop(l);
        // A lock file cut short: while young, one being written (here its owner finishes
        // writing it 0.3 s later, and is live); once old, one whose run was killed while
        // writing it (stale).
        std::fs::write(dir.join(LOCK_FILE), "").unwrap();
        let (lock, live) = (dir.join(LOCK_FILE), serde_json::to_string(&LockOwner::current()).unwrap());
        let writer = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(300));
            std::fs::write(lock, live).unwrap();
        });
        assert!(matches!(OutLock::acquire(&dir), Err(LockError::Held { .. })));
        writer.join().unwrap();
        std::fs::write(dir.join(LOCK_FILE), "{\"pid\": 1").unwrap();
        let f = std::fs::File::options().write(true).open(dir.join(LOCK_FILE)).unwrap();
        f.set_modified(std::time::SystemTime::now() - 2 * WRITE_GRACE).unwrap();
        drop(f);
        let l = OutLock::acquire(&dir).unwrap();
        assert!(l.note.as_deref().unwrap().contains("unreadable"));
        drop(l);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_lock_from_another_host_counts_as_live() {
        let mut o = LockOwner::current();
        o.host = format!("{}-elsewhere", o.host);
        o.pid = u32::MAX;
        assert!(o.alive());
    }
}
