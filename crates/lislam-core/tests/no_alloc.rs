//! The per-scan path allocates nothing in steady state: once the map's tiles exist and
//! the buffers have grown, matching and updating a scan touches no allocator.

// A counting allocator needs `unsafe impl GlobalAlloc`; it only forwards to the system
// allocator.
#![allow(unsafe_code)]
// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lislam_core::{LaserScan, Pose2, ScanGeometry, Slam, SlamOptions, Stamp, UpdaterKind};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A 682-beam scan of a 6 x 4 m box with a pillar, from `pose`.
fn scan(pose: Pose2, k: i64) -> LaserScan {
    let geometry = ScanGeometry {
        angle_min: (44.0 - 384.0) * std::f64::consts::TAU / 1024.0,
        angle_increment: std::f64::consts::TAU / 1024.0,
        beams: 682,
        range_min: 0.02,
        range_max: 5.6,
        robot_from_sensor: Pose2::IDENTITY,
    };
    let ranges = (0..682)
        .map(|i| {
            let a = pose.theta + geometry.angle(i);
            let (dx, dy) = (a.cos(), a.sin());
            let mut t = f64::INFINITY;
            for (n, d) in [(dx, 3.013 - pose.x), (-dx, 2.987 + pose.x)] {
                if n > 1e-9 {
                    t = t.min(d / n);
                }
            }
            for (n, d) in [(dy, 2.007 - pose.y), (-dy, 1.991 + pose.y)] {
                if n > 1e-9 {
                    t = t.min(d / n);
                }
            }
            let (cx, cy) = (1.0 - pose.x, 0.5 - pose.y);
            let b = cx * dx + cy * dy;
            let disc = b * b - (cx * cx + cy * cy - 0.04);
            if disc > 0.0 && b - disc.sqrt() > 0.0 {
                t = t.min(b - disc.sqrt());
            }
            t as f32
        })
        .collect();
    LaserScan {
        stamp: Stamp::from_micros(k * 100_000),
        geometry,
        ranges,
        odometry: None,
    }
}

#[test]
fn steady_state_scans_do_not_allocate() {
    for kind in [UpdaterKind::LateralInhibition, UpdaterKind::LogOdds] {
        let mut o = SlamOptions::default();
        o.updater.kind = kind;
        let mut slam = Slam::new(o).unwrap();
        // A sensor swaying back and forth over the same area.
        let poses: Vec<Pose2> = (0..40)
            .map(|k| {
                let s = (f64::from(k) * 0.3).sin();
                Pose2::new(0.1 * s, 0.05 * s, 0.1 * s)
            })
            .collect();
        let scans: Vec<LaserScan> = (0..200)
            .map(|k| scan(poses[k % poses.len()], k as i64))
            .collect();
        for s in &scans[..120] {
            slam.process(s);
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for s in &scans[120..] {
            slam.process(s);
        }
        let after = ALLOCATIONS.load(Ordering::Relaxed);
        assert_eq!(
            after - before,
            0,
            "{kind:?}: {} allocations in 80 scans",
            after - before
        );
        assert_eq!(slam.stats().rejected, 0);
    }
}
