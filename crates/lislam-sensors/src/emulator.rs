//! A SCIP 2.0 sensor emulator: answers commands like a Hokuyo unit, serving scans from
//! any source (a recorded log, the simulator). The responder is pure (command bytes in,
//! reply bytes out, the clock passed in); [`serve_tcp`] puts it on a TCP port and
//! [`crate::pty::serve_pty`] on a pseudo-terminal, as a USB unit appears.

use crate::scip::{checksum, encode, Encoding, ScanSpec};
use std::io::{ErrorKind, Read, Write};
use std::net::TcpListener;
use std::time::{Duration, Instant};

/// What a unit reports about itself (`VV`, `PP`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorProfile {
    /// Vendor.
    pub vendor: String,
    /// Product.
    pub product: String,
    /// Firmware version.
    pub firmware: String,
    /// Serial number.
    pub serial: String,
    /// Model (`MODL` of `PP`).
    pub model: String,
    /// The scan it makes (`PP`).
    pub spec: ScanSpec,
}

impl SensorProfile {
    /// A URG-04LX-UG01, as its `PP` reads.
    pub fn urg_04lx() -> Self {
        Self {
            vendor: "Hokuyo Automatic Co.,Ltd.".into(),
            product: "SOKUIKI Sensor URG-04LX-UG01(Simple-URG)".into(),
            firmware: "3.4.03(lislam emulator)".into(),
            serial: "H0000000".into(),
            model: "URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.)".into(),
            spec: ScanSpec {
                dmin: 20,
                dmax: 5600,
                ares: 1024,
                amin: 44,
                amax: 725,
                afrt: 384,
                scan_rpm: 600,
            },
        }
    }

    /// A UTM-30LX: 1081 steps of 0.25 deg, 0.1-30 m, 40 Hz.
    pub fn utm_30lx() -> Self {
        Self {
            vendor: "Hokuyo Automatic Co.,Ltd.".into(),
            product: "SOKUIKI Sensor TOP-URG UTM-30LX".into(),
            firmware: "1.1.6(lislam emulator)".into(),
            serial: "H0000001".into(),
            model: "UTM-30LX".into(),
            spec: ScanSpec {
                dmin: 100,
                dmax: 30000,
                ares: 1440,
                amin: 0,
                amax: 1080,
                afrt: 540,
                scan_rpm: 2400,
            },
        }
    }

    /// A UST-10LX: the UTM-30LX's 1081 steps of 0.25 deg at 40 Hz, from 0.02 m.
    pub fn ust_10lx() -> Self {
        let utm = Self::utm_30lx();
        Self {
            product: "SOKUIKI Sensor UST-10LX".into(),
            firmware: "1.0.0(lislam emulator)".into(),
            serial: "H0000002".into(),
            model: "UST-10LX".into(),
            spec: ScanSpec {
                dmin: 20,
                ..utm.spec
            },
            ..utm
        }
    }
}

/// A source of scans: one value per step `amin..=amax` (mm, or an error code below 20).
pub trait ScanFeed {
    /// The next scan, or `None` when the source has run dry.
    fn next_scan(&mut self) -> Option<Vec<u32>>;

    /// Milliseconds from the scan last served to the next one, when the source has its
    /// own timing (a recorded log plays back at the pace it was recorded); `None`: one
    /// turn of the mirror, as a live unit.
    fn gap_ms(&self) -> Option<u32> {
        None
    }
}

impl<F: FnMut() -> Option<Vec<u32>>> ScanFeed for F {
    fn next_scan(&mut self) -> Option<Vec<u32>> {
        self()
    }
}

/// Faults to inject, for testing clients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Faults {
    /// Corrupt the checksum of every n-th streamed scan (0 = never).
    pub bad_checksum_every: u32,
    /// Drop the connection after this many streamed scans (0 = never), as an unplugged
    /// cable would.
    pub drop_after: u32,
    /// Fall silent after this many streamed scans (0 = never): the connection stays
    /// open but nothing more comes, as from a unit whose firmware hung.
    pub stall_after: u32,
}

