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

/// The scan a unit makes, as its `PP` reply gives it: the one description of a scan
/// that the client reads and the emulator writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanSpec {
    /// Shortest range (mm), `DMIN`.
    pub dmin: u32,
    /// Longest range (mm), `DMAX`.
    pub dmax: u32,
    /// Steps per revolution, `ARES`.
    pub ares: u32,
    /// First measurable step, `AMIN`.
    pub amin: u32,
    /// Last measurable step, `AMAX`.
    pub amax: u32,
    /// Step straight ahead, `AFRT`.
    pub afrt: u32,
    /// Motor speed (rpm), `SCAN`: one scan every 60000 / `scan_rpm` ms.
    pub scan_rpm: u32,
}

impl ScanSpec {
    /// The `PP` keys and values, in the order a unit sends them.
    pub fn fields(&self) -> [(&'static str, u32); 7] {
        [
            ("DMIN", self.dmin),
            ("DMAX", self.dmax),
            ("ARES", self.ares),
            ("AMIN", self.amin),
            ("AMAX", self.amax),
            ("AFRT", self.afrt),
            ("SCAN", self.scan_rpm),
        ]
    }

    /// Reads the fields through `get` (a `PP` key to its number). `Err` names the first
    /// key missing, or the first value that describes no scan: no steps per
    /// revolution, a first step after the last or a last past the revolution, a
    /// shortest range not below the longest, a motor that does not turn; or a last
    /// step past [`MAX_STEP`], which no scan command can name.
    pub fn from_fields(
        mut get: impl FnMut(&'static str) -> Option<u32>,
    ) -> Result<Self, SpecError> {
        let mut field = |k| get(k).ok_or(SpecError::Missing(k));
        let spec = Self {
            dmin: field("DMIN")?,
            dmax: field("DMAX")?,
            ares: field("ARES")?,
            amin: field("AMIN")?,
            amax: field("AMAX")?,
            afrt: field("AFRT")?,
            scan_rpm: field("SCAN")?,
        };
        let bad = |k: &'static str, v: u32| Err(SpecError::Invalid(k, v));
        if spec.ares == 0 {
            bad("ARES", spec.ares)
        } else if spec.amin > spec.amax {
            bad("AMIN", spec.amin)
        } else if spec.amax >= spec.ares {
            bad("AMAX", spec.amax)
        } else if spec.dmin >= spec.dmax {
            bad("DMIN", spec.dmin)
        } else if spec.scan_rpm == 0 {
            bad("SCAN", spec.scan_rpm)
        } else if spec.amax > MAX_STEP {
            Err(SpecError::Unaddressable("AMAX", spec.amax))
        } else {
            Ok(spec)
        }
    }

    /// `AMIN` as a scan command's first step (at most [`MAX_STEP`] once read by
    /// [`Self::from_fields`]).
    pub fn first_step(&self) -> u16 {
        u16::try_from(self.amin.min(MAX_STEP)).unwrap_or(u16::MAX)
    }

    /// `AMAX` as a scan command's last step (see [`Self::first_step`]).
    pub fn last_step(&self) -> u16 {
        u16::try_from(self.amax.min(MAX_STEP)).unwrap_or(u16::MAX)
    }

    /// Steps per scan, `AMIN..=AMAX`.
    pub fn steps(&self) -> usize {
        self.amax.saturating_sub(self.amin) as usize + 1
    }

    /// Milliseconds per scan (one turn of the mirror).
    pub fn period_ms(&self) -> f64 {
        60_000.0 / f64::from(self.scan_rpm.max(1))
    }

    /// Angle between neighbouring steps (rad).
    pub fn angle_increment(&self) -> f64 {
        std::f64::consts::TAU / f64::from(self.ares.max(1))
    }

    /// Angle of step `step` (rad, counter-clockwise from the front).
    pub fn angle(&self, step: u32) -> f64 {
        (f64::from(step) - f64::from(self.afrt)) * self.angle_increment()
    }
}

/// Why `PP` fields do not make a [`ScanSpec`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SpecError {
    /// A key is missing or not a number.
    #[error("the sensor did not report {0} (is this a Hokuyo URG/UTM/UST?)")]
    Missing(&'static str),
    /// A value describes no scan.
    #[error("the sensor reported {0} = {1}, which describes no scan")]
    Invalid(&'static str, u32),
    /// A step past [`MAX_STEP`]: the scan commands name steps in four digits.
    #[error(
        "the sensor reported {0} = {1}, past step 9999, the last a SCIP 2.0 scan command can name"
    )]
    Unaddressable(&'static str, u32),
}

/// The last step a `GD`/`MD` command can name: its start and end steps are four
/// decimal digits.
pub const MAX_STEP: u32 = 9999;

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

    fn urg() -> ScanSpec {
        crate::emulator::SensorProfile::urg_04lx().spec
    }

    #[test]
    fn a_scan_spec_gives_steps_angles_and_period() {
        let s = urg();
        assert_eq!(s.steps(), 682);
        assert_eq!(s.period_ms(), 100.0);
        assert_eq!(s.angle(384), 0.0);
        // The URG-04LX's 240 deg field of view, half to either side.
        assert!((s.angle(725).to_degrees() - 119.88).abs() < 0.01);
        assert!((s.angle(44).to_degrees() + 119.53).abs() < 0.01);
    }

    #[test]
    fn parameters_that_describe_no_scan_are_named() {
        let with = |key: &str, value: u32| {
            let fields = urg().fields();
            ScanSpec::from_fields(|k| {
                if k == key {
                    (value != u32::MAX).then_some(value)
                } else {
                    fields.iter().find(|(f, _)| *f == k).map(|(_, v)| *v)
                }
            })
        };
        assert_eq!(with("SCAN", u32::MAX), Err(SpecError::Missing("SCAN")));
        assert_eq!(with("ARES", 0), Err(SpecError::Invalid("ARES", 0)));
        assert_eq!(with("AMIN", 800), Err(SpecError::Invalid("AMIN", 800)));
        assert_eq!(with("AMAX", 1024), Err(SpecError::Invalid("AMAX", 1024)));
        assert_eq!(with("DMIN", 5600), Err(SpecError::Invalid("DMIN", 5600)));
        assert_eq!(with("SCAN", 0), Err(SpecError::Invalid("SCAN", 0)));
        assert_eq!(with("AFRT", 0), Ok(ScanSpec { afrt: 0, ..urg() }));
        // A finer unit than any Hokuyo made so far: its steps cannot be named.
        let fine = |k: &str| match k {
            "ARES" => Some(20_000),
            "AMAX" => Some(10_000),
            _ => urg()
                .fields()
                .iter()
                .find(|(f, _)| *f == k)
                .map(|(_, v)| *v),
        };
        assert_eq!(
            ScanSpec::from_fields(fine),
            Err(SpecError::Unaddressable("AMAX", 10_000))
        );
    }

    proptest! {
        #[test]
        fn a_valid_scan_spec_reads_back_from_its_fields(
            ares in 1u32..=MAX_STEP + 1,
            a in 0u32..100_000,
            b in 0u32..100_000,
            afrt in 0u32..100_000,
            dmin in 0u32..60_000,
            span in 1u32..60_000,
            scan_rpm in 1u32..10_000,
        ) {
            let (amin, amax) = (a.min(b) % ares, a.max(b) % ares);
            let (amin, amax) = (amin.min(amax), amin.max(amax));
            let spec = ScanSpec { dmin, dmax: dmin + span, ares, amin, amax, afrt, scan_rpm };
            prop_assert_eq!(spec.first_step(), amin as u16);
            prop_assert_eq!(spec.last_step(), amax as u16);
            let fields = spec.fields();
            let read = ScanSpec::from_fields(|k| fields.iter().find(|(f, _)| *f == k).map(|(_, v)| *v));
            prop_assert_eq!(read, Ok(spec));
            prop_assert_eq!(spec.steps(), (amax - amin + 1) as usize);
        }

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
