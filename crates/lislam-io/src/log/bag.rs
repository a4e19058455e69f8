//! ROS 1 bags (format 2.0, and the older 1.2) holding `sensor_msgs/LaserScan` messages.
//!
//! A bag is a sequence of records `u32 header_len, header, u32 data_len, data`, where the
//! header is a list of `u32 len, name=value` fields and field `op` gives the record type.
//! Format 2.0 groups messages in chunks (uncompressed here; bz2/lz4 chunks are reported
//! as unsupported) and declares topics in connection records; format 1.2 names the topic
//! in each message record. The parser reads records from any `Read` one at a time, so a
//! bag of any size streams through a buffer of one chunk.

use super::LogRecord;
use lislam_core::{LaserScan, Pose2, ScanGeometry, Stamp};
use std::collections::HashMap;
use std::io::Read;

/// The ROS message type the reader extracts.
pub const LASER_SCAN: &str = "sensor_msgs/LaserScan";

const OP_MSG_DEF_V12: u8 = 0x01;
const OP_MSG_DATA: u8 = 0x02;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CONNECTION: u8 = 0x07;

/// Which bag format the file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BagVersion {
    /// `#ROSBAG V2.0`
    V20,
    /// `#ROSRECORD V1.2`
    V12,
}

impl BagVersion {
    /// Recognises the first line of a bag.
    pub fn detect(start: &[u8]) -> Option<Self> {
        if start.starts_with(b"#ROSBAG V2.0\n") {
            Some(Self::V20)
        } else if start.starts_with(b"#ROSRECORD V1.2\n") {
            Some(Self::V12)
        } else {
            None
        }
    }
}

fn field<'a>(fields: &'a [(String, Vec<u8>)], name: &str) -> Option<&'a [u8]> {
    fields
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_slice())
}

fn field_str(fields: &[(String, Vec<u8>)], name: &str) -> Option<String> {
    field(fields, name).map(|v| String::from_utf8_lossy(v).into_owned())
}

fn parse_fields(mut h: &[u8]) -> Result<Vec<(String, Vec<u8>)>, String> {
    let mut out = Vec::new();
    while !h.is_empty() {
        let len = read_u32(&mut h).ok_or("truncated header field length")? as usize;
        if len > h.len() {
            return Err(format!("header field of {len} bytes overruns its header"));
        }
        let (f, rest) = h.split_at(len);
        h = rest;
        let eq = f
            .iter()
            .position(|b| *b == b'=')
            .ok_or("header field without '='")?;
        out.push((
            String::from_utf8_lossy(&f[..eq]).into_owned(),
            f[eq + 1..].to_vec(),
        ));
    }
    Ok(out)
}

fn read_u32(b: &mut &[u8]) -> Option<u32> {
    let (head, rest) = b.split_first_chunk::<4>()?;
    *b = rest;
    Some(u32::from_le_bytes(*head))
}

fn read_f32(b: &mut &[u8]) -> Option<f32> {
    read_u32(b).map(f32::from_bits)
}

