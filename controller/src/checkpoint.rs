//! Checkpoints of the adaptive parameters θ, written off the real-time thread, so a
//! restarted controller resumes what it had learned in the same run.
//!
//! The loop offers a snapshot at most once a second with `try_lock` (it never waits); a
//! writer thread puts it on disk (write to a temporary file, then rename, so a reader
//! never sees half a file).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use afsmc_common::Basis;
use serde::{Deserialize, Serialize};

/// θf, θg, θh at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    pub theta_f: Basis,
    pub theta_g: Basis,
    pub theta_h: Basis,
    /// The tick it was taken after.
    pub seq: u64,
}

#[derive(Serialize, Deserialize)]
struct OnDisk {
    instance: String,
    seq: u64,
    theta_f: Vec<f64>,
    theta_g: Vec<f64>,
    theta_h: Vec<f64>,
}

/// Why a checkpoint could not be used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// It could not be read, or is larger than a checkpoint is read up to.
    #[error(transparent)]
    Read(#[from] afsmc_common::bounded::BoundedReadError),
    #[error("the checkpoint {path} is not a θ checkpoint: {detail}")]
    Format { path: String, detail: String },
}

fn to_basis(v: &[f64]) -> Basis {
    let mut b = Basis::zeros();
    for (dst, src) in b.iter_mut().zip(v) {
        *dst = *src;
    }
    b
}

/// Writes `snapshot` for `instance` to `path` atomically.
pub fn write(path: &Path, instance: &str, snapshot: &Snapshot) -> std::io::Result<()> {
    let on_disk = OnDisk {
        instance: instance.into(),
        seq: snapshot.seq,
        theta_f: snapshot.theta_f.iter().copied().collect(),
        theta_g: snapshot.theta_g.iter().copied().collect(),
        theta_h: snapshot.theta_h.iter().copied().collect(),
    };
    let text = serde_json::to_string(&on_disk).map_err(std::io::Error::other)?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(tmp, path)
}

/// Reads the checkpoint at `path` if it belongs to `instance`; `Ok(None)` if there is none
/// or it is another instance's.
pub fn read(path: &Path, instance: &str) -> Result<Option<Snapshot>, CheckpointError> {
    use afsmc_common::bounded;
    let text = match bounded::read_text(path, "θ checkpoint", bounded::CHECKPOINT_MAX_BYTES) {
        Ok(t) => t,
        Err(e) if e.io_kind() == Some(std::io::ErrorKind::NotFound) => return Ok(None),
        Err(e) => return Err(e.into()),
    };
    let on_disk: OnDisk = serde_json::from_str(&text).map_err(|e| CheckpointError::Format {
        path: path.display().to_string(),
        detail: e.to_string(),
    })?;
    if on_disk.instance != instance {
        return Ok(None);
    }
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if !finite(&on_disk.theta_f) || !finite(&on_disk.theta_g) || !finite(&on_disk.theta_h) {
        return Err(CheckpointError::Format {
            path: path.display().to_string(),
            detail: "θ holds values that are not finite".into(),
        });
    }
    Ok(Some(Snapshot {
        theta_f: to_basis(&on_disk.theta_f),
        theta_g: to_basis(&on_disk.theta_g),
        theta_h: to_basis(&on_disk.theta_h),
        seq: on_disk.seq,
    }))
}

/// The writer thread and the slot the loop offers snapshots through.
#[derive(Debug)]
pub struct Checkpointer {
    slot: Arc<Mutex<Option<Snapshot>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
    instance: String,
}

impl Checkpointer {
    /// Starts the writer thread for `path`.
    pub fn start(path: PathBuf, instance: &str) -> Self {
        let slot: Arc<Mutex<Option<Snapshot>>> = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (slot, stop, path, instance) = (
                Arc::clone(&slot),
                Arc::clone(&stop),
                path.clone(),
                instance.to_string(),
            );
            std::thread::Builder::new()
                .name("checkpoint".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(100));
                        let taken = slot.lock().map(|mut s| s.take()).unwrap_or(None);
                        if let Some(snapshot) = taken {
                            if let Err(e) = write(&path, &instance, &snapshot) {
                                tracing::warn!(
                                    "cannot write the θ checkpoint {}: {e}",
                                    path.display()
                                );
                            }
                        }
                    }
                })
                .ok()
        };
        Self {
            slot,
            stop,
            thread,
            path,
            instance: instance.into(),
        }
    }

    /// Offers a snapshot without waiting; false if the writer holds the slot right now.
    pub fn offer(&self, snapshot: &Snapshot) -> bool {
        match self.slot.try_lock() {
            Ok(mut slot) => {
                *slot = Some(*snapshot);
                true
            }
            Err(_) => false,
        }
    }

    /// Stops the writer and writes `last` (a clean stop, off the loop).
    pub fn finish(mut self, last: Option<Snapshot>) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(snapshot) = last {
            if let Err(e) = write(&self.path, &self.instance, &snapshot) {
                tracing::warn!("cannot write the θ checkpoint {}: {e}", self.path.display());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_checkpoint_reads_back_for_its_instance_only() {
        let dir = std::env::temp_dir().join(format!("afsmc-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("theta.checkpoint");
        let mut snap = Snapshot {
            theta_f: Basis::zeros(),
            theta_g: Basis::zeros(),
            theta_h: Basis::zeros(),
            seq: 42,
        };
        snap.theta_f[3] = 1.25;
        snap.theta_h[0] = -0.5;
        write(&path, "a", &snap).unwrap();
        assert_eq!(read(&path, "a").unwrap(), Some(snap));
        assert_eq!(read(&path, "b").unwrap(), None);
        assert_eq!(read(&dir.join("none"), "a").unwrap(), None);
        std::fs::write(&path, "garbage").unwrap();
        assert!(read(&path, "a").is_err());
        let _ = std::fs::remove_dir_all(dir);
    }
}
