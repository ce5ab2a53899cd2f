//! The reader's error type: every variant names the file, and the line where
//! the format has lines.

use ecofusion_types::Sensor;
use std::path::PathBuf;

/// Why a RADIATE sequence (or one of its frames) could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// A folder or file the layout requires does not exist.
    #[error("{}: missing ({what})", path.display())]
    Missing {
        /// The path that was expected.
        path: PathBuf,
        /// What it should have held.
        what: &'static str,
    },
    /// An operating-system error reading a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A line of a text file (timestamps, lidar CSV) that does not parse.
    #[error("{}:{line}: {msg}", path.display())]
    Line {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        msg: String,
    },
    /// A JSON file (annotations, sensor truth, meta) that does not parse or
    /// holds a value outside its schema.
    #[error("{}:{line}:{column}: {msg}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when the parser could not tell).
        line: usize,
        /// 1-based column (0 when the parser could not tell).
        column: usize,
        /// What is wrong.
        msg: String,
    },
    /// A PNG that does not decode (truncated, corrupt, unsupported format).
    #[error("{}: PNG: {msg}", path.display())]
    Png {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        msg: String,
    },
    /// The caller's buffer cannot hold the decoded frame.
    #[error("{}: frame needs {needed} bytes, buffer has {available}", path.display())]
    BufferTooSmall {
        /// The frame's file.
        path: PathBuf,
        /// Bytes the decoded frame needs.
        needed: usize,
        /// Bytes the buffer has.
        available: usize,
    },
    /// The sequence has no `annotations/annotations.json`.
    #[error("{}: no annotations in this sequence", path.display())]
    NoAnnotations {
        /// The annotation file that was looked for.
        path: PathBuf,
    },
    /// A frame index this sequence does not have.
    #[error("{sensor} has no frame {index} in this sequence")]
    UnknownFrame {
        /// The sensor.
        sensor: Sensor,
        /// The requested index.
        index: u32,
    },
}

impl ReadError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            ReadError::Missing { path, what: "file" }
        } else {
            ReadError::Io { path, source }
        }
    }

    pub(crate) fn line(path: impl Into<PathBuf>, line: usize, msg: impl Into<String>) -> Self {
        ReadError::Line { path: path.into(), line, msg: msg.into() }
    }

    pub(crate) fn json(path: impl Into<PathBuf>, e: &serde_json::Error) -> Self {
        // serde_json appends " at line L column C" to its message; we carry
        // them as fields instead.
        let msg = e.to_string();
        let msg = match msg.rfind(" at line ") {
            Some(i) => msg[..i].to_owned(),
            None => msg,
        };
        ReadError::Json { path: path.into(), line: e.line(), column: e.column(), msg }
    }

    /// The line number the error points at, if it has one.
    pub fn line_number(&self) -> Option<usize> {
        match self {
            ReadError::Line { line, .. } | ReadError::Json { line, .. } => Some(*line),
            _ => None,
        }
    }
}
