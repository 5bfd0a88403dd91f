//! Reading a file up to a stated size. Every file the tools read (a configuration, a θ
//! checkpoint, a run folder's report and telemetry) is read through here, so that a
//! device, a stream or a file of the wrong kind (`/dev/zero`, a sparse file of 1 GB) is
//! refused with its name and the bound, not read until memory runs out.

use std::io::Read as _;
use std::path::Path;

/// A configuration file (a real one is a few KB).
pub const CONFIG_MAX_BYTES: u64 = 1 << 20;
/// A θ checkpoint (a real one is under 10 KB: three vectors of at most 49 numbers).
pub const CHECKPOINT_MAX_BYTES: u64 = 1 << 20;
/// A run folder's `report.json` (a real one is tens of KB; its operator events are the
/// most it grows by).
pub const REPORT_MAX_BYTES: u64 = 16 << 20;
/// A run folder's `telemetry.csv`, as `afsmc compare` reads it (a row is about 200 bytes:
/// over 5 million rows, more than an hour and a half at 1 kHz).
pub const TELEMETRY_MAX_BYTES: u64 = 1 << 30;

/// Why a file was not read.
#[derive(Debug, thiserror::Error)]
pub enum BoundedReadError {
    #[error("cannot read the {what} {path}: {source}")]
    Io {
        what: &'static str,
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "refusing the {what} {path}: it goes on beyond {}, the most a {what} is read up to, \
         so it is not one (a device, a stream, or a file of another kind?)",
        size_text(*.limit)
    )]
    TooLarge {
        what: &'static str,
        path: String,
        limit: u64,
    },
    #[error("the {what} {path} is not UTF-8 text (at byte {at})")]
    NotText {
        what: &'static str,
        path: String,
        at: usize,
    },
}

impl BoundedReadError {
    /// The underlying I/O error's kind, when reading failed (not when it was refused).
    pub fn io_kind(&self) -> Option<std::io::ErrorKind> {
        match self {
            BoundedReadError::Io { source, .. } => Some(source.kind()),
            _ => None,
        }
    }
}

/// "1 MiB", "16 MiB", "1 GiB", or bytes.
pub fn size_text(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 30 && b % (1 << 30) == 0 => format!("{} GiB", b >> 30),
        b if b >= 1 << 20 && b % (1 << 20) == 0 => format!("{} MiB", b >> 20),
        b if b >= 1 << 10 && b % (1 << 10) == 0 => format!("{} KiB", b >> 10),
        b => format!("{b} bytes"),
    }
}

/// Opens `path` for reading at most `limit` bytes: refused at once when its size says
/// it is larger; the reader stops one byte past the limit, so a stream or a device that
/// reports no size is refused after `limit` bytes.
pub fn open(path: &Path, what: &'static str, limit: u64) -> Result<BoundedFile, BoundedReadError> {
    let io = |source| BoundedReadError::Io {
        what,
        path: path.display().to_string(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if meta.is_file() && meta.len() > limit {
        return Err(too_large(path, what, limit));
    }
    Ok(BoundedFile {
        inner: file.take(limit + 1),
        read: 0,
        limit,
        what,
        path: path.display().to_string(),
    })
}

fn too_large(path: &Path, what: &'static str, limit: u64) -> BoundedReadError {
    BoundedReadError::TooLarge {
        what,
        path: path.display().to_string(),
        limit,
    }
}

/// A file read at most up to its limit; reading past it is an error
/// ([`std::io::ErrorKind::FileTooLarge`]) that [`BoundedFile::error`] names.
#[derive(Debug)]
pub struct BoundedFile {
    inner: std::io::Take<std::fs::File>,
    read: u64,
    limit: u64,
    what: &'static str,
    path: String,
}

impl BoundedFile {
    /// The error to report for an I/O error of this reader.
    pub fn error(&self, source: std::io::Error) -> BoundedReadError {
        if self.read > self.limit {
            BoundedReadError::TooLarge {
                what: self.what,
                path: self.path.clone(),
                limit: self.limit,
            }
        } else {
            BoundedReadError::Io {
                what: self.what,
                path: self.path.clone(),
                source,
            }
        }
    }
}

impl std::io::Read for BoundedFile {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.read += n as u64;
        if self.read > self.limit {
            return Err(std::io::Error::new(
                std::io::ErrorKind::FileTooLarge,
                format!("beyond {}", size_text(self.limit)),
            ));
        }
        Ok(n)
    }
}

/// The whole of `path` as text, if it is at most `limit` bytes. `what` names the kind of
/// file for the message: "configuration file", "θ checkpoint".
pub fn read_text(path: &Path, what: &'static str, limit: u64) -> Result<String, BoundedReadError> {
    let mut file = open(path, what, limit)?;
    let mut bytes = Vec::new();
    if let Err(e) = file.read_to_end(&mut bytes) {
        return Err(file.error(e));
    }
    String::from_utf8(bytes).map_err(|e| BoundedReadError::NotText {
        what,
        path: path.display().to_string(),
        at: e.utf8_error().valid_up_to(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_within_its_bound_is_read_and_one_beyond_is_refused_naming_it() {
        let dir = std::env::temp_dir().join(format!("afsmc-bounded-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let small = dir.join("small.toml");
        std::fs::write(&small, "k = 1\n").unwrap();
        assert_eq!(read_text(&small, "file", 6).unwrap(), "k = 1\n");
        let e = read_text(&small, "file", 5).unwrap_err();
        assert!(
            matches!(e, BoundedReadError::TooLarge { limit: 5, .. }),
            "{e}"
        );
        assert!(e.to_string().contains("small.toml"), "{e}");
        // A device that reports no size is refused after the bound, not read on.
        let e = read_text(Path::new("/dev/zero"), "configuration file", 1 << 20)
            .unwrap_err()
            .to_string();
        assert!(e.contains("/dev/zero") && e.contains("beyond 1 MiB"), "{e}");
        let e = read_text(&dir.join("missing"), "file", 10).unwrap_err();
        assert_eq!(e.io_kind(), Some(std::io::ErrorKind::NotFound));
        std::fs::write(&small, [0xff, 0xfe]).unwrap();
        assert!(matches!(
            read_text(&small, "file", 10),
            Err(BoundedReadError::NotText { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
