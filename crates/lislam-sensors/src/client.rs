//! A SCIP 2.0 client over any byte stream (TCP socket, serial port): handshake, the
//! sensor's geometry from `PP`, continuous `MD` scans with every checksum verified and
//! the 24-bit millisecond clock unwrapped.

use crate::scip::{Command, Encoding, Reply, ReplySplitter, ScanSpec, ScipError, SpecError};
use std::io::{ErrorKind, Read, Write};

/// Errors talking to a sensor.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The connection failed or was dropped.
    #[error("connection: {0}")]
    Io(#[from] std::io::Error),
    /// The sensor sent something SCIP does not allow.
    #[error(transparent)]
    Protocol(#[from] ScipError),
    /// A command was refused.
    #[error("{command} was refused with status {status} ({meaning})")]
    Status {
        /// The command.
        command: String,
        /// The status code.
        status: String,
        /// What it means.
        meaning: &'static str,
    },
    /// The reply lacks a parameter the client needs.
    #[error("the sensor did not report {0} (is this a Hokuyo URG/UTM/UST?)")]
    MissingParameter(&'static str),
    /// `PP` lacks a parameter of the scan, or gives one that describes no scan.
    #[error(transparent)]
    Parameters(#[from] SpecError),
    /// No reply in time.
    #[error("no reply from the sensor within {0} ms (is it a SCIP 2.0 device, and powered?)")]
    Timeout(u64),
    /// The unit refused to switch to SCIP 2.0.
    #[error(
        "the sensor speaks only SCIP 1.1: update its firmware to one with SCIP 2.0 \
         (URG-04LX: firmware 3.0 or later, from Hokuyo)"
    )]
    Scip11Only,
}

/// What status codes mean (SCIP 2.0 specification, common to the URG family).
pub fn status_meaning(status: &str) -> &'static str {
    match status {
        "00" => "success",
        "01" => "invalid parameter",
        "02" => "already in that state",
        "0E" => "command not defined",
        "0F" => "command not supported",
        "0L" => "abnormal state",
        "0M" => "unstable: the motor is not at speed",
        "10" => "denied (laser off?)",
        "50" | "51" | "52" | "53" | "54" | "55" | "56" | "57" | "58" | "59" => {
            "hardware fault (laser or motor)"
        }
        "99" => "streamed data",
        _ => "unknown status",
    }
}

/// The sensor's identity and geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorInfo {
    /// `VV` fields (VEND, PROD, FIRM, PROT, SERI).
    pub version: Vec<(String, String)>,
    /// `PP` fields.
    pub params: Vec<(String, String)>,
    /// `II` fields (LASR, SCSP, MESM, SBPS, TIME, STAT), empty if the unit has no `II`.
    pub state: Vec<(String, String)>,
    /// The scan, from `PP`.
    pub spec: ScanSpec,
}

impl SensorInfo {
    /// A `KEY` of `VV` or `PP`.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.version
            .iter()
            .chain(&self.params)
            .chain(&self.state)
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// One scan as received.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorScan {
    /// Sensor time (ms) unwrapped past the 24-bit counter's wrap.
    pub time_ms: u64,
    /// One value per step `amin..=amax` (mm; below 20 an error code).
    pub values: Vec<u32>,
}

/// Unwraps the sensor's 24-bit millisecond counter (it wraps every 4.66 h).
#[derive(Debug, Clone, Copy, Default)]
pub struct ClockUnwrapper {
    last: Option<u32>,
    wraps: u64,
}

impl ClockUnwrapper {
    /// The unwrapped time of a raw 24-bit stamp.
    pub fn unwrap(&mut self, raw: u32) -> u64 {
        if let Some(last) = self.last {
            // A jump back by more than half the range is a wrap.
            if raw < last && last - raw > (1 << 23) {
                self.wraps += 1;
            }
        }
        self.last = Some(raw);
        self.wraps * (1 << 24) + u64::from(raw)
    }
}

