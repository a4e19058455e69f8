//! Laser log readers. The format is recognised from the file's content (gzip is
//! undone first); [`ReaderOptions::format`] forces one.

pub mod bag;
pub mod carmen;
pub mod dat;

use crate::error::{ReadError, Warnings};
use bag::{BagParser, BagVersion};
use carmen::{CarmenOptions, CarmenParser};
use dat::{DatOptions, DatParser};
use lislam_core::{LaserScan, Pose2, Stamp};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// One scan read from a log.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRecord {
    /// The scan, with odometry if the log has it.
    pub scan: LaserScan,
    /// A reference pose of the robot stored with the scan (the corrected pose of a
    /// CARMEN `FLASER` line), for evaluation.
    pub reference: Option<Pose2>,
    /// 1-based line number (record number for bags).
    pub line: usize,
}

/// Log formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LogFormat {
    /// CARMEN text logs (`FLASER`, `RLASER`, `ROBOTLASER1`, `ODOM`), plain or gzip.
    Carmen,
    /// BreezySLAM/CoreSLAM `.dat` (URG-04LX, millimetres, wheel ticks).
    Dat,
    /// ROS 1 bag with `sensor_msgs/LaserScan`.
    Bag,
}

impl std::fmt::Display for LogFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Carmen => "CARMEN log",
            Self::Dat => "BreezySLAM .dat log",
            Self::Bag => "ROS 1 bag",
        })
    }
}

/// Options of the log readers.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReaderOptions {
    /// Force a format instead of recognising it.
    pub format: Option<LogFormat>,
    /// Bag topic with the scans; needed only when a bag has several `LaserScan` topics.
    pub topic: Option<String>,
    /// CARMEN beam geometry.
    pub carmen: CarmenOptions,
    /// `.dat` layout, geometry and robot model.
    pub dat: DatOptions,
}

/// Counts the bytes read from the file, for progress reporting.
struct Counting<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

type Input = Box<dyn BufRead + Send>;

enum Parser {
    Carmen(CarmenParser),
    Dat(DatParser),
    Bag(BagParser<Input>),
}

/// Reads scans from a log file, one at a time.
pub struct LogReader {
    path: PathBuf,
    format: LogFormat,
    parser: Parser,
    text: Option<Input>,
    line: usize,
    buf: Vec<u8>,
    warnings: Warnings,
    bytes_read: Arc<AtomicU64>,
    total_bytes: u64,
    scans: usize,
    last_stamp: Option<Stamp>,
    done: bool,
}

impl std::fmt::Debug for LogReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogReader")
            .field("path", &self.path)
            .field("format", &self.format)
            .field("line", &self.line)
            .finish()
    }
}

fn open_input(path: &Path, count: Arc<AtomicU64>) -> Result<(Input, u64, bool), ReadError> {
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let total = file.metadata().map_err(io)?.len();
    let mut raw = BufReader::with_capacity(1 << 16, Counting { inner: file, count });
    let gz = raw.fill_buf().map_err(io)?.starts_with(&[0x1f, 0x8b]);
    let input: Input = if gz {
        Box::new(BufReader::with_capacity(
            1 << 16,
            flate2::bufread::MultiGzDecoder::new(raw),
        ))
    } else {
        Box::new(raw)
    };
    Ok((input, total, gz))
}

const CARMEN_WORDS: [&str; 10] = [
    "FLASER",
    "RLASER",
    "ROBOTLASER1",
    "ODOM",
    "PARAM",
    "NEFF",
    "TRUEPOS",
    "SYNC",
    "RAWLASER1",
    "#",
];

