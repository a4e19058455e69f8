//! The Hokuyo SCIP 2.0 protocol, as a pure codec: commands to bytes, bytes to replies.
//!
//! A reply is an echo of the command, a status line, then data lines, each line ending
//! in LF and the reply in an empty line (LF LF). Every line after the echo carries a
//! one-character checksum: the low 6 bits of the byte sum of the line's payload, plus
//! 0x30. In `KEY:VALUE;sum` parameter lines the sum covers `KEY:VALUE` (not the `;`).
//! Numbers are written in 2, 3 or 4 characters of 6 bits each (character - 0x30); scan
//! data runs on across lines of at most 64 characters, so a value may be split by a
//! line break.

/// Errors decoding SCIP bytes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ScipError {
    /// A line's checksum does not match its payload.
    #[error("checksum error in reply line {line}: expected {expected:?}, found {found:?}")]
    Checksum {
        /// 1-based line within the reply (the echo is line 1).
        line: usize,
        /// The checksum the payload gives.
        expected: char,
        /// The checksum on the line.
        found: char,
    },
    /// The reply does not have the shape SCIP prescribes.
    #[error("malformed reply: {0}")]
    Malformed(String),
    /// A character outside the encoding's range (0x30..=0x6F).
    #[error("invalid character {0:?} in encoded data")]
    BadCharacter(char),
}

/// The checksum character of a line payload.
pub fn checksum(payload: &[u8]) -> u8 {
    let sum: u32 = payload.iter().map(|b| u32::from(*b)).sum();
    ((sum & 0x3f) as u8) + 0x30
}

/// Decodes a 2-, 3- or 4-character SCIP number.
pub fn decode(chars: &[u8]) -> Result<u32, ScipError> {
    let mut v = 0u32;
    for c in chars {
        let d = c.wrapping_sub(0x30);
        if d > 0x3f {
            return Err(ScipError::BadCharacter(char::from(*c)));
        }
        v = (v << 6) | u32::from(d);
    }
    Ok(v)
}

/// Encodes `value` in `width` characters (the low `6 * width` bits).
pub fn encode(value: u32, width: usize) -> Vec<u8> {
    (0..width)
        .rev()
        .map(|k| (((value >> (6 * k)) & 0x3f) as u8) + 0x30)
        .collect()
}

/// Characters per scan value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// 2 characters (values up to 4095; `MS`, `GS`).
    Two,
    /// 3 characters (values up to 262143; `MD`, `GD`).
    Three,
}

impl Encoding {
    /// Characters per value.
    pub fn width(self) -> usize {
        match self {
            Self::Two => 2,
            Self::Three => 3,
        }
    }
}

/// A command to the sensor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    /// Switch a SCIP 1.1 unit to SCIP 2.0.
    Scip20,
    /// Version information (`VEND`, `PROD`, `FIRM`, `PROT`, `SERI`).
    Vv,
    /// Parameters (`MODL`, `DMIN`, `DMAX`, `ARES`, `AMIN`, `AMAX`, `AFRT`, `SCAN`).
    Pp,
    /// Status information.
    Ii,
    /// Laser on.
    Bm,
    /// Laser off, stop streaming.
    Qt,
    /// Reset.
    Rs,
    /// Time adjustment: `TM0` enter, `TM1` read the unit's clock, `TM2` leave.
    Tm(u8),
    /// One scan (`GD` 3-char or `GS` 2-char).
    Get {
        /// First step.
        start: u16,
        /// Last step.
        end: u16,
        /// Steps per value.
        cluster: u8,
        /// Value width.
        encoding: Encoding,
    },
    /// Continuous scanning (`MD` 3-char or `MS` 2-char).
    Stream {
        /// First step.
        start: u16,
        /// Last step.
        end: u16,
        /// Steps per value.
        cluster: u8,
        /// Scans to skip between sent scans.
        interval: u8,
        /// Number of scans, 0 = unlimited.
        scans: u8,
        /// Value width.
        encoding: Encoding,
    },
}

impl Command {
    /// The bytes to send, LF-terminated.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut s = match self {
            Self::Scip20 => "SCIP2.0".to_string(),
            Self::Vv => "VV".into(),
            Self::Pp => "PP".into(),
            Self::Ii => "II".into(),
            Self::Bm => "BM".into(),
            Self::Qt => "QT".into(),
            Self::Rs => "RS".into(),
            Self::Tm(k) => format!("TM{}", k.min(&2)),
            Self::Get {
                start,
                end,
                cluster,
                encoding,
            } => format!(
                "{}{start:04}{end:04}{cluster:02}",
                if *encoding == Encoding::Three {
                    "GD"
                } else {
                    "GS"
                }
            ),
            Self::Stream {
                start,
                end,
                cluster,
                interval,
                scans,
                encoding,
            } => format!(
                "{}{start:04}{end:04}{cluster:02}{interval:01}{scans:02}",
                if *encoding == Encoding::Three {
                    "MD"
                } else {
                    "MS"
                }
            ),
        }
        .into_bytes();
        s.push(b'\n');
        s
    }
}

