//! Acquisition on its own thread: the sensor is read as fast as it sends, whatever the
//! mapping loop is doing, so a slow map update or a pose-graph redraw never costs a
//! scan, and every scan is stamped when it arrived, not when it was processed.

use crate::client::{ClientError, ClockMapper, ScipClient, SensorInfo, SensorScan, TimeSync};
use crate::scip::Encoding;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How scans are acquired.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Acquire {
    /// Continuous `MD` (3-character values) or `MS` (2-character).
    Stream(Encoding),
    /// One `GD` or `GS` request per scan.
    Poll(Encoding),
}

/// One scan as it arrived.
#[derive(Debug, Clone)]
pub struct Arrival {
    /// The scan, stamped by the sensor's unwrapped clock.
    pub scan: SensorScan,
    /// Host time (s since the Unix epoch) at which the scan was taken: the sensor clock
    /// mapped with [`ClockMapper`] (offset and drift).
    pub host_s: f64,
    /// When the bytes arrived (for the lag of the consumer).
    pub received: Instant,
    /// Scans the sensor took but never delivered, seen as gaps in its clock before this
    /// one (streaming only: polling takes what it asks for).
    pub missed: u64,
}

/// Counts the scans missing between stamps `period_ms` apart.
#[derive(Debug, Clone, Copy)]
pub struct GapCounter {
    period_ms: f64,
    last: Option<u64>,
}

impl GapCounter {
    /// A counter for one scan every `period_ms`.
    pub fn new(period_ms: f64) -> Self {
        Self {
            period_ms,
            last: None,
        }
    }

    /// Scans missing before the scan stamped `time_ms`.
    pub fn missed(&mut self, time_ms: u64) -> u64 {
        let missed = match self.last {
            // Jitter of a few ms is normal; a whole period more is a lost scan.
            Some(last) if self.period_ms > 0.0 && time_ms > last => {
                let turns = ((time_ms - last) as f64 / self.period_ms).round() as u64;
                turns.saturating_sub(1)
            }
            _ => 0,
        };
        self.last = Some(time_ms);
        missed
    }
}

/// A running reader thread of one connection.
pub struct Acquisition {
    sync: Option<TimeSync>,
    rx: Receiver<Result<Arrival, ClientError>>,
    stop: Arc<AtomicBool>,
    checksum_errors: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn host_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Acquisition {
    /// Starts acquiring from a client that has done its handshake: the unit's clock is
    /// measured against the host's with `TM` (units without it are mapped from the
    /// scans' arrivals alone), then streaming is started, so a refusal is this call's
    /// error; afterwards errors arrive in order with the scans, and the thread ends
    /// after the first.
    pub fn start<T: Read + Write + Send + 'static>(
        mut client: ScipClient<T>,
        info: &SensorInfo,
        acquire: Acquire,
    ) -> Result<Self, ClientError> {
        let sync = match client.time_sync(10, host_now) {
            Ok(s) => Some(s),
            Err(ClientError::Status { .. }) => None,
            Err(e) => return Err(e),
        };
        if let Acquire::Stream(encoding) = acquire {
            client.start_stream(info, encoding)?;
        }
        // Unbounded: memory is the only limit on how far mapping may fall behind, and the
        // consumer reports its lag.
        let (tx, rx) = std::sync::mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let checksum_errors = Arc::new(AtomicU64::new(0));
        let info = info.clone();
        let (stop_t, errors_t) = (stop.clone(), checksum_errors.clone());
        let thread = std::thread::Builder::new()
            .name("lislam-acquisition".into())
            .spawn(move || {
                let mut clock = sync.map_or_else(ClockMapper::default, ClockMapper::seeded);
                let mut gaps = GapCounter::new(info.spec.period_ms());
                while !stop_t.load(Ordering::Relaxed) {
                    let got = match acquire {
                        Acquire::Stream(_) => client.next_scan(),
                        Acquire::Poll(encoding) => client.poll_scan(&info, encoding),
                    };
                    errors_t.store(client.checksum_errors, Ordering::Relaxed);
                    let arrival = got.map(|scan| {
                        let received = Instant::now();
                        let missed = match acquire {
                            Acquire::Stream(_) => gaps.missed(scan.time_ms),
                            Acquire::Poll(_) => 0,
                        };
                        Arrival {
                            host_s: clock.map(scan.time_ms, host_now()),
                            scan,
                            received,
                            missed,
                        }
                    });
                    let failed = arrival.is_err();
                    if tx.send(arrival).is_err() || failed {
                        return;
                    }
                }
                // Leave the unit quiet for the next program (best effort: it may be gone).
                let _ = client.stop();
            })?;
        Ok(Self {
            sync,
            rx,
            stop,
            checksum_errors,
            thread: Some(thread),
        })
    }

