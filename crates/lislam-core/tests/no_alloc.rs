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
use std::sync::Mutex;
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

/// The counter is the process's: the tests take turns.
static TURN: Mutex<()> = Mutex::new(());

/// A sensor swaying back and forth over the same area, `n` scans.
fn swaying(n: usize) -> Vec<LaserScan> {
    let poses: Vec<Pose2> = (0..40)
        .map(|k| {
            let s = (f64::from(k) * 0.3).sin();
            Pose2::new(0.1 * s, 0.05 * s, 0.1 * s)
        })
        .collect();
    (0..n)
        .map(|k| scan(poses[k % poses.len()], k as i64))
        .collect()
}

#[test]
fn steady_state_scans_do_not_allocate() {
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    for kind in [UpdaterKind::LateralInhibition, UpdaterKind::LogOdds] {
        let mut o = SlamOptions::default();
        o.updater.kind = kind;
        let mut slam = Slam::new(o).unwrap();
        let scans = swaying(200);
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

/// With loop closure (the default mode) a scan that is not a node allocates nothing
/// either, and a node only its own record: its points and the box that holds them
/// (dropped when its submap is trimmed), and now and then the pose graph's lists
/// growing. What allocates besides is the map growing (a new submap's first tiles)
/// and the backend's own work: a submap frozen, a loop search, an optimisation, a
/// trim.
#[test]
fn steady_state_scans_allocate_only_the_nodes_own_record_with_loop_closure() {
    use lislam_core::global::{GlobalSlam, LoopClosureOptions};
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let mut slam = GlobalSlam::new(SlamOptions::default(), LoopClosureOptions::default()).unwrap();
    let scans = swaying(400);
    for s in &scans[..200] {
        slam.process(s).unwrap();
    }
    // The backend's counters, and the tiles of the submaps being drawn: a scan
    // that lays new tiles, as the first drawn into a new submap does, grows the
    // map.
    let work = |slam: &GlobalSlam| {
        let st = slam.stats();
        let counters = (
            st.submaps,
            st.submap_bytes,
            st.searches,
            st.optimizations,
            st.trimmed,
        );
        let tiles: Vec<(usize, usize)> = slam
            .frontend()
            .active_submaps()
            .iter()
            .map(|s| (s.id, s.grid.tiles().count()))
            .collect();
        (counters, tiles)
    };
    // Of the scans in which the backend did none of its own work: allocations of
    // those that were not nodes, and of those that were.
    let (mut scan_allocations, mut quiet_scans) = (0, 0);
    let mut node_allocations = Vec::new();
    for s in &scans[200..] {
        let before = (work(&slam), ALLOCATIONS.load(Ordering::Relaxed));
        let out = slam.process(s).unwrap();
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before.1;
        if work(&slam) != before.0 {
            continue;
        }
        if out.node {
            node_allocations.push(allocations);
        } else {
            scan_allocations += allocations;
            quiet_scans += 1;
        }
    }
    assert_eq!(scan_allocations, 0, "{quiet_scans} scans");
    // Measured: none of 136 such scans allocated; of 54 nodes 51 allocated 2, two 3
    // and one 8 (the graph's lists doubling), a mean of 2.15, where each node had
    // also collected the submaps it went into in a list of its own (a mean of 3.15).
    let nodes = node_allocations.len();
    let mean = node_allocations.iter().sum::<usize>() as f64 / nodes as f64;
    assert!(
        quiet_scans > 100 && nodes > 40 && node_allocations.iter().all(|a| *a >= 2),
        "{quiet_scans} scans, {node_allocations:?}"
    );
    assert!(mean <= 2.25, "{mean}: {node_allocations:?}");
}