/// One reply: the echoed command, the status, and the data lines (checksums removed,
/// every checksum verified).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    /// The echo of the command (without LF).
    pub echo: Vec<u8>,
    /// The two status characters (`00` success, `99` streamed data, ...).
    pub status: [u8; 2],
    /// Data lines without their checksum character.
    pub lines: Vec<Vec<u8>>,
}

impl Reply {
    /// Parses one complete reply (the bytes up to and including the final empty line,
    /// or without it).
    pub fn parse(bytes: &[u8]) -> Result<Self, ScipError> {
        let mut lines: Vec<&[u8]> = bytes.split(|b| *b == b'\n').collect();
        while lines.last().is_some_and(|l| l.is_empty()) {
            lines.pop();
        }
        let mut it = lines.into_iter();
        let echo = it
            .next()
            .ok_or_else(|| ScipError::Malformed("empty reply".into()))?
            .to_vec();
        let status_line = it
            .next()
            .ok_or_else(|| ScipError::Malformed("reply ends before its status".into()))?;
        let status = match status_line {
            // SCIP 1.1 units answer with a single status character and no checksum.
            [s] => [b'0', *s],
            [a, b, sum] => {
                let expected = checksum(&[*a, *b]);
                if expected != *sum {
                    return Err(ScipError::Checksum {
                        line: 2,
                        expected: char::from(expected),
                        found: char::from(*sum),
                    });
                }
                [*a, *b]
            }
            other => {
                return Err(ScipError::Malformed(format!(
                    "status line of {} characters",
                    other.len()
                )))
            }
        };
        let param_reply = matches!(echo.get(..2), Some(b"VV" | b"PP" | b"II"));
        let mut data = Vec::new();
        for (k, line) in it.enumerate() {
            let Some((sum, payload)) = line.split_last() else {
                return Err(ScipError::Malformed("empty line inside a reply".into()));
            };
            // Parameter lines (replies to VV, PP, II): the sum covers KEY:VALUE, not the
            // ';' before it. Scan data may end in ';' and hold ':' too, so the reply's
            // command decides, not the line's look.
            let covered = match payload.split_last() {
                Some((b';', kv)) if param_reply => kv,
                _ => payload,
            };
            let expected = checksum(covered);
            if expected != *sum {
                return Err(ScipError::Checksum {
                    line: k + 3,
                    expected: char::from(expected),
                    found: char::from(*sum),
                });
            }
            data.push(payload.to_vec());
        }
        Ok(Self {
            echo,
            status,
            lines: data,
        })
    }

    /// The status as text (`"00"`).
    pub fn status_str(&self) -> String {
        String::from_utf8_lossy(&self.status).into_owned()
    }

    /// `KEY:VALUE;` lines as pairs (for `VV`, `PP`, `II`).
    pub fn params(&self) -> Vec<(String, String)> {
        self.lines
            .iter()
            .filter_map(|l| {
                let l = l.strip_suffix(b";").unwrap_or(l);
                let i = l.iter().position(|b| *b == b':')?;
                Some((
                    String::from_utf8_lossy(&l[..i]).into_owned(),
                    String::from_utf8_lossy(&l[i + 1..]).into_owned(),
                ))
            })
            .collect()
    }

    /// The scan of a `GD`/`GS`/`MD`/`MS` reply: the sensor's timestamp (ms, 24 bits)
    /// and the values. Values below 20 are URG error codes, not ranges.
    pub fn scan(&self, encoding: Encoding) -> Result<ScanData, ScipError> {
        let (ts, rest) = self
            .lines
            .split_first()
            .ok_or_else(|| ScipError::Malformed("scan reply without a timestamp".into()))?;
        if ts.len() != 4 {
            return Err(ScipError::Malformed(format!(
                "timestamp of {} characters, expected 4",
                ts.len()
            )));
        }
        let timestamp = decode(ts)?;
        let joined: Vec<u8> = rest.concat();
        let w = encoding.width();
        if !joined.len().is_multiple_of(w) {
            return Err(ScipError::Malformed(format!(
                "{} data characters is not a whole number of {w}-character values",
                joined.len()
            )));
        }
        let values = joined
            .chunks(w)
            .map(decode)
            .collect::<Result<Vec<u32>, _>>()?;
        Ok(ScanData { timestamp, values })
    }
}