/// The protocol a unit speaks when powered on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Boot {
    /// SCIP 2.0 (UG01, UTM, UST, and URG-04LX units set to boot in 2.0).
    #[default]
    Scip20,
    /// SCIP 1.1, switched to 2.0 by the `SCIP2.0` command (URG-04LX firmware 3.x as
    /// shipped).
    Scip11,
    /// SCIP 1.1 only (URG-04LX firmware before 3.0): `SCIP2.0` is an unknown command.
    Scip11Only,
}

/// Which steps to send and how.
#[derive(Debug, Clone, Copy)]
struct Window {
    start: u32,
    end: u32,
    cluster: u32,
    encoding: Encoding,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    start: u32,
    end: u32,
    cluster: u32,
    skip: u32,
    remaining: Option<u32>,
    encoding: Encoding,
    echo_len: usize,
    /// When the next scan is due (sensor ms): kept fractional, so that a unit whose
    /// turn is not a whole number of milliseconds (2880 rpm: 20.83 ms) streams at its
    /// own rate; each scan is stamped with the whole millisecond, as a unit's clock
    /// counts.
    next_due: f64,
    sent: u32,
}

/// The responder of one connection.
pub struct Emulator<F: ScanFeed> {
    profile: SensorProfile,
    feed: F,
    faults: Faults,
    laser_on: bool,
    time_sync: bool,
    stream: Option<Stream>,
    stream_echo: Vec<u8>,
    last_scan: Vec<u32>,
    streamed: u32,
    boot: Boot,
    scip2: bool,
}

fn line(out: &mut Vec<u8>, payload: &[u8]) {
    out.extend_from_slice(payload);
    out.push(checksum(payload));
    out.push(b'\n');
}

fn param(out: &mut Vec<u8>, key: &str, value: &str) {
    let kv = format!("{key}:{value}");
    out.extend_from_slice(kv.as_bytes());
    out.push(b';');
    out.push(checksum(kv.as_bytes()));
    out.push(b'\n');
}

fn num(text: &[u8]) -> Option<u32> {
    std::str::from_utf8(text).ok()?.parse().ok()
}

impl<F: ScanFeed> Emulator<F> {
    /// An emulator of `profile` serving `feed`.
    pub fn new(profile: SensorProfile, feed: F, faults: Faults) -> Self {
        Self {
            profile,
            feed,
            faults,
            laser_on: false,
            time_sync: false,
            stream: None,
            stream_echo: Vec::new(),
            last_scan: Vec::new(),
            streamed: 0,
            boot: Boot::Scip20,
            scip2: true,
        }
    }

    /// The same emulator powered on in `boot`'s protocol.
    pub fn with_boot(mut self, boot: Boot) -> Self {
        self.boot = boot;
        self.scip2 = boot == Boot::Scip20;
        self
    }

    /// Whether the injected stall has begun: nothing more is sent.
    fn stalled(&self) -> bool {
        self.faults.stall_after > 0 && self.streamed >= self.faults.stall_after
    }

    /// SCIP 1.1's answers: a one-character status without checksum. Only the switch to
    /// 2.0 is emulated; every other command is answered `E` (unknown), which is what a
    /// SCIP 2.0 client sees before it switches.
    fn handle_scip11(&mut self, cmd: &[u8], out: &mut Vec<u8>) {
        out.extend_from_slice(cmd);
        if cmd == b"SCIP2.0" && self.boot == Boot::Scip11 {
            out.extend_from_slice(b"\n0\n\n");
            self.scip2 = true;
        } else {
            out.extend_from_slice(b"\nE\n\n");
        }
    }

    fn status(out: &mut Vec<u8>, echo: &[u8], s: &[u8; 2]) {
        out.extend_from_slice(echo);
        out.push(b'\n');
        line(out, s);
    }

    fn scan_values(&mut self) -> Vec<u32> {
        if let Some(s) = self.feed.next_scan() {
            self.last_scan = s;
        }
        self.last_scan.clone()
    }