/// Guesses the format from the first bytes of the (decompressed) file.
pub fn detect_format(start: &[u8]) -> Option<LogFormat> {
    if BagVersion::detect(start).is_some() {
        return Some(LogFormat::Bag);
    }
    let text = String::from_utf8_lossy(start);
    for line in text.lines().take(50) {
        let mut toks = line.split_ascii_whitespace();
        let Some(first) = toks.next() else { continue };
        if CARMEN_WORDS.iter().any(|w| first.starts_with(w)) {
            return Some(LogFormat::Carmen);
        }
        if first.parse::<f64>().is_ok() {
            // A .dat line is hundreds of numbers; the first line may be cut by the
            // sample, so look at how many numbers it starts with.
            let numeric = line
                .split_ascii_whitespace()
                .take(100)
                .filter(|t| t.parse::<f64>().is_ok())
                .count();
            if numeric >= 100 {
                return Some(LogFormat::Dat);
            }
        }
        return None;
    }
    None
}

impl LogReader {
    /// Opens a log, recognising its format unless `options.format` is set.
    pub fn open(path: &Path, options: &ReaderOptions) -> Result<Self, ReadError> {
        let bytes_read = Arc::new(AtomicU64::new(0));
        let (mut input, total_bytes, _gz) = open_input(path, bytes_read.clone())?;
        let io = |source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        };
        let start = input.fill_buf().map_err(io)?.to_vec();
        if start.is_empty() {
            return Err(ReadError::NoScans {
                path: path.to_path_buf(),
                message: "the file is empty".into(),
            });
        }
        let format = match options.format.or_else(|| detect_format(&start)) {
            Some(f) => f,
            None => {
                let head: String = String::from_utf8_lossy(&start[..start.len().min(40)])
                    .chars()
                    .map(|c| if c.is_control() { '.' } else { c })
                    .collect();
                return Err(ReadError::UnknownFormat {
                    path: path.to_path_buf(),
                    message: format!(
                        "not a recognised laser log (expected a CARMEN log, a BreezySLAM .dat \
                         log or a ROS 1 bag; the file starts with {head:?}); use --format to force one"
                    ),
                });
            }
        };
        let (parser, text) = match format {
            LogFormat::Carmen => (
                Parser::Carmen(CarmenParser::new(options.carmen)),
                Some(input),
            ),
            LogFormat::Dat => (Parser::Dat(DatParser::new(options.dat)), Some(input)),
            LogFormat::Bag => {
                let version = BagVersion::detect(&start).ok_or_else(|| ReadError::Format {
                    path: path.to_path_buf(),
                    line: 1,
                    message: "not a ROS bag: expected '#ROSBAG V2.0' or '#ROSRECORD V1.2'".into(),
                })?;
                let topic = match &options.topic {
                    Some(t) => t.clone(),
                    None => Self::pick_topic(path, version)?,
                };
                let mut line = Vec::new();
                input.read_until(b'\n', &mut line).map_err(io)?;
                (
                    Parser::Bag(BagParser::new(input, version, Some(topic))),
                    None,
                )
            }
        };
        Ok(Self {
            path: path.to_path_buf(),
            format,
            parser,
            text,
            line: 0,
            buf: Vec::new(),
            warnings: Warnings::default(),
            bytes_read,
            total_bytes,
            scans: 0,
            last_stamp: None,
            done: false,
        })
    }

    fn pick_topic(path: &Path, version: BagVersion) -> Result<String, ReadError> {
        let (mut input, _, _) = open_input(path, Arc::new(AtomicU64::new(0)))?;
        let mut line = Vec::new();
        input
            .read_until(b'\n', &mut line)
            .map_err(|source| ReadError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        let topics = BagParser::new(input, version, None)
            .scan_topics()
            .map_err(|message| ReadError::Format {
                path: path.to_path_buf(),
                line: 0,
                message,
            })?;
        let scans: Vec<&String> = topics
            .iter()
            .filter(|(_, t)| t == bag::LASER_SCAN)
            .map(|(n, _)| n)
            .collect();
        match scans.as_slice() {
            [one] => Ok((*one).clone()),
            [] => Err(ReadError::NoScans {
                path: path.to_path_buf(),
                message: format!(
                    "no sensor_msgs/LaserScan topic in the bag (topics: {})",
                    topics
                        .iter()
                        .map(|(n, t)| format!("{n} [{t}]"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
            many => Err(ReadError::Format {
                path: path.to_path_buf(),
                line: 0,
                message: format!(
                    "several LaserScan topics ({}); choose one with --topic",
                    many.iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }),
        }
    }

    /// The format being read.
    pub fn format(&self) -> LogFormat {
        self.format
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Warnings so far (skipped lines, stamps that went backwards).
    pub fn warnings(&self) -> &Warnings {
        &self.warnings
    }

    /// Bytes of the file read so far and its size.
    pub fn progress(&self) -> (u64, u64) {
        (self.bytes_read.load(Ordering::Relaxed), self.total_bytes)
    }

    /// A handle to the byte counter, for a progress display on another thread.
    pub fn progress_counter(&self) -> Arc<AtomicU64> {
        self.bytes_read.clone()
    }

    fn next_text(&mut self) -> Result<Option<LogRecord>, ReadError> {
        loop {
            let Some(input) = self.text.as_mut() else {
                return Ok(None);
            };
            self.buf.clear();
            let n = input
                .read_until(b'\n', &mut self.buf)
                .map_err(|source| ReadError::Io {
                    path: self.path.clone(),
                    source,
                })?;
            if n == 0 {
                return Ok(None);
            }
            self.line += 1;
            let Ok(line) = std::str::from_utf8(&self.buf) else {
                self.warnings
                    .skip(self.line, "not text (invalid UTF-8); line skipped");
                continue;
            };
            let parsed = match &mut self.parser {
                Parser::Carmen(p) => p.parse_line(line, self.line, &mut self.warnings),
                Parser::Dat(p) => p.parse_line(line, self.line, &mut self.warnings),
                Parser::Bag(_) => Ok(None),
            };
            match parsed {
                Ok(Some(r)) => return Ok(Some(r)),
                Ok(None) => {}
                Err(msg) => self
                    .warnings
                    .skip(self.line, format!("{msg}; line skipped")),
            }
        }
    }

    fn next_record(&mut self) -> Result<Option<LogRecord>, ReadError> {
        match &mut self.parser {
            Parser::Bag(p) => match p.next_scan() {
                Ok(Some((scan, rec))) => Ok(Some(bag::to_record(scan, rec))),
                Ok(None) => Ok(None),
                Err(message) => Err(ReadError::Format {
                    path: self.path.clone(),
                    line: p.record_number(),
                    message: format!("record {}: {message}", p.record_number()),
                }),
            },
            _ => self.next_text(),
        }
    }
}

impl Iterator for LogReader {
    type Item = Result<LogRecord, ReadError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.next_record() {
            Ok(Some(r)) => {
                if let Some(prev) = self.last_stamp {
                    if r.scan.stamp <= prev {
                        self.warnings.non_increasing_stamps += 1;
                        if self.warnings.non_increasing_stamps <= 3 {
                            self.warnings.push(
                                r.line,
                                format!(
                                    "timestamp {} is not after the previous scan's {}",
                                    r.scan.stamp, prev
                                ),
                            );
                        }
                    }
                }
                self.last_stamp = Some(r.scan.stamp);
                self.scans += 1;
                Some(Ok(r))
            }
            Ok(None) => {
                self.done = true;
                (self.scans == 0).then(|| {
                    Err(ReadError::NoScans {
                        path: self.path.clone(),
                        message: format!(
                            "no usable laser scans in this {} ({} lines, {} skipped)",
                            self.format, self.line, self.warnings.skipped_lines
                        ),
                    })
                })
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    /// `content` written to `name` in a fresh folder, removed when the folder is dropped.
    fn temp(name: &str, content: &[u8]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::Builder::new()
            .prefix("lislam-io-")
            .tempdir()
            .unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, content).unwrap();
        (dir, p)
    }

    fn flaser(n: usize, stamp: &str) -> String {
        let r: Vec<String> = (0..n).map(|_| "1.5".to_string()).collect();
        format!(
            "FLASER {n} {} 0 0 0 0 0 0 {stamp} host {stamp}\n",
            r.join(" ")
        )
    }

    #[test]
    fn detects_formats() {
        assert_eq!(detect_format(b"#ROSBAG V2.0\nxx"), Some(LogFormat::Bag));
        assert_eq!(
            detect_format(b"# comment\nFLASER 3 1 2 3"),
            Some(LogFormat::Carmen)
        );
        let dat: String = (0..707).map(|i| format!("{i} ")).collect();
        assert_eq!(detect_format(dat.as_bytes()), Some(LogFormat::Dat));
        assert_eq!(detect_format(b"hello world"), None);
        assert_eq!(detect_format(b"\x89PNG\r\n"), None);
    }

    #[test]
    fn reads_gzip_carmen_and_counts_skipped_lines() {
        let mut text = String::from("# header\nPARAM robot_frontlaser_offset 0.0 nohost 0\n");
        text += &flaser(180, "1.0");
        text += "FLASER 180 1 2 3\n"; // truncated
        text += &flaser(181, "2.0"); // beam count changes
        text += &flaser(180, "0.5"); // goes backwards
        text += &flaser(180, "3.0");
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(text.as_bytes()).unwrap();
        let (_dir, p) = temp("t.log.gz", &gz.finish().unwrap());
        let mut r = LogReader::open(&p, &ReaderOptions::default()).unwrap();
        assert_eq!(r.format(), LogFormat::Carmen);
        let recs: Vec<LogRecord> = r.by_ref().map(|x| x.unwrap()).collect();
        assert_eq!(recs.len(), 3);
        assert_eq!(recs[0].line, 3);
        let w = r.warnings();
        assert_eq!(w.skipped_lines, 2);
        assert_eq!(w.non_increasing_stamps, 1);
        assert!(w
            .first
            .iter()
            .any(|x| x.line == 4 && x.message.contains("truncated")));
        assert!(w
            .first
            .iter()
            .any(|x| x.line == 5 && x.message.contains("181 beams")));
    }

    #[test]
    fn empty_and_foreign_files_are_clear_errors() {
        let (_dir, p) = temp("empty.log", b"");
        let e = LogReader::open(&p, &ReaderOptions::default()).unwrap_err();
        assert!(e.to_string().contains("empty"), "{e}");
        let (_dir, p) = temp("img.png", b"\x89PNG\r\n\x1a\n0000");
        let e = LogReader::open(&p, &ReaderOptions::default()).unwrap_err();
        assert!(e.to_string().contains("not a recognised laser log"), "{e}");
        let (_dir, p) = temp("noscans.log", b"# only comments\nODOM 0 0 0 0 0 0 1 h 1\n");
        let mut r = LogReader::open(&p, &ReaderOptions::default()).unwrap();
        let e = r.next().unwrap().unwrap_err();
        assert!(e.to_string().contains("no usable laser scans"), "{e}");
        assert!(r.next().is_none());
        let e = LogReader::open(Path::new("/nonexistent/x.log"), &ReaderOptions::default())
            .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.log"), "{e}");
    }

    #[test]
    fn reads_a_bag_and_picks_its_topic() {
        let (_dir, p) = temp("t.bag", &bag::tests::bag_v20(4));
        let r = LogReader::open(&p, &ReaderOptions::default()).unwrap();
        assert_eq!(r.format(), LogFormat::Bag);
        let n = r.inspect(|x| assert!(x.is_ok())).count();
        assert_eq!(n, 4);
        let opts = ReaderOptions {
            topic: Some("/nope".into()),
            ..Default::default()
        };
        let mut r = LogReader::open(&p, &opts).unwrap();
        assert!(r.next().unwrap().is_err());
    }
}