/// A decoded scan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanData {
    /// Sensor time (ms), wrapping at 2^24.
    pub timestamp: u32,
    /// One value per (clustered) step, millimetres or an error code below 20.
    pub values: Vec<u32>,
}

/// Splits a byte stream into replies: feed bytes as they arrive, take whole replies.
/// Bytes before a reply's echo that cannot start one (garbage, a partial reply after a
/// reconnect) are dropped at the next empty line.
#[derive(Debug, Clone, Default)]
pub struct ReplySplitter {
    buf: Vec<u8>,
}

impl ReplySplitter {
    /// An empty splitter.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds received bytes.
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete reply's bytes (up to LF LF), if one has arrived.
    pub fn next_reply(&mut self) -> Option<Vec<u8>> {
        let end = self.buf.windows(2).position(|w| w == b"\n\n")?;
        let rest = self.buf.split_off(end + 2);
        let reply = std::mem::replace(&mut self.buf, rest);
        Some(reply)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn checksums_and_numbers() {
        assert_eq!(checksum(b"00"), b'P');
        assert_eq!(checksum(b"02"), b'R');
        assert_eq!(checksum(b"0E"), b'e');
        assert_eq!(decode(b"ZR3h").unwrap(), 11_149_560);
        assert_eq!(decode(b"1Dh").unwrap(), 5432);
        assert!(decode(b"0~").is_err());
        assert_eq!(encode(5432, 3), b"1Dh".to_vec());
    }

    #[test]
    fn commands_are_framed() {
        let c = Command::Get {
            start: 44,
            end: 725,
            cluster: 1,
            encoding: Encoding::Three,
        };
        assert_eq!(c.to_bytes(), b"GD0044072501\n".to_vec());
        let m = Command::Stream {
            start: 0,
            end: 1080,
            cluster: 1,
            interval: 0,
            scans: 0,
            encoding: Encoding::Two,
        };
        assert_eq!(m.to_bytes(), b"MS0000108001000\n".to_vec());
        assert_eq!(Command::Scip20.to_bytes(), b"SCIP2.0\n".to_vec());
    }

    #[test]
    fn bad_checksum_names_the_line() {
        let e = Reply::parse(b"VV\n00P\nVEND:Hokuyo;X\n\n").unwrap_err();
        assert!(matches!(e, ScipError::Checksum { line: 3, .. }), "{e}");
        let e = Reply::parse(b"BM\n02Q\n\n").unwrap_err();
        assert!(matches!(e, ScipError::Checksum { line: 2, .. }));
        assert!(Reply::parse(b"BM\n").is_err());
    }

    #[test]
    fn scan_data_ending_in_semicolon_is_not_a_parameter_line() {
        // A data line that contains ':' and ends in ';' is still summed whole.
        let payload = b"0:0;";
        let mut bytes = b"GD0044004501\n00P\n".to_vec();
        bytes.extend(encode(1234, 4));
        bytes.push(checksum(&encode(1234, 4)));
        bytes.push(b'\n');
        bytes.extend_from_slice(payload);
        bytes.push(checksum(payload));
        bytes.extend_from_slice(b"\n\n");
        let r = Reply::parse(&bytes).unwrap();
        assert_eq!(r.lines[1], payload.to_vec());
        // And in a VV reply the ';' is left out of the sum.
        let mut vv = b"VV\n00P\nPROT:SCIP 2.0;".to_vec();
        vv.push(checksum(b"PROT:SCIP 2.0"));
        vv.extend_from_slice(b"\n\n");
        assert!(Reply::parse(&vv).is_ok());
    }

    #[test]
    fn splitter_reassembles_and_resynchronises() {
        let mut s = ReplySplitter::new();
        s.feed(b"BM\n0");
        assert!(s.next_reply().is_none());
        s.feed(b"2R\n\nQT\n00P\n\n");
        let a = s.next_reply().unwrap();
        assert_eq!(Reply::parse(&a).unwrap().status, *b"02");
        let b = s.next_reply().unwrap();
        assert_eq!(Reply::parse(&b).unwrap().echo, b"QT".to_vec());
        assert!(s.next_reply().is_none());
    }

    proptest! {
        #[test]
        fn encode_decode_round_trip(v in 0u32..(1 << 24), w in 2usize..=4) {
            let v = v & ((1u32 << (6 * w)) - 1);
            prop_assert_eq!(decode(&encode(v, w)).unwrap(), v);
        }

        #[test]
        fn any_bytes_parse_without_panicking(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = Reply::parse(&bytes).map(|r| r.scan(Encoding::Three));
        }
    }
}