    /// The next scan, waiting at most `timeout`; `Ok(None)` if none came in time.
    pub fn next(&self, timeout: Duration) -> Result<Option<Arrival>, ClientError> {
        match self.rx.recv_timeout(timeout) {
            Ok(r) => r.map(Some),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(ClientError::Io(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "the acquisition thread ended",
            ))),
        }
    }

    /// The `TM` measurement of the unit's clock, if the unit has time adjustment.
    pub fn time_sync(&self) -> Option<TimeSync> {
        self.sync
    }

    /// Scans dropped so far on this connection because a checksum failed.
    pub fn checksum_errors(&self) -> u64 {
        self.checksum_errors.load(Ordering::Relaxed)
    }

    /// Stops acquiring: the thread sends `QT` and ends.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Acquisition {
    fn drop(&mut self) {
        self.halt();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_count_whole_lost_turns_not_jitter() {
        let mut g = GapCounter::new(25.0);
        assert_eq!(g.missed(1000), 0);
        assert_eq!(g.missed(1026), 0);
        assert_eq!(g.missed(1049), 0);
        assert_eq!(g.missed(1100), 1);
        assert_eq!(g.missed(1200), 3);
        // A clock reset (reconnected unit) is not a gap.
        assert_eq!(g.missed(5), 0);
        assert_eq!(g.missed(30), 0);
    }

    #[test]
    fn time_adjustment_and_streaming_over_tcp() {
        use crate::emulator::{serve_tcp, Emulator, Faults, SensorProfile, ServeOptions};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            serve_tcp(&listener, Some(1), ServeOptions::default(), || {
                let mut k = 0u32;
                let feed = move || {
                    k += 1;
                    Some(vec![3000 + k; 682])
                };
                Emulator::new(SensorProfile::urg_04lx(), feed, Faults::default())
            })
        });
        let before = host_now();
        let s = std::net::TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
        let mut c = ScipClient::new(s, 2000);
        let info = c.handshake().unwrap();
        assert_eq!(info.get("LASR"), Some("OFF"));
        let a = Acquisition::start(c, &info, Acquire::Stream(Encoding::Three)).unwrap();
        // The emulated unit's clock starts at 0 when it is connected.
        let sync = a.time_sync().unwrap();
        assert!(sync.round_trip_s < 0.05, "{sync:?}");
        assert!((sync.offset_s - before).abs() < 0.1, "{sync:?} vs {before}");
        let (x, y) = loop {
            if let (Some(x), Some(y)) = (
                a.next(Duration::from_secs(1)).unwrap(),
                a.next(Duration::from_secs(1)).unwrap(),
            ) {
                break (x, y);
            }
        };
        assert_eq!(y.scan.values[0], x.scan.values[0] + 1);
        assert_eq!((x.missed, y.missed), (0, 0));
        // Mapped with the measured offset: the unit's 100 ms, but for the offset
        // tightening when a scan arrives sooner after it was taken than the `TM`
        // exchange implied. Arrivals are never early, so the offset can only fall from
        // the seed towards the true one, by at most what the seed can be off: the
        // exchange's round trip plus one tick of the unit's millisecond clock (`TM`
        // answers whole milliseconds). CI saw 0.14 ms with a round trip that large, and
        // 34 us with a round trip of 5 us (the tick).
        let interval = y.host_s - x.host_s;
        let tick = 0.001;
        assert!(
            interval <= 0.1 + 1e-6 && interval >= 0.1 - sync.round_trip_s - tick - 1e-6,
            "{interval} with a round trip of {} s",
            sync.round_trip_s
        );
        // Stamped when taken: before it arrived, and not long before.
        let lag = host_now() - y.host_s;
        assert!((0.0..0.5).contains(&lag), "{lag}");
        a.stop();
    }
}
