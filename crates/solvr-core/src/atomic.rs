//! Atomic file output: write beside the target, then rename, so that an interrupted or failed
//! write never leaves a partial file under the final name.

use crate::{Error, Result};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The temporaries this process is writing: what an interrupt must remove
/// ([`remove_live_temporaries`]).
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Records a temporary file or folder until [`untrack`] (or an interrupt removes it).
pub fn track(tmp: &Path) {
    if let Ok(mut live) = LIVE.lock() {
        live.push(tmp.to_path_buf());
    }
}

pub fn untrack(tmp: &Path) {
    if let Ok(mut live) = LIVE.lock() {
        live.retain(|p| p != tmp);
    }
}

/// Removes every temporary still being written; the CLI calls it on SIGINT / SIGTERM before it
/// exits, so an interrupted run leaves nothing behind. Returns how many were removed.
pub fn remove_live_temporaries() -> usize {
    remove_tracked(|_| true)
}

fn remove_tracked(which: impl Fn(&Path) -> bool) -> usize {
    let Ok(mut live) = LIVE.lock() else {
        return 0;
    };
    let (chosen, kept): (Vec<PathBuf>, Vec<PathBuf>) = live.drain(..).partition(|p| which(p));
    *live = kept;
    let mut removed = 0;
    for p in chosen {
        let r = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        removed += usize::from(r.is_ok());
    }
    removed
}

/// A file being written to a temporary name; [`AtomicFile::commit`] renames it into place.
/// Dropped without commit, the temporary file is removed.
pub struct AtomicFile {
    tmp: PathBuf,
    target: PathBuf,
    writer: Option<BufWriter<std::fs::File>>,
}

impl AtomicFile {
    pub fn create(target: impl AsRef<Path>) -> Result<Self> {
        let target = target.as_ref().to_path_buf();
        let name = target
            .file_name()
            .ok_or_else(|| Error::file(&target, "not a file name"))?
            .to_string_lossy()
            .into_owned();
        remove_stale(&target, &format!(".{name}.tmp"));
        let tmp = target.with_file_name(format!(".{name}.tmp{}", std::process::id()));
        let f = std::fs::File::create(&tmp).map_err(|e| Error::io(&target, e))?;
        track(&tmp);
        Ok(Self {
            tmp,
            target,
            writer: Some(BufWriter::new(f)),
        })
    }

    pub fn writer(&mut self) -> &mut BufWriter<std::fs::File> {
        self.writer.as_mut().expect("writer present until commit")
    }

    pub fn commit(mut self) -> Result<()> {
        let w = self.writer.take().expect("writer present until commit");
        let f = w
            .into_inner()
            .map_err(|e| Error::io(&self.target, e.into_error()))?;
        f.sync_all().map_err(|e| Error::io(&self.target, e))?;
        let renamed =
            std::fs::rename(&self.tmp, &self.target).map_err(|e| Error::io(&self.target, e));
        if renamed.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        untrack(&self.tmp);
        renamed
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.writer().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.writer().flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.writer.is_some() {
            self.writer = None;
            let _ = std::fs::remove_file(&self.tmp);
            untrack(&self.tmp);
        }
    }
}

/// On SIGINT or SIGTERM, removes the live temporaries and exits with 128 + the signal, as a shell
/// reports it. Call first thing in `main`, before any thread starts: the signals are blocked in
/// every thread and taken by one waiting thread, so the removal runs as ordinary code, not in a
/// signal handler. Elsewhere than Linux with glibc it does nothing (the next run still removes
/// stale temporaries).
pub fn remove_temporaries_on_interrupt() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: the sigset is initialised by sigemptyset before use; pthread_sigmask and sigwait
    // only read it.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGINT);
        libc::sigaddset(&mut set, libc::SIGTERM);
        if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return;
        }
        let waiting = std::thread::Builder::new()
            .name("solvr-interrupt".into())
            .spawn(move || {
                let mut sig: libc::c_int = 0;
                if libc::sigwait(&set, &mut sig) == 0 {
                    let n = remove_live_temporaries();
                    eprintln!("interrupted: {n} unfinished output(s) removed");
                    std::process::exit(128 + sig);
                }
            });
        if waiting.is_err() {
            // Without the waiting thread, let the signals kill the process as before.
            libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
        }
    }
}

/// Removes the temporary siblings of `target` named `{prefix}{PID}` whose process is gone: a
/// killed run cannot remove its own, so the next run that writes the same target does. Only
/// where a process's liveness can be read (`/proc`); elsewhere nothing is removed.
pub fn remove_stale(target: &Path, prefix: &str) {
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !Path::new("/proc/self").exists() {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(|n| n.strip_prefix(prefix)) else {
            continue;
        };
        let alive = pid
            .parse::<u32>()
            .is_ok_and(|p| Path::new(&format!("/proc/{p}")).exists());
        if !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()) && !alive {
            let p = e.path();
            let _ = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes).map_err(|e| Error::io(path, e))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_temporaries_are_removed_and_finished_ones_are_not_tracked() {
        let dir = tempfile_dir("live");
        let mut open = AtomicFile::create(dir.join("open.bin")).unwrap();
        open.write_all(b"half").unwrap();
        let half_dir = dir.join("set.partial1");
        std::fs::create_dir_all(half_dir.join("inner")).unwrap();
        track(&half_dir);
        write_atomic(dir.join("done.bin"), b"whole").unwrap();
        // Only this test's: other tests write their own temporaries meanwhile.
        assert_eq!(remove_tracked(|p| p.starts_with(&dir)), 2);
        let left: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("done.bin")], "{left:?}");
        drop(open);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn commit_and_abort() {
        let dir = std::env::temp_dir().join(format!("solvr-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.txt");
        write_atomic(&p, b"hello").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"hello");
        {
            let mut f = AtomicFile::create(dir.join("b.txt")).unwrap();
            f.write_all(b"partial").unwrap();
        }
        assert!(!dir.join("b.txt").exists());
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            1,
            "no temporary left behind"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_dead_process_temporary_is_removed_by_the_next_write() {
        let dir = tempfile_dir("stale");
        let dead = dir.join(".c.txt.tmp999999999");
        let live = dir.join(".c.txt.tmp1");
        let other = dir.join(".d.txt.tmp999999999");
        for p in [&dead, &live, &other] {
            std::fs::write(p, b"left by a killed run").unwrap();
        }
        write_atomic(dir.join("c.txt"), b"new").unwrap();
        if Path::new("/proc/self").exists() {
            assert!(!dead.exists(), "a dead process's temporary stays");
        }
        assert!(
            live.exists(),
            "a live process's temporary is not ours to remove"
        );
        assert!(other.exists(), "another target's temporary is left alone");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn tempfile_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("solvr-atomic-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }
}
