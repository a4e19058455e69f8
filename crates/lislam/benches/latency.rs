//! Latency from the last byte of a UTM-30LX scan (1081 beams, `MD` 3-character
//! encoding, as our emulator frames it) to the updated pose: split the reply off the
//! byte stream, verify its checksums, decode it, and run the pipeline (preprocess,
//! predict, match, lateral-inhibition update) in steady state. `cargo bench -p lislam
//! --bench latency`. Target: median under 2 ms on one core (40 Hz leaves 25 ms).

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion};
use lislam_core::{LaserScan, Pose2, ScanGeometry, Slam, SlamOptions, Stamp};
use lislam_sensors::emulator::{Emulator, Faults, SensorProfile};
use lislam_sensors::scip::{Command, Encoding, Reply, ReplySplitter};

/// Ranges (mm) of a furnished 12 x 9 m hall seen from `pose` by a UTM-30LX.
fn hall(pose: Pose2) -> Vec<u32> {
    let walls = [
        ((-6.0, -4.5), (6.0, -4.5)),
        ((6.0, -4.5), (6.0, 4.5)),
        ((6.0, 4.5), (-6.0, 4.5)),
        ((-6.0, 4.5), (-6.0, -4.5)),
        ((-2.0, 1.0), (-1.0, 1.0)),
        ((-1.0, 1.0), (-1.0, 1.8)),
        ((2.5, -2.0), (3.4, -1.2)),
        ((0.5, 3.0), (1.5, 3.0)),
    ];
    (0..1081)
        .map(|i| {
            let a = pose.theta + (f64::from(i) - 540.0) * std::f64::consts::TAU / 1440.0;
            let (dx, dy) = (a.cos(), a.sin());
            let mut best = f64::INFINITY;
            for ((px, py), (qx, qy)) in walls {
                let (ex, ey) = (qx - px, qy - py);
                let den = dx * ey - dy * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let (wx, wy) = (px - pose.x, py - pose.y);
                let t = (wx * ey - wy * ex) / den;
                let u = (wx * dy - wy * dx) / den;
                if t > 0.0 && (0.0..=1.0).contains(&u) {
                    best = best.min(t);
                }
            }
            if best.is_finite() && best < 30.0 {
                (best * 1000.0).round() as u32
            } else {
                1 // error code: no echo
            }
        })
        .collect()
}

fn geometry() -> ScanGeometry {
    ScanGeometry {
        angle_min: -540.0 * std::f64::consts::TAU / 1440.0,
        angle_increment: std::f64::consts::TAU / 1440.0,
        beams: 1081,
        range_min: 0.1,
        range_max: 30.0,
        robot_from_sensor: Pose2::IDENTITY,
    }
}

/// The byte stream of `n` streamed scans of a slow walk through the hall.
fn stream(n: usize) -> Vec<Vec<u8>> {
    let mut k = 0usize;
    let feed = move || {
        let t = k as f64 * 0.025;
        k += 1;
        Some(hall(Pose2::new(
            -2.0 + 0.3 * t.sin(),
            -1.0 + 0.2 * t,
            0.4 * (0.5 * t).sin(),
        )))
    };
    let mut emu = Emulator::new(SensorProfile::utm_30lx(), feed, Faults::default());
    let mut out = Vec::new();
    let line = |c: &Command| {
        let mut b = c.to_bytes();
        b.pop(); // the LF: the emulator takes command lines
        b
    };
    emu.handle(&line(&Command::Bm), 0, &mut out);
    let md = Command::Stream {
        start: 0,
        end: 1080,
        cluster: 1,
        interval: 0,
        scans: 0,
        encoding: Encoding::Three,
    };
    out.clear();
    emu.handle(&line(&md), 0, &mut out);
    let mut replies = Vec::new();
    let mut now = 0;
    while replies.len() < n && now < 1_000_000 {
        now += 25;
        let mut bytes = Vec::new();
        if emu.poll(now, &mut bytes) && !bytes.is_empty() {
            replies.push(bytes);
        }
    }
    replies
}

fn to_scan(splitter: &mut ReplySplitter, bytes: &[u8], stamp: Stamp) -> LaserScan {
    splitter.feed(bytes);
    let reply = splitter.next_reply().expect("a whole reply");
    let data = Reply::parse(&reply).unwrap().scan(Encoding::Three).unwrap();
    LaserScan {
        stamp,
        geometry: geometry(),
        ranges: data
            .values
            .iter()
            .map(|v| if *v < 20 { 0.0 } else { *v as f32 / 1000.0 })
            .collect(),
        odometry: None,
    }
}

fn bench(c: &mut Criterion) {
    let replies = stream(400);
    let mut splitter = ReplySplitter::new();
    let mut slam = Slam::new(SlamOptions::default()).unwrap();
    // Warm up: a map of the hall from the first 200 scans.
    for (k, r) in replies.iter().take(200).enumerate() {
        let scan = to_scan(&mut splitter, r, Stamp::from_micros(k as i64 * 25_000));
        slam.process(&scan);
    }
    let mut k = 200usize;
    c.bench_function("utm30lx_last_byte_to_pose", |b| {
        b.iter(|| {
            let r = &replies[200 + k % 200];
            let scan = to_scan(&mut splitter, r, Stamp::from_micros(k as i64 * 25_000));
            k += 1;
            slam.process(&scan)
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