    fn data(&self, out: &mut Vec<u8>, scan: &[u32], w: Window, time: u32, corrupt: bool) {
        line(out, &encode(time & 0xff_ffff, 4));
        let mut chars = Vec::new();
        let cluster = w.cluster.max(1);
        let width = w.encoding.width();
        let max = (1u32 << (6 * width)) - 1;
        let mut step = w.start;
        while step <= w.end {
            let group_end = (step + cluster - 1).min(w.end);
            let v = (step..=group_end)
                .filter_map(|s| scan.get((s - self.profile.spec.amin) as usize).copied())
                .min()
                .unwrap_or(0);
            chars.extend(encode(v.min(max), width));
            step = group_end + 1;
        }
        for (k, block) in chars.chunks(64).enumerate() {
            if corrupt && k == 0 {
                out.extend_from_slice(block);
                out.push(checksum(block) ^ 0x01);
                out.push(b'\n');
            } else {
                line(out, block);
            }
        }
        out.push(b'\n');
    }

    /// Answers one command line (without its LF) at sensor time `now_ms`.
    pub fn handle(&mut self, cmd: &[u8], now_ms: u32, out: &mut Vec<u8>) {
        if self.stalled() {
            return;
        }
        if !self.scip2 {
            return self.handle_scip11(cmd, out);
        }
        let p = &self.profile;
        match cmd {
            b"SCIP2.0" => {
                Self::status(out, cmd, b"0E");
                out.push(b'\n');
            }
            b"VV" => {
                Self::status(out, cmd, b"00");
                let (v, pr, f, s) = (
                    p.vendor.clone(),
                    p.product.clone(),
                    p.firmware.clone(),
                    p.serial.clone(),
                );
                param(out, "VEND", &v);
                param(out, "PROD", &pr);
                param(out, "FIRM", &f);
                param(out, "PROT", "SCIP 2.0");
                param(out, "SERI", &s);
                out.push(b'\n');
            }
            b"PP" => {
                Self::status(out, cmd, b"00");
                let p = self.profile.clone();
                param(out, "MODL", &p.model);
                for (key, value) in p.spec.fields() {
                    param(out, key, &value.to_string());
                }
                out.push(b'\n');
            }
            b"II" => {
                Self::status(out, cmd, b"00");
                let p = self.profile.clone();
                param(out, "MODL", &p.model);
                param(out, "LASR", if self.laser_on { "ON" } else { "OFF" });
                param(
                    out,
                    "SCSP",
                    &format!("Initial(Normal):{}[rpm]", p.spec.scan_rpm),
                );
                param(out, "MESM", "Measuring by Normal Mode");
                param(out, "SBPS", "Ethernet");
                param(
                    out,
                    "TIME",
                    &String::from_utf8_lossy(&encode(now_ms & 0xff_ffff, 4)),
                );
                param(out, "STAT", "Stable 000 no error.");
                out.push(b'\n');
            }
            b"%ST" => {
                // The Ethernet models' state query (UST/UTM firmware).
                let state: &[u8] = if self.time_sync {
                    b"002"
                } else if self.stream.is_some() {
                    b"004"
                } else if self.laser_on {
                    b"003"
                } else {
                    b"000"
                };
                Self::status(out, cmd, b"00");
                line(out, state);
                out.push(b'\n');
            }
            b"BM" => {
                let s = if self.laser_on { b"02" } else { b"00" };
                self.laser_on = true;
                Self::status(out, cmd, s);
                out.push(b'\n');
            }
            b"QT" => {
                self.laser_on = false;
                self.stream = None;
                Self::status(out, cmd, b"00");
                out.push(b'\n');
            }
            b"RS" | b"RT" => {
                self.laser_on = false;
                self.stream = None;
                self.time_sync = false;
                Self::status(out, cmd, b"00");
                out.push(b'\n');
            }
            b"TM0" => {
                let s = if self.time_sync { b"02" } else { b"00" };
                self.time_sync = true;
                Self::status(out, cmd, s);
                out.push(b'\n');
            }
            b"TM1" => {
                if self.time_sync {
                    Self::status(out, cmd, b"00");
                    line(out, &encode(now_ms & 0xff_ffff, 4));
                } else {
                    Self::status(out, cmd, b"04");
                }
                out.push(b'\n');
            }
            b"TM2" => {
                let s = if self.time_sync { b"00" } else { b"03" };
                self.time_sync = false;
                Self::status(out, cmd, s);
                out.push(b'\n');
            }
            _ if cmd.len() == 12 && (cmd.starts_with(b"GD") || cmd.starts_with(b"GS")) => {
                let enc = if cmd[1] == b'D' {
                    Encoding::Three
                } else {
                    Encoding::Two
                };
                match self.range(cmd) {
                    Some((start, end, cluster)) if self.laser_on => {
                        Self::status(out, cmd, b"00");
                        let scan = self.scan_values();
                        let w = Window {
                            start,
                            end,
                            cluster,
                            encoding: enc,
                        };
                        self.data(out, &scan, w, now_ms, false);
                    }
                    Some(_) => {
                        // Laser off: SCIP's "10" (denied).
                        Self::status(out, cmd, b"10");
                        out.push(b'\n');
                    }
                    None => {
                        Self::status(out, cmd, b"01");
                        out.push(b'\n');
                    }
                }
            }
            _ if cmd.len() == 15 && (cmd.starts_with(b"MD") || cmd.starts_with(b"MS")) => {
                let enc = if cmd[1] == b'D' {
                    Encoding::Three
                } else {
                    Encoding::Two
                };
                let skip = num(&cmd[12..13]);
                let scans = num(&cmd[13..15]);
                match (self.range(cmd), skip, scans) {
                    (Some((start, end, cluster)), Some(skip), Some(scans)) => {
                        self.laser_on = true;
                        Self::status(out, cmd, b"00");
                        out.push(b'\n');
                        self.stream_echo = cmd[..13].to_vec();
                        self.stream = Some(Stream {
                            start,
                            end,
                            cluster,
                            skip,
                            remaining: (scans > 0).then_some(scans),
                            encoding: enc,
                            echo_len: 13,
                            // The first scan follows a full turn of the mirror, as on
                            // a real unit (never in the same packet as the ack).
                            next_due: f64::from(now_ms) + self.profile.spec.period_ms(),
                            sent: 0,
                        });
                    }
                    _ => {
                        Self::status(out, cmd, b"01");
                        out.push(b'\n');
                    }
                }
            }
            _ => {
                Self::status(out, cmd, b"0E");
                out.push(b'\n');
            }
        }
    }

