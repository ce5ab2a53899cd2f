//! A counter file: a [`CounterSlots`] memory-mapped `MAP_SHARED`, so every
//! snapshot written is in the page cache at once and survives `kill -9` of
//! the writer (docs: `cargo xtask soak`).

use crate::ClientError;
use ecofusion_types::counters::CounterSlots;
use std::path::{Path, PathBuf};

/// The writer's side of a counter file of `T`.
///
/// ```
/// use ecofusion_client::CounterFile;
/// use ecofusion_types::counters::DriverCounters;
/// let path = std::env::temp_dir().join(format!("ef-counters-doc-{}", std::process::id()));
/// let mut f = CounterFile::<DriverCounters>::create(&path)?;
/// f.write(&DriverCounters { delivered: 7, ..Default::default() });
/// assert_eq!(ecofusion_client::read_counters::<DriverCounters>(&path)?.delivered, 7);
/// # std::fs::remove_file(&path).unwrap();
/// # Ok::<(), ecofusion_client::ClientError>(())
/// ```
pub struct CounterFile<T: bytemuck::Pod> {
    ptr: *mut CounterSlots<T>,
    path: PathBuf,
}

impl<T: bytemuck::Pod> std::fmt::Debug for CounterFile<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CounterFile").field("path", &self.path).finish()
    }
}

fn io_err(path: &Path, e: std::io::Error) -> ClientError {
    ClientError::Counters { path: path.to_owned(), why: e.to_string() }
}

impl<T: bytemuck::Pod> CounterFile<T> {
    /// Creates (or truncates) `path`, owner-only, zeroed, and maps it.
    pub fn create(path: &Path) -> Result<Self, ClientError> {
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::OpenOptionsExt;
        let size = std::mem::size_of::<CounterSlots<T>>();
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(path)
            .map_err(|e| io_err(path, e))?;
        file.set_len(size as u64).map_err(|e| io_err(path, e))?;
        // SAFETY: a fresh shared mapping of a file we just sized; checked below.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                size,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(io_err(path, std::io::Error::last_os_error()));
        }
        Ok(Self { ptr: ptr.cast(), path: path.to_owned() })
    }

    /// Stores a new snapshot.
    pub fn write(&mut self, v: &T) {
        // SAFETY: the mapping is ours, sized and aligned (page) for CounterSlots<T>,
        // and only this process writes it.
        unsafe { (*self.ptr).write(v) }
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl<T: bytemuck::Pod> Drop for CounterFile<T> {
    fn drop(&mut self) {
        // SAFETY: unmapping our own mapping once.
        unsafe { libc::munmap(self.ptr.cast(), std::mem::size_of::<CounterSlots<T>>()) };
    }
}

/// Reads the last complete snapshot of a counter file, typed.
pub fn read_counters<T: bytemuck::Pod>(path: &Path) -> Result<T, ClientError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    CounterSlots::<T>::from_bytes(&bytes).map(|s| s.read()).ok_or_else(|| ClientError::Counters {
        path: path.to_owned(),
        why: format!("{} bytes: not a counter file of this type", bytes.len()),
    })
}