/// The unit's clock against the host's, measured in SCIP's time adjustment mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeSync {
    /// Host time minus sensor time (s), from the quickest exchange.
    pub offset_s: f64,
    /// That exchange's round trip (s): the offset is good to half of it.
    pub round_trip_s: f64,
}

/// Maps the sensor's clock to host time, so that stamps stay right over hours.
///
/// Each scan gives `host receive time - sensor time`: the true clock offset plus a
/// transport delay that is never negative. The smallest such value within each
/// 10-second window is taken as the offset then, and a straight line through the last
/// hour of window minima gives offset and drift (crystal clocks drift by tens of ppm,
/// which is 0.1 s per hour).
#[derive(Debug, Clone, Default)]
pub struct ClockMapper {
    window: Option<(f64, f64)>,
    minima: std::collections::VecDeque<(f64, f64)>,
    fit: Option<(f64, f64)>,
    seed: Option<f64>,
}

impl ClockMapper {
    /// A mapper that starts from an offset measured by `TM` ([`ScipClient::time_sync`]):
    /// until two windows of scans give a fit, the first stamps are then as good as the
    /// exchange, not late by a whole scan's transfer.
    pub fn seeded(sync: TimeSync) -> Self {
        Self {
            seed: Some(sync.offset_s),
            ..Self::default()
        }
    }

    /// Seconds of sensor time per window.
    const WINDOW: f64 = 10.0;
    /// Windows kept for the fit (one hour).
    const KEEP: usize = 360;

    /// The host time (s) at which the scan stamped `sensor_ms` was taken, given that it
    /// arrived at `host_s`.
    pub fn map(&mut self, sensor_ms: u64, host_s: f64) -> f64 {
        let t = sensor_ms as f64 / 1000.0;
        let offset = host_s - t;
        match &mut self.window {
            Some((start, min)) if t - *start < Self::WINDOW => *min = min.min(offset),
            w => {
                if let Some((start, min)) = *w {
                    self.minima.push_back((start + 0.5 * Self::WINDOW, min));
                    if self.minima.len() > Self::KEEP {
                        self.minima.pop_front();
                    }
                    self.fit = Self::line(&self.minima);
                }
                *w = Some((t, offset));
            }
        }
        let current = self.window.map_or(offset, |(_, m)| m);
        match self.fit {
            // The fit, unless the current window shows a smaller offset (the line can
            // only be as good as the minima it was fitted to).
            Some((a, b)) => t + (a + b * t).min(current),
            // Arrivals can only be late, so the smaller offset is the better one.
            None => t + self.seed.map_or(current, |s| s.min(current)),
        }
    }

    /// Least-squares line `offset = a + b * t`, once two windows are known.
    fn line(pts: &std::collections::VecDeque<(f64, f64)>) -> Option<(f64, f64)> {
        if pts.len() < 2 {
            return None;
        }
        let n = pts.len() as f64;
        let (mt, mo) = pts
            .iter()
            .fold((0.0, 0.0), |(a, b), (t, o)| (a + t / n, b + o / n));
        let (mut stt, mut sto) = (0.0, 0.0);
        for (t, o) in pts {
            stt += (t - mt) * (t - mt);
            sto += (t - mt) * (o - mo);
        }
        if stt <= 0.0 {
            return None;
        }
        let b = sto / stt;
        Some((mo - b * mt, b))
    }
}

/// A client on a byte stream.
pub struct ScipClient<T: Read + Write> {
    io: T,
    splitter: ReplySplitter,
    clock: ClockUnwrapper,
    /// Scans dropped because a line's checksum failed.
    pub checksum_errors: u64,
    timeout_ms: u64,
}

impl<T: Read + Write> ScipClient<T> {
    /// A client on `io`, which should have a read timeout set (the client polls).
    pub fn new(io: T, timeout_ms: u64) -> Self {
        Self {
            io,
            splitter: ReplySplitter::new(),
            clock: ClockUnwrapper::default(),
            checksum_errors: 0,
            timeout_ms,
        }
    }