    fn range(&self, cmd: &[u8]) -> Option<(u32, u32, u32)> {
        let start = num(cmd.get(2..6)?)?;
        let end = num(cmd.get(6..10)?)?;
        let cluster = num(cmd.get(10..12)?)?;
        let p = &self.profile;
        (start >= p.spec.amin && end <= p.spec.amax && start <= end).then_some((
            start,
            end,
            cluster.max(1),
        ))
    }

    /// Whether the injected fault says the connection should drop now.
    pub fn should_drop(&self) -> bool {
        self.faults.drop_after > 0 && self.streamed >= self.faults.drop_after
    }

    /// Emits the streamed scans due by `now_ms`; returns whether a stream is active.
    pub fn poll(&mut self, now_ms: u32, out: &mut Vec<u8>) -> bool {
        let Some(mut s) = self.stream else {
            return false;
        };
        while f64::from(now_ms) >= s.next_due && !self.stalled() {
            let remaining_after = s.remaining.map(|r| r.saturating_sub(1));
            let mut echo = self.stream_echo[..s.echo_len].to_vec();
            echo.extend_from_slice(format!("{:02}", remaining_after.unwrap_or(0)).as_bytes());
            Self::status(out, &echo, b"99");
            let scan = self.scan_values();
            s.sent += 1;
            self.streamed += 1;
            let corrupt =
                self.faults.bad_checksum_every > 0 && s.sent % self.faults.bad_checksum_every == 0;
            let w = Window {
                start: s.start,
                end: s.end,
                cluster: s.cluster,
                encoding: s.encoding,
            };
            // Due times are below now_ms, a u32, so the cast only drops the fraction.
            self.data(out, &scan, w, s.next_due as u32, corrupt);
            let turn = self
                .feed
                .gap_ms()
                .map_or(self.profile.spec.period_ms(), f64::from);
            s.next_due += turn * f64::from(s.skip + 1);
            s.remaining = remaining_after;
            if s.remaining == Some(0) {
                self.stream = None;
                return false;
            }
        }
        self.stream = Some(s);
        true
    }
}

