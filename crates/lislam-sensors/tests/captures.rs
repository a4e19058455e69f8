//! The SCIP decoder on real replies recorded from URG-04LX-UG01 units
//! (`../shared/data/scip-captures`, see its PROVENANCE.md).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lislam_sensors::scip::{Encoding, Reply, ReplySplitter};
use std::path::{Path, PathBuf};

fn capture(name: &str) -> Option<Vec<u8>> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/scip-captures");
    if !d.is_dir() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but {} is missing", d.display());
        }
        eprintln!("SKIPPED: {} not found", d.display());
        return None;
    }
    let p: PathBuf = d.join(name);
    Some(std::fs::read(&p).unwrap())
}

#[test]
fn full_gd_scan() {
    let Some(bytes) = capture("urg04lx-ug01-gd.bin") else {
        return;
    };
    let r = Reply::parse(&bytes).unwrap();
    assert_eq!(r.echo, b"GD0044072501".to_vec());
    assert_eq!(r.status_str(), "00");
    let scan = r.scan(Encoding::Three).unwrap();
    assert_eq!(scan.timestamp, 11_149_560);
    assert_eq!(scan.values.len(), 682);
    assert_eq!(scan.values.iter().copied().max(), Some(5461));
    let errors: Vec<u32> = scan.values.iter().copied().filter(|v| *v < 20).collect();
    assert!(errors.contains(&6) && errors.contains(&7), "{errors:?}");
    // Fed one byte at a time, the stream gives the same reply.
    let mut s = ReplySplitter::new();
    let mut got = None;
    for b in &bytes {
        s.feed(std::slice::from_ref(b));
        if let Some(x) = s.next_reply() {
            got = Some(x);
        }
    }
    assert_eq!(Reply::parse(&got.unwrap()).unwrap(), r);
    // One flipped character anywhere in the data is caught by its line's checksum.
    let mut bad = bytes.clone();
    let i = bytes.len() / 2;
    bad[i] = if bad[i] == b'0' { b'1' } else { b'0' };
    assert!(Reply::parse(&bad).is_err());
}

#[test]
fn version_reply() {
    let Some(bytes) = capture("urg04lx-ug01-vv.bin") else {
        return;
    };
    let r = Reply::parse(&bytes).unwrap();
    let p = r.params();
    let keys: Vec<&str> = p.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, ["VEND", "PROD", "FIRM", "PROT", "SERI"]);
    assert!(p[1].1.contains("URG-04LX-UG01"));
    assert_eq!(p[3].1, "SCIP 2.0");
}

#[test]
fn laser_already_on_and_scip20_already_set() {
    let Some(bm) = capture("urg04lx-ug01-bm-already-on.bin") else {
        return;
    };
    assert_eq!(Reply::parse(&bm).unwrap().status_str(), "02");
    let Some(s) = capture("urg04lx-ug01-scip20-already.bin") else {
        return;
    };
    assert_eq!(Reply::parse(&s).unwrap().status_str(), "0E");
}