    /// The next complete reply's bytes.
    fn next_raw(&mut self) -> Result<Vec<u8>, ClientError> {
        let start = std::time::Instant::now();
        let mut buf = [0u8; 4096];
        loop {
            if let Some(r) = self.splitter.next_reply() {
                return Ok(r);
            }
            match self.io.read(&mut buf) {
                Ok(0) => {
                    return Err(ClientError::Io(std::io::Error::new(
                        ErrorKind::UnexpectedEof,
                        "the sensor closed the connection",
                    )))
                }
                Ok(n) => self.splitter.feed(&buf[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e.into()),
            }
            if start.elapsed().as_millis() as u64 > self.timeout_ms {
                return Err(ClientError::Timeout(self.timeout_ms));
            }
        }
    }

    /// Sends a command and returns its reply, skipping replies to earlier commands
    /// (resynchronising at the echo).
    pub fn request(&mut self, cmd: &Command) -> Result<Reply, ClientError> {
        let bytes = cmd.to_bytes();
        self.io.write_all(&bytes)?;
        self.io.flush()?;
        let echo = &bytes[..bytes.len() - 1];
        loop {
            let raw = self.next_raw()?;
            match Reply::parse(&raw) {
                Ok(r) if r.echo == echo => return Ok(r),
                Ok(_) => {}
                Err(e) if raw.starts_with(echo) => return Err(e.into()),
                Err(_) => {}
            }
        }
    }

    fn expect_ok(&mut self, cmd: &Command, accept: &[&str]) -> Result<Reply, ClientError> {
        let r = self.request(cmd)?;
        let s = r.status_str();
        if accept.contains(&s.as_str()) {
            Ok(r)
        } else {
            let name = String::from_utf8_lossy(&cmd.to_bytes()).trim().to_string();
            Err(ClientError::Status {
                command: name,
                meaning: status_meaning(&s),
                status: s,
            })
        }
    }

    /// `QT` (stop whatever runs), `SCIP2.0`, `VV`, `PP`, `BM`: the sensor's identity and
    /// geometry, laser on.
    pub fn handshake(&mut self) -> Result<SensorInfo, ClientError> {
        // A unit left streaming by a previous client answers with scans first (skipped
        // up to the echo); a unit booted in SCIP 1.1 does not know QT and says `E`.
        // Either way it is quiet afterwards, which is all QT is for here.
        self.request(&Command::Qt)?;
        // SCIP 1.1 units switch and answer 0, units already in 2.0 answer 0E.
        self.expect_ok(&Command::Scip20, &["00", "0E"])?;
        let version = match self.expect_ok(&Command::Vv, &["00"]) {
            // `0E` twice: the unit did not switch, and 2.0's VV is unknown to it.
            Err(ClientError::Status { status, .. }) if status == "0E" => {
                return Err(ClientError::Scip11Only)
            }
            r => r?.params(),
        };
        let params = self.expect_ok(&Command::Pp, &["00"])?.params();
        // Stop whatever state a previous program left (time adjustment, motor speed).
        // Not every firmware knows RS; a refusal is no reason to stop.
        self.request(&Command::Rs)?;
        let state = match self.request(&Command::Ii) {
            Ok(r) if r.status_str() == "00" => r.params(),
            _ => Vec::new(),
        };
        self.expect_ok(&Command::Bm, &["00", "02"])?;
        let spec = ScanSpec::from_fields(|k| {
            params
                .iter()
                .find(|(key, _)| key == k)
                .and_then(|(_, v)| v.parse().ok())
        })?;
        Ok(SensorInfo {
            spec,
            version,
            params,
            state,
        })
    }

    /// SCIP's time adjustment (`TM0`, `TM1` `samples` times, `TM2`): the unit's clock
    /// against `host_now` (s), from the exchange with the shortest round trip. Call it
    /// before streaming.
    pub fn time_sync(
        &mut self,
        samples: usize,
        host_now: impl Fn() -> f64,
    ) -> Result<TimeSync, ClientError> {
        self.expect_ok(&Command::Tm(0), &["00", "02"])?;
        let mut best: Option<TimeSync> = None;
        for _ in 0..samples.max(1) {
            let t0 = host_now();
            let r = self.expect_ok(&Command::Tm(1), &["00"])?;
            let t1 = host_now();
            let raw = r
                .lines
                .first()
                .ok_or_else(|| ScipError::Malformed("TM1 reply without a time".into()))
                .and_then(|l| crate::scip::decode(l))?;
            let sensor_s = self.clock.unwrap(raw) as f64 / 1000.0;
            let sync = TimeSync {
                offset_s: 0.5 * (t0 + t1) - sensor_s,
                round_trip_s: t1 - t0,
            };
            if best.is_none_or(|b| sync.round_trip_s < b.round_trip_s) {
                best = Some(sync);
            }
        }
        self.expect_ok(&Command::Tm(2), &["00", "03"])?;
        best.ok_or(ClientError::MissingParameter("TM1"))
    }

    /// Starts continuous scanning of all steps: `MD` (3-character values) or `MS`
    /// (2-character, values above 4095 mm clipped, a third less data).
    pub fn start_stream(
        &mut self,
        info: &SensorInfo,
        encoding: Encoding,
    ) -> Result<(), ClientError> {
        let cmd = Command::Stream {
            start: info.spec.first_step(),
            end: info.spec.last_step(),
            cluster: 1,
            interval: 0,
            scans: 0,
            encoding,
        };
        self.expect_ok(&cmd, &["00"])?;
        Ok(())
    }

    /// The next streamed scan. A scan with a bad checksum is counted and dropped.
    pub fn next_scan(&mut self) -> Result<SensorScan, ClientError> {
        loop {
            let raw = self.next_raw()?;
            let reply = match Reply::parse(&raw) {
                Ok(r) => r,
                Err(ScipError::Checksum { .. }) => {
                    self.checksum_errors += 1;
                    continue;
                }
                // Garbage or a partial reply: resynchronise at the next one.
                Err(_) => continue,
            };
            if !(reply.echo.starts_with(b"MD") || reply.echo.starts_with(b"MS")) {
                continue;
            }
            match reply.status_str().as_str() {
                "99" => {}
                "00" => continue,
                s => {
                    return Err(ClientError::Status {
                        command: "MD".into(),
                        status: s.to_string(),
                        meaning: status_meaning(s),
                    })
                }
            }
            let enc = if reply.echo.starts_with(b"MD") {
                Encoding::Three
            } else {
                Encoding::Two
            };
            let scan = reply.scan(enc)?;
            return Ok(SensorScan {
                time_ms: self.clock.unwrap(scan.timestamp),
                values: scan.values,
            });
        }
    }

    /// One scan on request: `GD` (3-character) or `GS` (2-character).
    pub fn poll_scan(
        &mut self,
        info: &SensorInfo,
        encoding: Encoding,
    ) -> Result<SensorScan, ClientError> {
        let cmd = Command::Get {
            start: info.spec.first_step(),
            end: info.spec.last_step(),
            cluster: 1,
            encoding,
        };
        let reply = self.expect_ok(&cmd, &["00"])?;
        let scan = reply.scan(encoding)?;
        Ok(SensorScan {
            time_ms: self.clock.unwrap(scan.timestamp),
            values: scan.values,
        })
    }

    /// Stops scanning and turns the laser off (`QT`).
    pub fn stop(&mut self) -> Result<(), ClientError> {
        self.expect_ok(&Command::Qt, &["00"]).map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulator::{Boot, Emulator, Faults, SensorProfile};
    use std::collections::VecDeque;

    /// An in-memory transport wired to an emulator, advancing 10 ms per read.
    struct Loopback<F: crate::emulator::ScanFeed> {
        emu: Emulator<F>,
        inbox: Vec<u8>,
        outbox: VecDeque<u8>,
        now: u32,
    }

    impl<F: crate::emulator::ScanFeed> Read for Loopback<F> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            self.now += 10;
            let mut out = Vec::new();
            self.emu.poll(self.now, &mut out);
            self.outbox.extend(out);
            let n = buf.len().min(self.outbox.len());
            for b in buf.iter_mut().take(n) {
                *b = self.outbox.pop_front().unwrap_or(0);
            }
            if n == 0 {
                return Err(std::io::Error::new(ErrorKind::WouldBlock, "no data yet"));
            }
            Ok(n)
        }
    }