/// Decodes a serialised `sensor_msgs/LaserScan` into a scan (the message's own header
/// stamp is used).
pub fn decode_laser_scan(mut b: &[u8]) -> Result<LaserScan, String> {
    let short = || "LaserScan message is truncated".to_string();
    let _seq = read_u32(&mut b).ok_or_else(short)?;
    let sec = read_u32(&mut b).ok_or_else(short)?;
    let nsec = read_u32(&mut b).ok_or_else(short)?;
    let flen = read_u32(&mut b).ok_or_else(short)? as usize;
    if flen > b.len() {
        return Err(short());
    }
    b = &b[flen..];
    let mut v = [0f32; 7];
    for x in &mut v {
        *x = read_f32(&mut b).ok_or_else(short)?;
    }
    let [angle_min, _angle_max, angle_increment, _ti, _st, range_min, range_max] = v;
    let n = read_u32(&mut b).ok_or_else(short)? as usize;
    if n > b.len() / 4 {
        return Err(format!(
            "LaserScan declares {n} ranges but holds {}",
            b.len() / 4
        ));
    }
    let mut ranges = Vec::with_capacity(n);
    for _ in 0..n {
        ranges.push(read_f32(&mut b).ok_or_else(short)?);
    }
    if !(angle_min.is_finite() && angle_increment.is_finite() && angle_increment != 0.0) {
        return Err(format!(
            "LaserScan geometry is unusable: angle_min {angle_min}, increment {angle_increment}"
        ));
    }
    Ok(LaserScan {
        stamp: Stamp::from_sec_nsec(i64::from(sec), nsec),
        geometry: ScanGeometry {
            angle_min: f64::from(angle_min),
            angle_increment: f64::from(angle_increment),
            beams: n,
            range_min: f64::from(range_min).max(0.0),
            range_max: if range_max > 0.0 {
                f64::from(range_max)
            } else {
                f64::INFINITY
            },
            robot_from_sensor: Pose2::IDENTITY,
        },
        ranges,
        odometry: None,
    })
}