/// How the emulator's clock runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeOptions {
    /// Sensor milliseconds per host millisecond (default 1: real time). Above 1 an
    /// hour of scanning is served in less than an hour, with the unit's own clock and
    /// stamps running as fast.
    pub speed: f64,
    /// The unit's clock when it is connected (ms since power-on, default 0). The 24-bit
    /// counter wraps after 4.66 h; start near that to see the wrap early.
    pub uptime_ms: u32,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            speed: 1.0,
            uptime_ms: 0,
        }
    }
}

/// Serves the emulator on `listener`, one connection at a time, until `max_connections`
/// have been served (`None`: forever). `make` builds the responder of each connection,
/// as a unit powered on afresh.
pub fn serve_tcp<F: ScanFeed>(
    listener: &TcpListener,
    max_connections: Option<usize>,
    options: ServeOptions,
    mut make: impl FnMut() -> Emulator<F>,
) -> std::io::Result<()> {
    let mut served = 0;
    while max_connections.is_none_or(|m| served < m) {
        let (stream, _) = listener.accept()?;
        served += 1;
        stream.set_read_timeout(Some(Duration::from_millis(2)))?;
        stream.set_nodelay(true)?;
        // A client that goes away is the end of its session, not of the server.
        let _ = serve(stream, &mut make(), options);
    }
    Ok(())
}