    impl<F: crate::emulator::ScanFeed> Write for Loopback<F> {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.inbox.extend_from_slice(buf);
            while let Some(i) = self.inbox.iter().position(|b| *b == b'\n') {
                let cmd: Vec<u8> = self.inbox.drain(..=i).collect();
                let mut out = Vec::new();
                self.emu.handle(&cmd[..cmd.len() - 1], self.now, &mut out);
                self.outbox.extend(out);
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn client(faults: Faults) -> ScipClient<Loopback<impl crate::emulator::ScanFeed>> {
        booted(faults, Boot::Scip20)
    }

    fn booted(faults: Faults, boot: Boot) -> ScipClient<Loopback<impl crate::emulator::ScanFeed>> {
        let mut k = 0u32;
        let feed = move || {
            k += 1;
            Some(vec![1000 + k; 682])
        };
        let lb = Loopback {
            emu: Emulator::new(SensorProfile::urg_04lx(), feed, faults).with_boot(boot),
            inbox: Vec::new(),
            outbox: VecDeque::new(),
            now: 0,
        };
        ScipClient::new(lb, 2000)
    }

    #[test]
    fn handshake_geometry_and_stream() {
        let mut c = client(Faults::default());
        let info = c.handshake().unwrap();
        assert_eq!(
            (
                info.spec.amin,
                info.spec.amax,
                info.spec.afrt,
                info.spec.ares
            ),
            (44, 725, 384, 1024)
        );
        assert!((info.spec.angle(384)).abs() < 1e-12);
        assert!((info.spec.angle(44).to_degrees() + 119.53).abs() < 0.01);
        assert_eq!(info.get("PROT"), Some("SCIP 2.0"));
        c.start_stream(&info, Encoding::Three).unwrap();
        let a = c.next_scan().unwrap();
        let b = c.next_scan().unwrap();
        assert_eq!(a.values.len(), 682);
        assert_eq!(b.time_ms - a.time_ms, 100);
        assert_eq!(b.values[0], a.values[0] + 1);
        c.stop().unwrap();
    }

    #[test]
    fn geometry_comes_from_pp_for_any_model() {
        for (profile, beams, first_deg) in [
            (SensorProfile::urg_04lx(), 682, -119.53),
            (SensorProfile::utm_30lx(), 1081, -135.0),
            (SensorProfile::ust_10lx(), 1081, -135.0),
        ] {
            let feed = || Some(vec![1500u32; 1081]);
            let lb = Loopback {
                emu: Emulator::new(profile.clone(), feed, Faults::default()),
                inbox: Vec::new(),
                outbox: VecDeque::new(),
                now: 0,
            };
            let info = ScipClient::new(lb, 2000).handshake().unwrap();
            assert_eq!(info.spec.steps(), beams, "{}", profile.model);
            let a = info.spec.angle(info.spec.amin).to_degrees();
            assert!((a - first_deg).abs() < 0.01, "{}: {a}", profile.model);
            assert_eq!(info.get("MODL"), Some(profile.model.as_str()));
            assert_eq!(info.spec, profile.spec, "{}", profile.model);
        }
    }

    #[test]
    fn parameters_that_describe_no_scan_fail_the_handshake() {
        let mut profile = SensorProfile::urg_04lx();
        profile.spec.ares = 0;
        let lb = Loopback {
            emu: Emulator::new(profile, || Some(vec![1500u32; 682]), Faults::default()),
            inbox: Vec::new(),
            outbox: VecDeque::new(),
            now: 0,
        };
        let e = ScipClient::new(lb, 2000).handshake().unwrap_err();
        assert!(
            matches!(e, ClientError::Parameters(SpecError::Invalid("ARES", 0))),
            "{e}"
        );
        assert!(e.to_string().contains("ARES = 0"), "{e}");
    }

    #[test]
    fn units_booted_in_scip_1_1_are_switched_or_named() {
        let mut c = booted(Faults::default(), Boot::Scip11);
        let info = c.handshake().unwrap();
        assert_eq!(info.get("PROT"), Some("SCIP 2.0"));
        c.start_stream(&info, Encoding::Three).unwrap();
        assert_eq!(c.next_scan().unwrap().values.len(), 682);
        let mut old = booted(Faults::default(), Boot::Scip11Only);
        let e = old.handshake().unwrap_err();
        assert!(matches!(e, ClientError::Scip11Only), "{e}");
        assert!(e.to_string().contains("firmware"), "{e}");
    }

    #[test]
    fn polling_and_two_character_streaming() {
        let mut c = client(Faults::default());
        let info = c.handshake().unwrap();
        let a = c.poll_scan(&info, Encoding::Three).unwrap();
        let b = c.poll_scan(&info, Encoding::Two).unwrap();
        assert_eq!((a.values[0], b.values[0]), (1001, 1002));
        assert_eq!(b.values.len(), 682);
        c.start_stream(&info, Encoding::Two).unwrap();
        let s = c.next_scan().unwrap();
        assert_eq!(s.values[0], 1003);
    }

    #[test]
    fn corrupted_scans_are_counted_and_dropped() {
        let mut c = client(Faults {
            bad_checksum_every: 3,
            ..Faults::default()
        });
        let info = c.handshake().unwrap();
        c.start_stream(&info, Encoding::Three).unwrap();
        let values: Vec<u32> = (0..6).map(|_| c.next_scan().unwrap().values[0]).collect();
        // Every third scan is dropped: 1, 2, 4, 5, 7, 8 of the feed (after the
        // handshake took none).
        assert_eq!(c.checksum_errors, 2);
        assert_eq!(values, vec![1001, 1002, 1004, 1005, 1007, 1008]);
    }

    #[test]
    fn clock_mapper_follows_drift_through_jittery_delays() {
        // A sensor clock 100 ppm fast and 5 s behind the host, scans every 100 ms for an
        // hour, each arriving 1-20 ms after it was taken.
        let mut m = ClockMapper::default();
        let mut seed = 7u64;
        let mut worst_mapped: f64 = 0.0;
        let mut worst_naive: f64 = 0.0;
        let mut first_offset = None;
        for k in 0..36_000u64 {
            let host_true = 1000.0 + k as f64 * 0.1;
            let sensor_ms = ((host_true - 1000.0 + 5.0) * (1.0 + 100e-6) * 1000.0).round() as u64;
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let delay = 0.001 + 0.019 * ((seed >> 33) as f64 / (1u64 << 31) as f64);
            let arrival = host_true + delay;
            let mapped = m.map(sensor_ms, arrival);
            let naive = sensor_ms as f64 / 1000.0
                + *first_offset.get_or_insert(arrival - sensor_ms as f64 / 1000.0);
            if k > 600 {
                worst_mapped = worst_mapped.max((mapped - host_true).abs());
            }
            worst_naive = worst_naive.max((naive - host_true).abs());
        }
        assert!(worst_mapped < 0.004, "mapped off by {worst_mapped} s");
        assert!(worst_naive > 0.3, "naive off by only {worst_naive} s");
    }

    #[test]
    fn clock_unwraps_past_24_bits() {
        let mut u = ClockUnwrapper::default();
        assert_eq!(u.unwrap(16_777_000), 16_777_000);
        assert_eq!(u.unwrap(100), (1 << 24) + 100);
        assert_eq!(u.unwrap(50), (1 << 24) + 50); // small jitter back is not a wrap
        assert_eq!(u.unwrap(16_777_200), (1 << 24) + 16_777_200);
        assert_eq!(u.unwrap(10), 2 * (1 << 24) + 10);
    }
}
