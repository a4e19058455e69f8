//! Errors of the log readers and writers.

use std::path::PathBuf;

/// A problem with a log that stops reading it.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read. The message names the file; the cause is
    /// the error's source (a report of the chain, as the CLI prints, says it once).
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file's content is not what its format requires.
    #[error("{path}:{line}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// 1-based line number (for binary formats: the record number).
        line: usize,
        /// What was expected and what was found.
        message: String,
    },
    /// The file is empty or holds no laser scans.
    #[error("{path}: {message}")]
    NoScans {
        /// The file.
        path: PathBuf,
        /// What was found instead.
        message: String,
    },
    /// The format could not be recognised.
    #[error("{path}: {message}")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// What the start of the file looks like.
        message: String,
    },
}

/// A problem writing an output file.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file could not be written (the cause is the source, as for
    /// [`ReadError::Io`]).
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// PNG encoding failed.
    #[error("{path}: {message}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
    /// There is nothing to write (an empty map).
    #[error("{0}")]
    Empty(String),
}

/// A recoverable problem: the line is skipped and reading goes on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Warning {
    /// 1-based line (or record) number.
    pub line: usize,
    /// What was wrong.
    pub message: String,
}

/// Warnings collected while reading: the first few in full, all of them counted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Warnings {
    /// The first [`Warnings::KEPT`] warnings.
    pub first: Vec<Warning>,
    /// Total number of warnings.
    pub count: usize,
    /// Lines skipped because they could not be used.
    pub skipped_lines: usize,
    /// Scans whose timestamp was not after the previous scan's.
    pub non_increasing_stamps: usize,
}

impl Warnings {
    /// How many warnings are kept in full.
    pub const KEPT: usize = 10;

    /// Records a warning about a skipped line.
    pub fn skip(&mut self, line: usize, message: impl Into<String>) {
        self.skipped_lines += 1;
        self.push(line, message);
    }

    /// Records a warning.
    pub fn push(&mut self, line: usize, message: impl Into<String>) {
        self.count += 1;
        if self.first.len() < Self::KEPT {
            self.first.push(Warning {
                line,
                message: message.into(),
            });
        }
    }
}
