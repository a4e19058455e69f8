//! The per-scan path allocates nothing in steady state: once the map's tiles exist and
//! the buffers have grown, matching and updating a scan touches no allocator.

// A counting allocator needs `unsafe impl GlobalAlloc`; it only forwards to the system
// allocator.
#![allow(unsafe_code)]
// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lislam_core::{LaserScan, Pose2, Slam, SlamOptions, UpdaterKind};

mod support;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use support::urg_box_scan as scan;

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