/// Undoes a chunk's compression (`none`, `bz2`, or `lz4`, the LZ4 frame format that
/// rosbag writes); `size` is the uncompressed size the chunk header declares.
fn decompress_chunk(compression: &str, data: Vec<u8>, size: usize) -> Result<Vec<u8>, String> {
    let limit = size.min(1 << 30);
    let mut out = Vec::with_capacity(limit);
    let result = match compression {
        "none" => return Ok(data),
        "bz2" => bzip2::read::BzDecoder::new(&data[..])
            .take(limit as u64 + 1)
            .read_to_end(&mut out),
        "lz4" => lz4_flex::frame::FrameDecoder::new(&data[..])
            .take(limit as u64 + 1)
            .read_to_end(&mut out),
        other => return Err(format!("chunk compressed with unknown method {other:?}")),
    };
    result.map_err(|e| format!("corrupt {compression} chunk: {e}"))?;
    if out.len() != size {
        return Err(format!(
            "{compression} chunk holds {} bytes, its header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

/// One raw record.
struct Record {
    fields: Vec<(String, Vec<u8>)>,
    data: Vec<u8>,
}

/// Streams `LaserScan` messages of one topic out of a bag.
pub struct BagParser<R: Read> {
    input: R,
    version: BagVersion,
    /// Records of the chunk being read, and how far into it we are.
    chunk: Vec<u8>,
    chunk_pos: usize,
    /// Connection id -> (topic, type).
    connections: HashMap<u32, (String, String)>,
    /// v1.2: topic -> type from message-definition records.
    v12_types: HashMap<String, String>,
    topic: Option<String>,
    record_no: usize,
}

impl<R: Read> BagParser<R> {
    /// A parser over `input`, positioned after the version line. With `topic` `None`,
    /// [`BagParser::scan_topics`] must be used first to pick one.
    pub fn new(input: R, version: BagVersion, topic: Option<String>) -> Self {
        Self {
            input,
            version,
            chunk: Vec::new(),
            chunk_pos: 0,
            connections: HashMap::new(),
            v12_types: HashMap::new(),
            topic,
            record_no: 0,
        }
    }

    /// Number of records read so far (for error messages).
    pub fn record_number(&self) -> usize {
        self.record_no
    }

    fn read_exact_or_eof(&mut self, buf: &mut [u8]) -> Result<bool, String> {
        let mut got = 0;
        while got < buf.len() {
            match self.input.read(&mut buf[got..]) {
                Ok(0) => {
                    return if got == 0 {
                        Ok(false)
                    } else {
                        Err("the bag ends in the middle of a record (truncated file?)".into())
                    }
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.to_string()),
            }
        }
        Ok(true)
    }

    fn read_block(&mut self) -> Result<Option<Vec<u8>>, String> {
        let mut len = [0u8; 4];
        if !self.read_exact_or_eof(&mut len)? {
            return Ok(None);
        }
        let len = u32::from_le_bytes(len) as usize;
        if len > 1 << 30 {
            return Err(format!("record length {len} is implausible (corrupt bag?)"));
        }
        let mut buf = vec![0u8; len];
        if len > 0 && !self.read_exact_or_eof(&mut buf)? {
            return Err("the bag ends in the middle of a record (truncated file?)".into());
        }
        Ok(Some(buf))
    }

    /// The next record: from the current chunk if one is open, else from the file.
    fn next_record(&mut self) -> Result<Option<Record>, String> {
        loop {
            if self.chunk_pos < self.chunk.len() {
                let mut b = &self.chunk[self.chunk_pos..];
                let before = b.len();
                let hl = read_u32(&mut b).ok_or("truncated record in chunk")? as usize;
                if hl > b.len() {
                    return Err("record header overruns its chunk".into());
                }
                let fields = parse_fields(&b[..hl])?;
                b = &b[hl..];
                let dl = read_u32(&mut b).ok_or("truncated record in chunk")? as usize;
                if dl > b.len() {
                    return Err("record data overruns its chunk".into());
                }
                let data = b[..dl].to_vec();
                self.chunk_pos += before - (b.len() - dl);
                self.record_no += 1;
                return Ok(Some(Record { fields, data }));
            }
            let Some(header) = self.read_block()? else {
                return Ok(None);
            };
            let fields = parse_fields(&header)?;
            self.record_no += 1;
            let data = if self.version == BagVersion::V20
                && field(&fields, "op") == Some(&[OP_INDEX_DATA])
            {
                // Some early 2.0 writers (the CCNY demo bags among them) put a wrong
                // data length on index records; their true size is `count` entries of
                // 12 bytes (time + offset), which is what rosbag itself reads.
                let count = field(&fields, "count")
                    .and_then(|mut v| read_u32(&mut v))
                    .ok_or("index record without count")? as usize;
                let mut len = [0u8; 4];
                if !self.read_exact_or_eof(&mut len)? {
                    return Err("the bag ends between a record's header and its data".into());
                }
                let mut buf = vec![0u8; count.saturating_mul(12).min(1 << 30)];
                if !buf.is_empty() && !self.read_exact_or_eof(&mut buf)? {
                    return Err("the bag ends in the middle of an index record".into());
                }
                buf
            } else {
                self.read_block()?
                    .ok_or("the bag ends between a record's header and its data")?
            };
            if self.version == BagVersion::V20 && field(&fields, "op") == Some(&[OP_CHUNK]) {
                let compression = field_str(&fields, "compression").unwrap_or_default();
                let size = field(&fields, "size")
                    .and_then(|mut v| read_u32(&mut v))
                    .map_or(0, |v| v as usize);
                self.chunk = decompress_chunk(&compression, data, size)?;
                self.chunk_pos = 0;
                continue;
            }
            return Ok(Some(Record { fields, data }));
        }
    }

    /// Reads the next `LaserScan` of the chosen topic, or `None` at the end of the bag.
    /// Also remembers every connection seen, for [`BagParser::topics`].
    pub fn next_scan(&mut self) -> Result<Option<(LaserScan, usize)>, String> {
        while let Some(r) = self.next_record()? {
            let op = field(&r.fields, "op").and_then(|v| v.first().copied());
            match (self.version, op) {
                (BagVersion::V20, Some(OP_CONNECTION)) => {
                    let conn = field(&r.fields, "conn")
                        .and_then(|mut v| read_u32(&mut v))
                        .ok_or("connection record without conn id")?;
                    let topic = field_str(&r.fields, "topic").unwrap_or_default();
                    let inner = parse_fields(&r.data)?;
                    let ty = field_str(&inner, "type").unwrap_or_default();
                    self.connections.insert(conn, (topic, ty));
                }
                (BagVersion::V20, Some(OP_MSG_DATA)) => {
                    let conn = field(&r.fields, "conn")
                        .and_then(|mut v| read_u32(&mut v))
                        .ok_or("message record without conn id")?;
                    let Some((topic, ty)) = self.connections.get(&conn) else {
                        return Err(format!("message on undeclared connection {conn}"));
                    };
                    if ty == LASER_SCAN && Some(topic) == self.topic.as_ref() {
                        let s = decode_laser_scan(&r.data)?;
                        return Ok(Some((s, self.record_no)));
                    }
                }
                (BagVersion::V12, Some(OP_MSG_DEF_V12)) => {
                    let topic = field_str(&r.fields, "topic").unwrap_or_default();
                    let ty = field_str(&r.fields, "type").unwrap_or_default();
                    self.v12_types.insert(topic, ty);
                }
                (BagVersion::V12, Some(OP_MSG_DATA)) => {
                    let topic = field_str(&r.fields, "topic").unwrap_or_default();
                    let ty = field_str(&r.fields, "type")
                        .or_else(|| self.v12_types.get(&topic).cloned())
                        .unwrap_or_default();
                    self.v12_types.entry(topic.clone()).or_insert(ty.clone());
                    if ty == LASER_SCAN && Some(&topic) == self.topic.as_ref() {
                        let s = decode_laser_scan(&r.data)?;
                        return Ok(Some((s, self.record_no)));
                    }
                }
                _ => {}
            }
        }
        Ok(None)
    }

    /// Every (topic, type) seen so far.
    pub fn topics(&self) -> Vec<(String, String)> {
        let mut t: Vec<(String, String)> = self
            .connections
            .values()
            .cloned()
            .chain(self.v12_types.iter().map(|(a, b)| (a.clone(), b.clone())))
            .collect();
        t.sort();
        t.dedup();
        t
    }

    /// Reads the whole bag to list its topics (used to pick the scan topic).
    pub fn scan_topics(mut self) -> Result<Vec<(String, String)>, String> {
        self.topic = None;
        while self.next_scan()?.is_some() {}
        Ok(self.topics())
    }
}

impl<R: Read> std::fmt::Debug for BagParser<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagParser")
            .field("version", &self.version)
            .field("topic", &self.topic)
            .field("record_no", &self.record_no)
            .finish()
    }
}

/// Pairs a scan with its record number as a [`LogRecord`].
pub fn to_record(scan: LaserScan, record: usize) -> LogRecord {
    LogRecord {
        scan,
        reference: None,
        line: record,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn fieldb(name: &str, value: &[u8]) -> Vec<u8> {
        let mut f = Vec::new();
        f.extend(((name.len() + 1 + value.len()) as u32).to_le_bytes());
        f.extend(name.as_bytes());
        f.push(b'=');
        f.extend(value);
        f
    }

    fn record(fields: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
        let h: Vec<u8> = fields.concat();
        let mut r = Vec::new();
        r.extend((h.len() as u32).to_le_bytes());
        r.extend(h);
        r.extend((data.len() as u32).to_le_bytes());
        r.extend(data);
        r
    }

    pub(crate) fn laser_scan_msg(sec: u32, ranges: &[f32]) -> Vec<u8> {
        let mut m = Vec::new();
        m.extend(7u32.to_le_bytes());
        m.extend(sec.to_le_bytes());
        m.extend(500_000_000u32.to_le_bytes());
        m.extend(5u32.to_le_bytes());
        m.extend(b"laser");
        for v in [-1.0f32, 1.0, 0.01, 0.0, 0.1, 0.02, 5.6] {
            m.extend(v.to_le_bytes());
        }
        m.extend((ranges.len() as u32).to_le_bytes());
        for r in ranges {
            m.extend(r.to_le_bytes());
        }
        m.extend(0u32.to_le_bytes());
        m
    }

    /// A small v2.0 bag: one chunk with a connection and `n` scans on `/scan`, plus a
    /// message on another topic.
    pub(crate) fn bag_v20(n: u32) -> Vec<u8> {
        let mut chunk = Vec::new();
        let conn_data = [
            fieldb("type", LASER_SCAN.as_bytes()),
            fieldb("topic", b"/scan"),
        ]
        .concat();
        chunk.extend(record(
            &[
                fieldb("op", &[OP_CONNECTION]),
                fieldb("conn", &0u32.to_le_bytes()),
                fieldb("topic", b"/scan"),
            ],
            &conn_data,
        ));
        let other = [fieldb("type", b"std_msgs/String")].concat();
        chunk.extend(record(
            &[
                fieldb("op", &[OP_CONNECTION]),
                fieldb("conn", &1u32.to_le_bytes()),
                fieldb("topic", b"/chatter"),
            ],
            &other,
        ));
        for k in 0..n {
            let msg = laser_scan_msg(100 + k, &[1.0, 2.0, f32::NAN, 0.01]);
            chunk.extend(record(
                &[
                    fieldb("op", &[OP_MSG_DATA]),
                    fieldb("conn", &0u32.to_le_bytes()),
                    fieldb("time", &[0; 8]),
                ],
                &msg,
            ));
            chunk.extend(record(
                &[
                    fieldb("op", &[OP_MSG_DATA]),
                    fieldb("conn", &1u32.to_le_bytes()),
                    fieldb("time", &[0; 8]),
                ],
                b"\x02\0\0\0hi",
            ));
        }
        let mut bag = b"#ROSBAG V2.0\n".to_vec();
        bag.extend(record(&[fieldb("op", &[0x03])], &[b' '; 16]));
        bag.extend(record(
            &[
                fieldb("op", &[OP_CHUNK]),
                fieldb("compression", b"none"),
                fieldb("size", &(chunk.len() as u32).to_le_bytes()),
            ],
            &chunk,
        ));
        bag
    }

    #[test]
    fn reads_scans_of_the_topic() {
        let bag = bag_v20(3);
        let v = BagVersion::detect(&bag).unwrap();
        let mut p = BagParser::new(&bag[13..], v, Some("/scan".into()));
        let mut n = 0;
        while let Some((s, _)) = p.next_scan().unwrap() {
            assert_eq!(s.ranges.len(), 4);
            assert_eq!(s.stamp, Stamp::from_sec_nsec(100 + n, 500_000_000));
            assert_eq!(s.valid_count(), 2);
            n += 1;
        }
        assert_eq!(n, 3);
        let topics = BagParser::new(&bag[13..], v, None).scan_topics().unwrap();
        assert_eq!(topics.len(), 2);
    }

    #[test]
    fn truncated_and_compressed_bags_are_errors() {
        let bag = bag_v20(3);
        let cut = &bag[13..bag.len() - 7];
        let mut p = BagParser::new(cut, BagVersion::V20, Some("/scan".into()));
        let mut res = Ok(None);
        for _ in 0..10 {
            res = p.next_scan();
            if !matches!(res, Ok(Some(_))) {
                break;
            }
        }
        assert!(res.unwrap_err().contains("truncated"));
        // Same length (4 bytes) so only the compression changes.
        let mut bz = bag.clone();
        let at = bz.windows(4).position(|w| w == b"none").unwrap();
        bz[at..at + 4].copy_from_slice(b"zstd");
        let mut p = BagParser::new(&bz[13..], BagVersion::V20, Some("/scan".into()));
        let e = p.next_scan().unwrap_err();
        assert!(e.contains("unknown method"), "{e}");
        // Declared bz2 but not bz2 data.
        bz[at..at + 4].copy_from_slice(b"bz2\0");
        let mut p = BagParser::new(&bz[13..], BagVersion::V20, Some("/scan".into()));
        assert!(p.next_scan().is_err());
    }

    #[test]
    fn decode_rejects_short_messages() {
        let m = laser_scan_msg(1, &[1.0, 2.0]);
        assert!(decode_laser_scan(&m[..m.len() - 6]).is_err());
        assert!(decode_laser_scan(&[]).is_err());
    }
}