/// Runs one session on `port` (whose reads time out after a millisecond or two) until
/// the peer closes it (a read of 0 bytes) or a fault drops it.
pub(crate) fn serve<F: ScanFeed>(
    mut port: impl Read + Write,
    emu: &mut Emulator<F>,
    options: ServeOptions,
) -> std::io::Result<()> {
    let t0 = Instant::now();
    let mut pending = Vec::new();
    let mut buf = [0u8; 512];
    let mut out = Vec::new();
    loop {
        match port.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => pending.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) => return Err(e),
        }
        let elapsed = t0.elapsed().as_secs_f64() * 1000.0 * options.speed;
        let now = options.uptime_ms.wrapping_add(elapsed as u32);
        while let Some(i) = pending.iter().position(|b| *b == b'\n' || *b == b'\r') {
            let cmd: Vec<u8> = pending.drain(..=i).collect();
            let cmd = &cmd[..cmd.len() - 1];
            if !cmd.is_empty() {
                emu.handle(cmd, now, &mut out);
            }
        }
        emu.poll(now, &mut out);
        if !out.is_empty() {
            port.write_all(&out)?;
            out.clear();
        }
        if emu.should_drop() {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scip::{Reply, ReplySplitter};

    fn emu() -> Emulator<impl ScanFeed> {
        let mut k = 0u32;
        let feed = move || {
            k += 1;
            Some((0..682).map(|i| 1000 + i + k).collect::<Vec<u32>>())
        };
        Emulator::new(SensorProfile::urg_04lx(), feed, Faults::default())
    }

    fn replies(bytes: &[u8]) -> Vec<Reply> {
        let mut s = ReplySplitter::new();
        s.feed(bytes);
        std::iter::from_fn(|| s.next_reply())
            .map(|r| Reply::parse(&r).unwrap())
            .collect()
    }

    #[test]
    fn handshake_and_single_scan() {
        let mut e = emu();
        let mut out = Vec::new();
        for c in [
            &b"SCIP2.0"[..],
            b"VV",
            b"PP",
            b"II",
            b"BM",
            b"BM",
            b"GD0044072501",
        ] {
            e.handle(c, 1234, &mut out);
        }
        let r = replies(&out);
        assert_eq!(r.len(), 7);
        assert_eq!(r[0].status_str(), "0E");
        assert_eq!(r[1].params()[3], ("PROT".into(), "SCIP 2.0".into()));
        assert!(r[2].params().contains(&("AMIN".into(), "44".into())));
        assert_eq!(r[4].status_str(), "00");
        assert_eq!(r[5].status_str(), "02");
        let scan = r[6].scan(Encoding::Three).unwrap();
        assert_eq!(scan.timestamp, 1234);
        assert_eq!(scan.values.len(), 682);
        assert_eq!(scan.values[0], 1001);
    }

    #[test]
    fn streaming_counts_down_and_keeps_time() {
        let mut e = emu();
        let mut out = Vec::new();
        e.handle(b"MD0044072501003", 0, &mut out);
        assert!(e.poll(250, &mut out), "two of three sent, one to go");
        assert!(!e.poll(350, &mut out), "all three sent");
        assert!(!e.poll(500, &mut out));
        let r = replies(&out);
        assert_eq!(r[0].status_str(), "00");
        let scans: Vec<&Reply> = r[1..].iter().collect();
        assert_eq!(scans.len(), 3);
        assert_eq!(scans[0].echo, b"MD0044072501002".to_vec());
        assert_eq!(scans[2].echo, b"MD0044072501000".to_vec());
        let ts: Vec<u32> = scans
            .iter()
            .map(|s| s.scan(Encoding::Three).unwrap().timestamp)
            .collect();
        assert_eq!(ts, vec![100, 200, 300]);
    }

    #[test]
    fn a_turn_of_a_fraction_of_a_millisecond_keeps_its_rate() {
        // 2880 rpm: 20.83 ms a turn, 47 scans due in the first 990 ms. Rounded down to
        // 20 ms a turn it would stream 49, stamped 20 ms apart.
        let mut profile = SensorProfile::urg_04lx();
        profile.spec.scan_rpm = 2880;
        let feed = || Some(vec![1000u32; 682]);
        let mut e = Emulator::new(profile, feed, Faults::default());
        let mut out = Vec::new();
        e.handle(b"MD0044072501000", 0, &mut out);
        for now in 1..=990 {
            e.poll(now, &mut out);
        }
        let ts: Vec<u32> = replies(&out)[1..]
            .iter()
            .map(|s| s.scan(Encoding::Three).unwrap().timestamp)
            .collect();
        assert_eq!(ts.len(), 47, "{ts:?}");
        assert_eq!(&ts[..4], &[20, 41, 62, 83]);
        assert_eq!(ts.last(), Some(&979));
    }

    #[test]
    fn clusters_take_the_minimum_and_faults_corrupt_checksums() {
        let mut e = Emulator::new(
            SensorProfile::urg_04lx(),
            || Some((0..682).map(|i| 5000 - i).collect::<Vec<u32>>()),
            Faults {
                bad_checksum_every: 2,
                ..Faults::default()
            },
        );
        let mut out = Vec::new();
        e.handle(b"BM", 0, &mut out);
        e.handle(b"GS0044072510", 0, &mut out);
        let r = replies(&out);
        let s = r[1].scan(Encoding::Two).unwrap();
        assert_eq!(s.values.len(), 69);
        // min(5000 - 0..9) = 4991 does not fit 2 characters: clamped to 4095.
        assert_eq!(s.values[0], 4095);
        out.clear();
        e.handle(b"MD0044072501000", 0, &mut out);
        e.poll(250, &mut out);
        let mut sp = ReplySplitter::new();
        sp.feed(&out);
        let parsed: Vec<_> = std::iter::from_fn(|| sp.next_reply())
            .map(|r| Reply::parse(&r))
            .collect();
        assert!(parsed[1].is_ok() && parsed[2].is_err(), "{parsed:?}");
    }

    #[test]
    fn unknown_and_bad_commands() {
        let mut e = emu();
        let mut out = Vec::new();
        e.handle(b"XX", 0, &mut out);
        e.handle(b"GD0000072501", 0, &mut out);
        e.handle(b"GD0044072501", 0, &mut out);
        let r = replies(&out);
        assert_eq!(r[0].status_str(), "0E");
        assert_eq!(r[1].status_str(), "01");
        assert_eq!(r[2].status_str(), "10");
    }
}
