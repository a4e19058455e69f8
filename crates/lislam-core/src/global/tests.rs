//! Global SLAM on the simulator's worlds: loops closed and every edge right, look-alike
//! rooms and featureless corridors refused, submaps bounded over laps, a lost sensor
//! found again.

use super::*;

/// A 12 x 8 m floor with an inner block and some furniture, so that places differ.
fn walls() -> Vec<(Point2, Point2)> {
    let p = Point2::new;
    vec![
        (p(0.0, 0.0), p(12.0, 0.0)),
        (p(12.0, 0.0), p(12.0, 8.0)),
        (p(12.0, 8.0), p(0.0, 8.0)),
        (p(0.0, 8.0), p(0.0, 0.0)),
        (p(3.0, 3.0), p(9.0, 3.0)),
        (p(9.0, 3.0), p(9.0, 5.0)),
        (p(9.0, 5.0), p(3.0, 5.0)),
        (p(3.0, 5.0), p(3.0, 3.0)),
        (p(1.0, 1.0), p(1.6, 1.0)),
        (p(10.5, 6.5), p(11.0, 7.2)),
        (p(6.0, 7.3), p(6.6, 7.3)),
        (p(11.3, 1.5), p(11.3, 2.2)),
    ]
}

fn scan_in(w: &[(Point2, Point2)], range_max: f64, pose: Pose2, stamp: Stamp) -> LaserScan {
    crate::test_world::scan_360(w, range_max, pose, stamp)
}

/// Two laps around the inner block, optimising every 5 nodes in line or in the
/// background.
fn two_laps(background: bool) -> (GlobalSlam, Vec<Pose2>) {
    laps(2, background)
}

/// The corners of `n` laps around the inner block, back at the first.
fn lap_waypoints(n: usize) -> Vec<(f64, f64)> {
    let corners = [(1.5, 1.5), (10.5, 1.5), (10.5, 6.5), (1.5, 6.5)];
    std::iter::repeat_n(corners, n)
        .flatten()
        .chain(corners[..1].iter().copied())
        .collect()
}

/// `n` laps around the inner block.
fn laps(n: usize, background: bool) -> (GlobalSlam, Vec<Pose2>) {
    laps_with(
        n,
        LoopClosureOptions {
            background,
            ..lap_options()
        },
    )
}

/// As [`laps`], with `options`.
fn laps_with(n: usize, options: LoopClosureOptions) -> (GlobalSlam, Vec<Pose2>) {
    run(&walls(), 20.0, &path(&lap_waypoints(n), 0.4), options, None)
}

/// The options of [`laps`]: 20-node submaps, every node searched, optimised every 5.
fn lap_options() -> LoopClosureOptions {
    LoopClosureOptions {
        submap_nodes: 20,
        // 20 nodes 0.4 m apart.
        min_travel_gap: 8.0,
        sample_every: 1,
        optimize_every: 5,
        ..LoopClosureOptions::default()
    }
}

/// A finished submap's searches for older nodes are spread over the nodes after it:
/// at once, the scan that finishes a submap makes them all; spread over half the
/// nodes between two submaps' ends, no scan makes many more than a node's own, every
/// one queued is made by the end of the run, and the loops closed are as right.
/// Asked to spread them over more nodes than submaps take to finish, it spreads
/// them over fewer, and the optimisations that wait for the queue still run.
#[test]
fn a_finished_submaps_searches_are_spread_over_the_nodes_after_it() {
    let truth = path(&lap_waypoints(2), 0.4);
    let spread = |nodes| {
        let options = LoopClosureOptions {
            spread_submap_searches: nodes,
            ..lap_options()
        };
        run(&walls(), 20.0, &truth, options, None)
    };
    // 20-node submaps: one finishes every 10 nodes.
    let (at_once, _) = spread(0);
    let (spread_5, per_scan) = spread(5);
    let (a, s) = (*at_once.stats(), *spread_5.stats());
    // Measured: 21 searches in one scan at once (6 a node's own), 6 spread.
    let own = lap_options().max_searches_per_node;
    assert!(a.most_searches_in_a_scan > own + 10, "{a:?}");
    let share = a.most_searches_in_a_scan.div_ceil(5);
    assert!(s.most_searches_in_a_scan <= own + share, "{a:?} {s:?}");
    assert!(spread_5.queued.is_empty());
    assert!(s.searches * 10 >= a.searches * 9, "{a:?} {s:?}");
    assert!(s.loops >= 10, "{s:?}");
    for (e, err) in loop_errors(&spread_5, &per_scan) {
        assert!(
            err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
            "{e:?}: {err:?}"
        );
    }
    assert!(worst_error(&spread_5, &per_scan) < 0.1);
    // Spread over more nodes than submaps take to finish, the queue would never
    // empty, and the optimisations would run only when late (untrimmed, asked for
    // 30 nodes: 6 of the 29 made at once); one less than the interval is used, so an
    // optimisation runs at least every `optimize_every` + that many nodes (measured:
    // 15).
    let options = LoopClosureOptions {
        spread_submap_searches: 30,
        trim_coverage: 2.0,
        ..lap_options()
    };
    let spread_used = options.searches_spread();
    assert_eq!(spread_used, 9);
    let late = *run(&walls(), 20.0, &truth, options, None).0.stats();
    let every = options.optimize_every + spread_used;
    assert!(late.optimizations >= late.nodes / every, "{late:?}");
}

/// A fast sensor's nodes, 10 cm apart here, are searched for loops only where the
/// frontend moved 0.3 m or turned 0.15 rad from the last node searched: a fraction of
/// the searches, and the loops closed as right and the trajectory as close.
#[test]
fn nodes_near_the_last_one_searched_are_not_searched() {
    let truth = path(&lap_waypoints(2), 0.1);
    let with = |search_min_motion| {
        let options = LoopClosureOptions {
            // 40 nodes 0.1 m apart.
            submap_nodes: 40,
            search_min_motion,
            ..lap_options()
        };
        run(&walls(), 20.0, &truth, options, None)
    };
    let (every, _) = with([0.0, 0.0]);
    let (spaced, per_scan) = with([0.3, 0.15]);
    let (e, s) = (*every.stats(), *spaced.stats());
    // Measured: 825 searches against 1,753, 799 loop edges against 1,682, the
    // worst scan 0.013 m off.
    assert!(s.searches * 2 < e.searches, "{e:?} {s:?}");
    assert!(s.loops * 3 > e.loops, "{e:?} {s:?}");
    for (edge, err) in loop_errors(&spaced, &per_scan) {
        assert!(
            err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
            "{edge:?}: {err:?}"
        );
    }
    assert!(worst_error(&spaced, &per_scan) < 0.05);
    // The nodes that made loop edges, in order, each far enough from the one before.
    let scans: Vec<usize> = spaced.node_scans().collect();
    let mut looped: Vec<usize> = spaced.loop_edges().iter().map(|e| e.to).collect();
    looped.sort_unstable();
    looped.dedup();
    for w in looped.windows(2) {
        let d = per_scan[scans[w[0]]].between(per_scan[scans[w[1]]]);
        assert!(
            d.translation().norm() > 0.25 || d.theta.abs() > 0.12,
            "nodes {w:?}: {d:?}"
        );
    }
}

/// A node whose scan restarted the submaps (a jump to the whole map's answer the
/// frontend could not be sure of) is tied to the one before loosely, under the
/// robust loss, and by its odometry although the odometry edges are off; any
/// other node firmly, by the frontend alone.
#[test]
fn a_restarted_node_is_tied_loosely_and_by_its_odometry() {
    let truth = path(&lap_waypoints(1), 0.4);
    let options = LoopClosureOptions::default();
    assert!(!options.odometry.enabled);
    let (mut slam, _) = run(&walls(), 20.0, &truth[..8], options, Some(1.0));
    let into = |slam: &mut GlobalSlam, k: usize, restarted: bool| {
        let mut scan = scan_in(&walls(), 20.0, truth[k], Stamp::from_micros(k as i64));
        scan.odometry = Some(truth[k]);
        slam.add_node(&scan, truth[k], restarted).unwrap();
        let to = slam.nodes.last().map(|n| n.vertex).unwrap();
        let edges: Vec<Edge> = slam
            .graph
            .edges()
            .iter()
            .filter(|e| e.to == to && !slam.submaps.iter().flatten().any(|s| s.vertex == e.from))
            .copied()
            .collect();
        edges
    };
    let diagonal = |e: &Edge| [0, 1, 2].map(|k| e.sqrt_information[(k, k)]);
    let firm = options.frontend_sigma.map(|s| 1.0 / s);
    let edges = into(&mut slam, 8, false);
    assert_eq!(edges.len(), 1, "{edges:?}");
    assert!(!edges[0].robust && diagonal(&edges[0]) == firm, "{edges:?}");
    let edges = into(&mut slam, 9, true);
    assert_eq!(edges.len(), 2, "{edges:?}");
    let f = options.restart_edge_sigma_factor;
    let loose = firm.map(|u| u / f);
    let frontend = edges.iter().find(|e| diagonal(e) == loose);
    assert!(frontend.is_some_and(|e| e.robust), "{edges:?}");
    let odometry = edges.iter().find(|e| diagonal(e) != loose);
    let step = truth[8].between(truth[9]);
    assert!(
        odometry.is_some_and(|e| e.robust && (e.measurement.x - step.x).abs() < 1e-9),
        "{edges:?}"
    );
}

/// On the second lap every node is searched in the first lap's submaps; the loop
/// edges found must agree with the truth, and the trajectory must stay on it.
#[test]
fn closes_loops_on_a_second_lap_and_every_edge_is_right() {
    let (slam, per_scan) = two_laps(false);
    let stats = *slam.stats();
    assert!(stats.loops >= 10, "{stats:?}");
    assert_eq!(slam.loop_edges().len(), stats.loops);
    for (e, err) in loop_errors(&slam, &per_scan) {
        assert!(
            err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
            "{e:?}: {err:?}"
        );
    }
    let worst = worst_error(&slam, &per_scan);
    assert!(worst < 0.1, "worst trajectory error {worst}");
    assert!(slam.render().unwrap().known_bounds().is_some());
    // Seen from the submap's node nearest the match, each edge is as right, and
    // that node is no farther from the match than the submap's first.
    let stamps: Vec<Stamp> = slam.node_stamps().collect();
    let scans: Vec<usize> = slam.node_scans().collect();
    for e in slam.loop_edges() {
        let truth = per_scan[scans[e.near]].between(per_scan[scans[e.to]]);
        let err = truth.between(e.near_from_node);
        assert!(
            err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
            "{e:?}"
        );
        let (near, first) = (e.near_from_node.translation(), e.measurement.translation());
        assert!(near.norm() <= first.norm() + 1e-9, "{e:?}");
        assert_eq!(scans[e.to], (stamps[e.to].0 / 100_000_000) as usize);
    }
}

/// The floor with its east wall opened on a featureless corridor 30 m long, and
/// `laps` laps through the room and 21 m down the corridor and back.
fn room_and_corridor_laps(laps: usize) -> (Vec<(Point2, Point2)>, Vec<Pose2>) {
    let p = Point2::new;
    let mut world = crate::test_world::floor();
    // The floor's east wall opens at y 2-4 on a corridor 30 m long.
    world.retain(|(a, b)| !(a.x == 10.0 && b.x == 10.0));
    world.extend([
        (p(10.0, 0.0), p(10.0, 2.0)),
        (p(10.0, 4.0), p(10.0, 7.0)),
        (p(10.0, 2.0), p(40.0, 2.0)),
        (p(10.0, 4.0), p(40.0, 4.0)),
        (p(40.0, 2.0), p(40.0, 4.0)),
    ]);
    let lap = [
        (1.0, 1.5),
        (9.0, 1.5),
        (9.0, 3.0),
        (30.0, 3.0),
        (9.0, 3.0),
        // North of the pillar at (3-3.6, 5.5-6.1).
        (9.0, 6.5),
        (1.0, 6.5),
        (1.0, 1.5),
    ];
    let wp: Vec<(f64, f64)> = std::iter::repeat_n(lap, laps).flatten().collect();
    (world, path(&wp, 0.4))
}

/// `laps` of [`room_and_corridor_laps`] in 10-node submaps, odometry 2 % long,
/// the nodes of every pass trimmed against a kept submap leaving the graph
/// (`keep_nodes_of_passes` 0), with `options` as set: the run's stats, the worst
/// scan's error (m), and whether the graph is still in one piece.
fn corridor_run(laps: usize, options: LoopClosureOptions) -> (LoopStats, f64, bool) {
    let (world, truth) = room_and_corridor_laps(laps);
    let options = LoopClosureOptions {
        submap_nodes: 10,
        min_travel_gap: 6.0,
        keep_nodes_of_passes: 0,
        ..options
    };
    let (slam, per_scan) = run(&world, 8.0, &truth, options, Some(1.02));
    let worst = worst_error(&slam, &per_scan);
    (*slam.stats(), worst, connected(&slam.graph))
}

/// Without `trim_after_trimmed`, the corridor submaps no loop edge ties are
/// trimmed once `untied_trim_depth` kept submaps cover them: the corridor has been
/// kept that often already.
#[test]
fn an_untied_submap_kept_often_enough_already_is_trimmed() {
    let kept = |depth: usize| {
        let options = LoopClosureOptions {
            trim_after_trimmed: false,
            untied_trim_depth: depth,
            ..LoopClosureOptions::default()
        };
        let (stats, worst, _) = corridor_run(5, options);
        (stats, worst)
    };
    let (off, w0) = kept(0);
    let (on, w1) = kept(3);
    // Measured: 25 kept (12.6 MB) against 107 (19.0 MB), 194 trimmed against 112,
    // the worst scan 0.33 m off against 0.16 m (with a finished submap's searches
    // made at once: 25 against 107, 19.2 MB, 0.27 against 0.22 m); before loop candidates were checked for points hit from behind, 22 (12.0
    // MB) against 105 (18.8 MB; 14.2 against 26.7 MB with f32 cells, 15.1
    // against 40.5 MB while every kept submap held its matching pyramid, which is
    // now dropped with its max-grids), 197 trimmed against 114. The price: the
    // worst scan 0.27 m off against 0.22 m (0.80 against 0.36 m before the
    // check), the corridor's nodes hanging where odometry 2 % long put them, with
    // fewer submaps there to close loops on.
    assert!(
        on.submaps * 3 < off.submaps && 3 * on.submap_bytes < 2 * off.submap_bytes,
        "{on:?} {off:?}"
    );
    assert!(w1 < 0.85 && w0 < 0.37, "worst {w1} m with, {w0} m without");
}

/// Laps through a furnished room and down a featureless corridor off it: once a
/// pass's room submaps are trimmed and their nodes have left the graph, the
/// corridor submap after them, whose loop matches are ambiguous, goes too with
/// `trim_after_trimmed`, and is kept without.
#[test]
fn the_untied_submap_after_a_trimmed_pass_is_trimmed_too() {
    let trimmed = |on: bool| {
        let options = LoopClosureOptions {
            trim_after_trimmed: on,
            untied_trim_depth: 0,
            ..LoopClosureOptions::default()
        };
        let (stats, worst, _) = corridor_run(4, options);
        (stats, worst)
    };
    let (on, w1) = trimmed(true);
    let (off, w0) = trimmed(false);
    // Measured: 105 trimmed against 88, the kept holding 15.1 against 17.2 MB (in
    // 16-bit cells); the worst scan 0.248 m off against 0.272 m (with a finished
    // submap's searches made at once, 103 against 88, 15.2 MB, 0.193 against 0.239
    // m; before the
    // untied submap's nodes left the graph after three submaps,
    // `hang_untied_after`, 93 trimmed, 15.9 MB, 0.231 m; hanging them at once, in
    // a build that had it, not kept, 0.264 m; before loop
    // candidates were checked for points hit from behind: 93 against 90, 16.1
    // against 16.9 MB, 0.368 against 0.464 m in the
    // corridor, where odometry runs 2 % long; 0.355 against 0.395 m with f32
    // cells, when the run without was asserted under 0.42 m: the claim is the
    // comparison). Before trimmed runs were bridged from their hosts (see
    // `bridge`) it was 0.36 against 0.33 m, the price of fewer submaps to close
    // loops on; with the nodes after a trimmed run held where it hangs, the
    // trimming no longer costs the corridor anything.
    assert!(
        on.trimmed > off.trimmed && on.submap_bytes < off.submap_bytes,
        "{on:?} {off:?}"
    );
    assert!(w1 < 0.37 && w1 <= w0, "worst {w1} m with, {w0} m without");
}

/// The nodes of an untied submap trimmed after a trimmed pass leave the graph a
/// few submaps later (`hang_untied_after`), so that the graph stops growing lap
/// by lap; the corridor, where they hang as they were, pays a little for it.
#[test]
fn untied_trimmed_submaps_leave_the_graph_a_few_submaps_later() {
    let graph = |after: usize| {
        let options = LoopClosureOptions {
            untied_trim_depth: 0,
            hang_untied_after: after,
            ..LoopClosureOptions::default()
        };
        let (stats, worst, connected) = corridor_run(5, options);
        assert!(connected, "the graph fell apart");
        (stats, worst)
    };
    let (on, w1) = graph(3);
    let (off, w0) = graph(0);
    let in_graph = |s: &LoopStats| s.nodes - s.removed;
    // Measured: 450 of 1094 nodes in the graph against 570, 85 submaps kept
    // against 100 (134 trimmed against 119: with those nodes gone, the ones
    // after them are trimmed more often); the worst scan 0.214 m off against
    // 0.289 m (with a finished submap's searches made at once: 460 nodes, 87
    // submaps, 0.275 against 0.241 m). With 1, 5, 10 and 20 submaps' wait (at once): 145, 485, 485 and 510 nodes,
    // worst 0.257, 0.323, 0.373 and 0.256 m.
    assert!(
        6 * in_graph(&on) < 5 * in_graph(&off) && on.submaps < off.submaps,
        "{on:?} {off:?}"
    );
    assert!(w1 < 0.3 && w0 < 0.3, "worst {w1} m with, {w0} m without");
}

/// Whether every vertex still in the graph is joined to the first by edges.
fn connected(graph: &PoseGraph) -> bool {
    let mut reached = vec![false; graph.len()];
    let Some(first) = (0..graph.len()).find(|v| !graph.is_removed(*v)) else {
        return true;
    };
    reached[first] = true;
    let mut grew = true;
    while grew {
        grew = false;
        for e in graph.edges() {
            if reached[e.from] != reached[e.to] {
                (reached[e.from], reached[e.to]) = (true, true);
                grew = true;
            }
        }
    }
    (0..graph.len()).all(|v| graph.is_removed(v) || reached[v])
}

/// `laps` laps of the inner block in 10-node submaps with no loop edge and no
/// trimming of its own, for the trims a test makes by hand.
fn untrimmed_laps(laps: usize) -> GlobalSlam {
    let options = LoopClosureOptions {
        submap_nodes: 10,
        min_score: 1.1,
        trim_coverage: 2.0,
        keep_nodes_of_passes: 0,
        final_passes: 0,
        ..LoopClosureOptions::default()
    };
    let (slam, _) = run(
        &walls(),
        20.0,
        &path(&lap_waypoints(laps), 0.4),
        options,
        None,
    );
    slam
}

/// A submap kept when finished may be trimmed at a later check, after the two
/// following it were (see [`LoopClosureOptions::recheck_optimizations`]): the
/// nodes it shares with the next then leave the graph, and beyond them lie nodes
/// that left before. The frontend edges must bridge both runs at once, or the
/// graph falls in two, the later part held by loop edges alone.
#[test]
fn trimming_out_of_order_keeps_the_graph_in_one_piece() {
    let mut slam = untrimmed_laps(1);
    let finished = slam.stats().submaps;
    assert!(finished >= 6, "{finished} finished submaps");
    assert!(connected(&slam.graph));
    // Submap 0 hosts; 3 and 4 go, then 2 (whose nodes shared with 3 leave now).
    for sid in [3, 4, 2] {
        slam.trim(
            sid,
            Trim {
                host: Some(0),
                cover: None,
            },
        );
    }
    assert!(slam.stats.removed > 0, "{:?}", slam.stats);
    assert!(connected(&slam.graph), "the graph fell in two");
}

/// Trims the submaps `sids` in order, each hung from the first submap.
fn trim_onto_the_first(slam: &mut GlobalSlam, sids: std::ops::RangeInclusive<usize>) {
    for sid in sids {
        let host = Some(0);
        slam.trim(sid, Trim { host, cover: None });
    }
}

/// Trimming pass after pass along one stretch: each run of nodes leaving the graph
/// is bridged from where the node before it hangs (the host), not from the last
/// node still in the graph before the whole stretch, whose one weak edge would
/// then span the stretch's drift (on the README's walk the newest nodes, held by
/// it alone along a corridor, were moved 10 m).
#[test]
fn a_trimmed_stretch_is_bridged_from_its_host() {
    let mut slam = untrimmed_laps(2);
    let finished = slam.stats().submaps;
    assert!(finished >= 10, "{finished} finished submaps");
    trim_onto_the_first(&mut slam, 3..=8);
    assert!(slam.stats.removed >= 20, "{:?}", slam.stats);
    assert!(connected(&slam.graph));
    let node_of: std::collections::HashMap<usize, usize> = slam
        .nodes
        .iter()
        .enumerate()
        .map(|(k, n)| (n.vertex, k))
        .collect();
    for e in slam.graph.edges().iter().filter(|e| !e.robust) {
        if let (Some(a), Some(b)) = (node_of.get(&e.from), node_of.get(&e.to)) {
            assert!(a.abs_diff(*b) <= 10, "a frontend edge over nodes {a}..{b}");
        }
    }
}

/// A bridge over nodes leaving the graph stands in for the frontend edges along
/// them: where one of those was held loosely, into a node whose scan restarted the
/// submaps, so is the bridge, or trimming would hold the jump as firmly as any
/// step.
#[test]
fn a_bridge_over_a_restarted_node_is_as_loose_as_the_edge_into_it() {
    let trimmed = |marked: Option<usize>| {
        let mut slam = untrimmed_laps(2);
        slam.restarted.extend(marked);
        trim_onto_the_first(&mut slam, 3..=8);
        slam
    };
    // In the last submap trimmed, among the nodes it shared with the one before:
    // they leave with it, and the node after them stays in the graph (the next
    // submap holds it), so the bridge over them stays too. (A bridge over nodes
    // of an earlier submap gives way to one from where they hang.)
    let plain = trimmed(None);
    let marked = plain
        .submaps
        .get(8)
        .and_then(|r| r.as_ref())
        .map(|r| r.first_node + 1)
        .unwrap();
    assert!(plain.nodes.get(marked).unwrap().anchor.is_some());
    let loose = trimmed(Some(marked));
    let f = loose.options.restart_edge_sigma_factor;
    let (a, b) = (plain.graph.edges(), loose.graph.edges());
    assert_eq!(a.len(), b.len());
    let node_of = |v: usize| plain.nodes.iter().position(|n| n.vertex == v);
    let mut differ = 0;
    for (p, l) in a.iter().zip(b) {
        assert_eq!((p.from, p.to, p.measurement), (l.from, l.to, l.measurement));
        if p == l {
            continue;
        }
        differ += 1;
        assert!(!p.robust && l.robust, "{p:?} {l:?}");
        let ratio = p.sqrt_information[(0, 0)] / l.sqrt_information[(0, 0)];
        assert!((ratio - f).abs() < 1e-9, "{ratio}");
        assert!(node_of(p.to).is_some_and(|k| k > marked), "{p:?}");
    }
    assert!(differ >= 1);
}

/// Submaps of a few nodes hold a fraction of what a 20 m scan sees from a few
/// metres away: scored over every point, a right match sinks below `min_score`;
/// over the points on cells the submap observed, it is found.
#[test]
fn small_submaps_are_searched_with_the_points_they_can_explain() {
    let wp = lap_waypoints(2);
    let loops = |known: bool| {
        let options = LoopClosureOptions {
            submap_nodes: 4,
            min_travel_gap: 8.0,
            sample_every: 1,
            optimize_every: 5,
            search_known_points: known,
            ..LoopClosureOptions::default()
        };
        let (slam, truth) = run(&walls(), 20.0, &path(&wp, 0.4), options, None);
        (*slam.stats(), worst_error(&slam, &truth))
    };
    let (with, w1) = loops(true);
    let (without, w0) = loops(false);
    // Measured at `min_score` 0.35: 1039 candidates pass their checks against
    // 589, 970 loop edges against 579, worst error 0.0123 against 0.0085 m, and
    // 64 candidates refused as implausible or hit from behind against 93 (with a
    // finished submap's searches made at once: 1083 against 605, 824 against 569,
    // 0.0106 against 0.0082 m, 60 against 97). At 0.4
    // the all-points search also held the trajectory worse (worst 0.0156 against
    // 0.0106 m); at 0.35 it finds enough right matches in this toy to hold it, so
    // what is asserted is what the option is for, finding the matches, with the
    // known points' edges right (on the logs they still pay in accuracy: see
    // `LoopClosureOptions::min_score`). Before candidates were checked for points
    // hit from behind (at 0.4): 2529 edges against 1491, worst 0.014 against
    // 0.023 m.
    let refused = |s: &LoopStats| s.implausible + s.seen_from_behind;
    assert!(
        10 * with.candidates > 15 * without.candidates
            && 10 * with.loops > 13 * without.loops
            && w1 < 0.015
            && refused(&with) < refused(&without),
        "{with:?} {w1} against {without:?} {w0}"
    );
}

/// Two laps (see [`laps_with`]): the loop statistics and the worst node's distance
/// from the truth (m).
fn two_laps_judged(options: LoopClosureOptions) -> (LoopStats, f64) {
    let (slam, truth) = laps_with(2, options);
    (*slam.stats(), worst_error(&slam, &truth))
}

/// A submap whose own nodes score low in it (a hall that a submap holds little of)
/// takes loop candidates at a share of that score instead of `min_score`: with
/// `min_score` above what any match can reach (1.1), the two laps close no loop, and
/// with `own_score_share` they close them, the trajectory held on the truth.
#[test]
fn a_submap_judges_loop_candidates_by_what_its_own_nodes_score() {
    let loops = |share: f32| {
        two_laps_judged(LoopClosureOptions {
            min_score: 1.1,
            own_score_share: share,
            ..lap_options()
        })
    };
    let (absolute, _) = loops(0.0);
    let (own, worst) = loops(0.8);
    // Measured: no loop edge against 654, the worst node 8.5 mm off.
    assert_eq!(absolute.loops, 0, "{absolute:?}");
    assert!(own.loops > 300 && worst < 0.02, "{own:?} worst {worst} m");
    // What the own nodes scored is reported, and only when they were scored.
    assert!(absolute.own_score_mean().is_none(), "{absolute:?}");
    let mean = own.own_score_mean();
    assert!(mean.is_some_and(|m| m > 0.0 && m <= 1.0), "{own:?}");
}

/// A submap judged by its own nodes' score takes candidates refined to
/// `low_score_min_quality` where `min_quality` refuses them, and only such a submap:
/// with `min_quality` above any match (1.01), the two laps close no loop where every
/// submap is judged by `min_score` (0.35, below what the toy's own nodes score), and
/// close them where every submap is judged by its own nodes (`min_score` 1.1).
#[test]
fn a_submap_judged_by_its_own_score_takes_candidates_of_lower_quality() {
    let loops = |min_score: f32| {
        two_laps_judged(LoopClosureOptions {
            min_score,
            min_quality: 1.01,
            low_score_min_quality: 0.9,
            ..lap_options()
        })
    };
    let (absolute, _) = loops(0.35);
    let (own, worst) = loops(1.1);
    // Measured: no loop edge (857 candidates refused by refinement) against 668,
    // with 6 submaps judged by their own nodes' score, the worst node 12.3 mm off.
    assert!(
        absolute.loops == 0 && absolute.judged_by_own_score == 0,
        "{absolute:?}"
    );
    assert!(
        own.loops > 300 && own.judged_by_own_score > 0 && worst < 0.02,
        "{own:?} worst {worst} m"
    );
}

/// Each node matched again in the map of the whole run: with noisy ranges, the
/// trajectory is truer at the small scale and the large (measured with the
/// default 3 passes: 10.9 -> 10.3 mm mean error between scans a pose apart, the
/// worst scan 63 -> 39 mm; 11.0 -> 10.4 and 63 -> 44 mm with a finished submap's
/// searches made at once, 11.6 -> 11.0 and 64 -> 47 mm before loop candidates
/// were checked for points hit from behind).
#[test]
fn the_final_refinement_brings_the_nodes_closer_to_the_truth() {
    let truth = path(&lap_waypoints(2), 0.4);
    let measure = |final_passes: usize| {
        let options = LoopClosureOptions {
            submap_nodes: 20,
            min_travel_gap: 8.0,
            final_passes,
            ..LoopClosureOptions::default()
        };
        let (slam, per_scan) = run_noisy(&walls(), 20.0, &truth, options, None, 0.05);
        let poses: Vec<Pose2> = slam.trajectory().iter().map(|(_, p)| *p).collect();
        // Between scans one pose (three scans) apart, and anchored at the first.
        let steps: Vec<f64> = (3..poses.len())
            .map(|k| {
                let est = poses[k - 3].between(poses[k]);
                let t = per_scan[k - 3].between(per_scan[k]);
                t.between(est).translation().norm()
            })
            .collect();
        let step = steps.iter().sum::<f64>() / steps.len() as f64;
        (step, worst_error(&slam, &per_scan), *slam.stats())
    };
    let (step0, worst0, stats0) = measure(0);
    let passes = LoopClosureOptions::default().final_passes;
    let (step, worst, stats) = measure(passes);
    assert_eq!(stats0.final_passes, 0);
    assert_eq!(stats.final_passes, passes);
    assert!(stats.final_refined > 0, "{stats:?}");
    assert!(step < step0, "{step} against {step0}");
    assert!(worst < worst0, "{worst} against {worst0}");
}

/// Going round the same floor again and again, submaps of places mapped already are
/// trimmed and their nodes leave the pose graph: what is kept, searched and
/// optimised grows with the area, not the time, and the trajectory stays on the
/// truth. Measured: 2 laps keep 6 submaps (13 trimmed), 4 laps keep 6 (32 trimmed);
/// the graph has 143 nodes and 744 edges after 2 laps (186 nodes made) and the same
/// after 4 (378 made; 154 and 813 with a finished submap's searches made at once,
/// 165 and 785, 176 and 851 before loop candidates were checked
/// for points hit from behind): the nodes of `keep_nodes_of_passes` passes per
/// kept submap stay, later ones leave. Without trimming 4 laps keep 38 submaps.
#[test]
fn laps_in_one_area_keep_the_submaps_bounded() {
    let (two, truth_two) = laps(2, false);
    let (four, truth_four) = laps(4, false);
    let (a, b) = (*two.stats(), *four.stats());
    assert!(b.nodes > 2 * a.nodes, "{a:?} {b:?}");
    assert!(
        b.trimmed > a.trimmed && b.submaps <= a.submaps + 1,
        "{a:?} {b:?}"
    );
    let kept = |s: &GlobalSlam| s.nodes.iter().filter(|n| !n.points().is_empty()).count();
    let (g2, g4) = (&two.graph, &four.graph);
    assert!(
        b.removed > a.removed && b.removed > b.nodes / 2,
        "{a:?} {b:?}"
    );
    // Two more laps made 192 nodes; the graph took none of them and no edges.
    let made = b.nodes - a.nodes;
    assert!(
        g4.active_count() <= g2.active_count() + made / 10
            && g4.edge_count() <= g2.edge_count() + made / 2,
        "graph: {} nodes, {} edges after two laps; {}, {} after four",
        g2.active_count(),
        g2.edge_count(),
        g4.active_count(),
        g4.edge_count()
    );
    assert!(
        kept(&four) <= kept(&two) + 20,
        "{} vs {}",
        kept(&four),
        kept(&two)
    );
    assert!(worst_error(&two, &truth_two) < 0.1);
    assert!(
        worst_error(&four, &truth_four) < 0.1,
        "{}",
        worst_error(&four, &truth_four)
    );
    // Without trimming every lap's submaps stay.
    let untrimmed = LoopClosureOptions {
        trim_coverage: 2.0,
        ..four.options
    };
    let (all, _) = run(
        &walls(),
        20.0,
        &path(&lap_waypoints(4), 0.4),
        untrimmed,
        None,
    );
    assert_eq!(all.stats().trimmed, 0);
    assert!(
        all.stats().submaps > 2 * b.submaps,
        "{:?} {b:?}",
        all.stats()
    );
    // The bytes reported are those the kept submaps hold (checked by `run_noisy`
    // before it finishes), and trimming is what keeps them down.
    assert!(
        b.submap_bytes > 0 && all.stats().submap_bytes > 2 * b.submap_bytes,
        "{} against {}",
        b.submap_bytes,
        all.stats().submap_bytes
    );
}

/// Runs global SLAM over `truth` (three scans per pose) in `world`; returns it and
/// the truth of every scan.
fn run(
    world: &[(Point2, Point2)],
    range: f64,
    truth: &[Pose2],
    options: LoopClosureOptions,
    odometry_scale: Option<f64>,
) -> (GlobalSlam, Vec<Pose2>) {
    run_noisy(world, range, truth, options, odometry_scale, 0.0)
}

/// As [`run`], each range off by up to `noise` m (uniform, seeded).
fn run_noisy(
    world: &[(Point2, Point2)],
    range: f64,
    truth: &[Pose2],
    options: LoopClosureOptions,
    odometry_scale: Option<f64>,
    noise: f32,
) -> (GlobalSlam, Vec<Pose2>) {
    let mut slam = GlobalSlam::new(SlamOptions::default(), options).unwrap();
    // The tests judge every loop edge against the truth.
    slam.record_loop_edges(true);
    let mut per_scan = Vec::new();
    // xorshift64: the same noise on every run.
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    for (k, p) in truth.iter().enumerate() {
        for r in 0..3 {
            let stamp = Stamp::from_micros((k * 3 + r) as i64 * 100_000);
            let mut scan = scan_in(world, range, *p, stamp);
            for v in scan.ranges.iter_mut().filter(|v| v.is_finite()) {
                *v += noise * uniform();
            }
            // Wheel odometry that overestimates distance by the given factor.
            scan.odometry = odometry_scale.map(|f| Pose2::new(p.x * f, p.y * f, p.theta));
            slam.process(&scan).unwrap();
            per_scan.push(*p);
        }
    }
    // The bytes reported are those the kept submaps hold, until the end of the
    // run drops them.
    let held = |s: &GlobalSlam| -> usize {
        s.submaps
            .iter()
            .flatten()
            .filter_map(|r| r.frozen.as_deref())
            .map(Frozen::memory_bytes)
            .sum()
    };
    assert_eq!(slam.stats().submap_bytes, held(&slam));
    slam.finish().unwrap();
    assert_eq!(held(&slam), 0);
    (slam, per_scan)
}

/// Straight segments through `waypoints` in steps of about `step` m, turning on
/// the spot (15 deg a step) at each waypoint.
fn path(waypoints: &[(f64, f64)], step: f64) -> Vec<Pose2> {
    let mut out: Vec<Pose2> = Vec::new();
    for w in waypoints.windows(2) {
        let (a, b) = (w[0], w[1]);
        let heading = (b.1 - a.1).atan2(b.0 - a.0);
        if let Some(last) = out.last().copied() {
            let turn = crate::pose::normalize_angle(heading - last.theta);
            let n = (turn.abs() / 0.26).ceil() as i32;
            for t in 1..=n {
                out.push(Pose2::new(
                    a.0,
                    a.1,
                    last.theta + turn * f64::from(t) / f64::from(n),
                ));
            }
        }
        let n = ((b.0 - a.0).hypot(b.1 - a.1) / step).ceil() as i32;
        for s in 0..n {
            let t = f64::from(s) / f64::from(n);
            out.push(Pose2::new(
                a.0 + t * (b.0 - a.0),
                a.1 + t * (b.1 - a.1),
                heading,
            ));
        }
    }
    out
}

/// Every loop edge with its error against the truth (`per_scan`: the truth of
/// each scan, 100 ms apart, as [`run`] makes them).
fn loop_errors(slam: &GlobalSlam, per_scan: &[Pose2]) -> Vec<(LoopEdge, Pose2)> {
    let stamps: Vec<Stamp> = slam.node_stamps().collect();
    let truth_of = |s: Stamp| per_scan[(s.0 / 100_000_000) as usize];
    slam.loop_edges()
        .iter()
        .map(|e| {
            let expected = truth_of(stamps[e.from]).between(truth_of(stamps[e.to]));
            (*e, expected.between(e.measurement))
        })
        .collect()
}

fn worst_error(slam: &GlobalSlam, truth: &[Pose2]) -> f64 {
    let first = truth[0];
    slam.trajectory()
        .iter()
        .zip(truth)
        .map(|((_, p), t)| (first * *p).translation().distance(t.translation()))
        .fold(0.0, f64::max)
}

/// Each node is tied to the one before by the odometry between their scans, with
/// the robust loss and noise that grows with the step; not when the odometry is
/// not to be used.
#[test]
fn odometry_ties_each_node_to_the_one_before() {
    let truth = path(&lap_waypoints(1), 0.4);
    let options = LoopClosureOptions {
        submap_nodes: 20,
        min_travel_gap: 8.0,
        sample_every: 1,
        odometry: OdometryEdgeOptions {
            enabled: true,
            ..OdometryEdgeOptions::default()
        },
        ..LoopClosureOptions::default()
    };
    let odometry_edges = |slam: &GlobalSlam| -> Vec<(usize, usize, Edge)> {
        let nodes: Vec<&Node> = slam.nodes.iter().collect();
        slam.graph
            .edges()
            .iter()
            .filter_map(|e| {
                let k = nodes
                    .windows(2)
                    .position(|w| e.robust && w[0].vertex == e.from && w[1].vertex == e.to)?;
                Some((nodes[k].scan, nodes[k + 1].scan, *e))
            })
            .collect()
    };
    // Exact odometry (three scans per pose, the truth of each in `per_scan`).
    let (slam, per_scan) = run(&walls(), 20.0, &truth, options, Some(1.0));
    let edges = odometry_edges(&slam);
    // Nodes trimmed out of the graph take their edges with them.
    let nodes: Vec<&Node> = slam.nodes.iter().collect();
    let in_graph = nodes
        .windows(2)
        .filter(|w| w[0].anchor.is_none() && w[1].anchor.is_none())
        .count();
    assert!(in_graph > 50, "{in_graph}");
    assert_eq!(edges.len(), in_graph);
    for (a, b, e) in &edges {
        let step = per_scan[*a].between(per_scan[*b]);
        let d = step.between(e.measurement);
        assert!(
            d.translation().norm() < 1e-9 && d.theta.abs() < 1e-9,
            "{d:?}"
        );
        let sigma = options.odometry.sigma(step);
        for (k, s) in sigma.iter().enumerate() {
            assert!((e.sqrt_information[(k, k)] * s - 1.0).abs() < 1e-9);
        }
    }
    let off = LoopClosureOptions {
        odometry: OdometryEdgeOptions {
            enabled: false,
            ..options.odometry
        },
        ..options
    };
    let (without, _) = run(&walls(), 20.0, &truth, off, Some(1.0));
    assert!(odometry_edges(&without).is_empty());
    // The frontend told to ignore the odometry: so is the graph.
    let mut frontend = SlamOptions::default();
    frontend.motion.use_odometry = false;
    let mut ignoring = GlobalSlam::new(frontend, options).unwrap();
    for (k, p) in truth.iter().take(40).enumerate() {
        let mut scan = scan_in(&walls(), 20.0, *p, Stamp::from_micros(k as i64 * 300_000));
        scan.odometry = Some(*p);
        ignoring.process(&scan).unwrap();
    }
    assert!(ignoring.nodes.len() > 10);
    assert!(odometry_edges(&ignoring).is_empty());
}

/// Every `wide_every`-th node's window grows with the path since the last loop
/// edge, up to `wide_window`, never below `linear_window`; the others' and, with
/// `wide_every` 0, every node's is `linear_window`.
#[test]
fn the_window_widens_with_the_path_since_the_last_loop() {
    let o = LoopClosureOptions {
        linear_window: 4.0,
        wide_every: 5,
        wide_per_m: 0.05,
        wide_window: 10.0,
        ..LoopClosureOptions::default()
    };
    assert_eq!(o.node_window(10, 0.0), 4.0);
    assert_eq!(o.node_window(10, 40.0), 4.0);
    assert!((o.node_window(10, 120.0) - 6.0).abs() < 1e-12);
    assert_eq!(o.node_window(10, 1000.0), 10.0);
    assert_eq!(o.node_window(11, 1000.0), 4.0);
    let never = LoopClosureOptions { wide_every: 0, ..o };
    assert_eq!(never.node_window(10, 1000.0), 4.0);
}

/// The odometry's noise: the floor when standing still, growing with the distance
/// travelled and the angle turned.
#[test]
fn odometry_noise_grows_with_the_step() {
    let o = OdometryEdgeOptions::default();
    assert_eq!(o.sigma(Pose2::IDENTITY), o.floor);
    let metre = o.sigma(Pose2::new(1.0, 0.0, 0.0));
    assert_eq!(metre, [o.per_metre, o.per_metre, o.heading_per_metre]);
    let turn = o.sigma(Pose2::new(0.0, 0.0, -1.0));
    assert_eq!(turn, [o.floor[0], o.floor[1], o.per_radian]);
    let both = o.sigma(Pose2::new(2.0, 0.0, 1.0));
    assert!(both[2] > metre[2] && both[2] > turn[2] && both[0] > metre[0]);
}

/// Two identical furnished rooms off one corridor: scans in the second room match
/// the first room perfectly, 8 m away, and a search window wide enough to reach
/// it is given on purpose. No such loop may be accepted.
#[test]
fn two_alike_rooms_do_not_make_a_loop() {
    let p = Point2::new;
    let mut world = vec![
        (p(0.0, 5.5), p(13.0, 5.5)),
        (p(0.0, 5.5), p(0.0, 0.0)),
        (p(13.0, 5.5), p(13.0, 0.0)),
    ];
    for dx in [0.0, 8.0] {
        let q = |x: f64, y: f64| p(x + dx, y);
        world.extend([
            (q(0.0, 0.0), q(5.0, 0.0)),
            (q(5.0, 0.0), q(5.0, 4.0)),
            (q(5.0, 4.0), q(3.0, 4.0)),
            (q(2.0, 4.0), q(0.0, 4.0)),
            (q(0.0, 4.0), q(0.0, 0.0)),
            (q(1.0, 1.0), q(1.6, 1.0)),
            (q(1.6, 1.0), q(1.6, 1.4)),
            (q(3.8, 2.6), q(4.3, 3.3)),
        ]);
    }
    world.push((p(5.0, 0.0), p(8.0, 0.0)));
    let truth = path(
        &[
            (1.0, 2.5),
            (4.0, 2.5),
            (4.0, 1.0),
            (2.5, 0.6),
            (2.5, 4.75),
            (10.5, 4.75),
            (10.5, 2.5),
            (12.0, 2.5),
            (12.0, 1.0),
            (10.5, 0.6),
            (9.0, 2.5),
        ],
        0.25,
    );
    let options = LoopClosureOptions {
        submap_nodes: 20,
        // 20 nodes 0.25 m apart.
        min_travel_gap: 5.0,
        sample_every: 1,
        linear_window: 10.0,
        ..LoopClosureOptions::default()
    };
    let (slam, per_scan) = run(&world, 20.0, &truth, options, None);
    let nodes = slam.node_stamps().count();
    assert!(nodes > 60, "{nodes} nodes");
    for (e, err) in loop_errors(&slam, &per_scan) {
        assert!(
            err.translation().norm() < 0.3,
            "a loop into the other room: {e:?}"
        );
    }
    let worst = worst_error(&slam, &per_scan);
    assert!(worst < 0.2, "worst error {worst}: {:?}", slam.stats());
}

/// A featureless corridor, 40 m, seen with an 8 m sensor, driven to the end and
/// back with wheel odometry: a scan cannot tell where along it it is; loop closure
/// must refuse such matches and leave the path no worse than the frontend's.
#[test]
fn a_featureless_corridor_is_refused_as_ambiguous() {
    let p = Point2::new;
    let world = vec![
        (p(0.0, 0.0), p(40.0, 0.0)),
        (p(0.0, 2.0), p(40.0, 2.0)),
        (p(0.0, 0.0), p(0.0, 2.0)),
        (p(40.0, 0.0), p(40.0, 2.0)),
    ];
    let truth = path(&[(1.0, 1.0), (39.0, 1.0), (1.0, 1.0)], 0.3);
    let options = LoopClosureOptions {
        submap_nodes: 20,
        // 20 nodes 0.3 m apart.
        min_travel_gap: 6.0,
        sample_every: 1,
        ..LoopClosureOptions::default()
    };
    // Without odometry no scan matcher can tell how far it went; with odometry
    // 2 % long the frontend follows it along the corridor.
    let (slam, per_scan) = run(&world, 8.0, &truth, options, Some(1.02));
    let (frontend, _) = run(
        &world,
        8.0,
        &truth,
        LoopClosureOptions {
            min_score: 1.1,
            ..options
        },
        Some(1.02),
    );
    let (with, without) = (
        worst_error(&slam, &per_scan),
        worst_error(&frontend, &per_scan),
    );
    assert!(
        with <= without + 0.05,
        "loop closure made it worse: {with} vs {without}"
    );
    // The frontend itself loses its place in this corridor (measured: tens of
    // metres off, matching the end wall against the one it saw), and loops then
    // agree with its own map, not with the truth; what the checks guarantee is
    // that corridor matches are refused as ambiguous and that closing loops does
    // not make the path worse than the frontend's.
    eprintln!("worst error with loop closure {with:.2} m, frontend {without:.2} m");
    assert!(slam.stats().ambiguous > 0, "{:?}", slam.stats());
}

/// Round most of a floor with a 6 m sensor, then carried (ten seconds with no
/// scans) back to the start and turned round, a place only a finished submap
/// holds: the errors of the scans from there on (m, against the truth), the
/// run, and the kept submaps with max-grids built when mapping ended.
fn carried_to_the_start(
    frontend: SlamOptions,
    options: LoopClosureOptions,
) -> (GlobalSlam, Vec<f64>, usize) {
    let before = path(
        &[(1.0, 1.5), (9.5, 1.5), (9.5, 5.0), (8.5, 6.0), (5.0, 6.0)],
        0.4,
    );
    let after = path(&[(1.5, 1.5), (6.0, 1.5)], 0.4);
    let mut slam = GlobalSlam::new(frontend, options).unwrap();
    let walls = crate::test_world::floor();
    let map_from_world = before[0].inverse();
    let mut t = 0;
    let mut errors = Vec::new();
    for (leg, poses) in [before, after].iter().enumerate() {
        if leg == 1 {
            t += 10_000_000;
        }
        for p in poses {
            for _ in 0..3 {
                t += 100_000;
                let scan = scan_in(&walls, 6.0, *p, Stamp::from_micros(t));
                let out = slam.process(&scan).unwrap();
                if leg == 1 {
                    let truth = (map_from_world * *p).translation();
                    errors.push(truth.distance(out.pose.translation()));
                }
            }
        }
    }
    let built = built_max_grids(&slam);
    slam.finish().unwrap();
    (slam, errors, built)
}

/// Kept submaps with their max-grids built (before the end of the run drops them).
fn built_max_grids(slam: &GlobalSlam) -> usize {
    slam.submaps
        .iter()
        .flatten()
        .filter_map(|r| r.frozen.as_ref())
        .filter(|f| f.grids.is_some())
        .count()
}

/// The frontend without its whole-map fallback, which holds the start too: its
/// own map is then the active submaps, the last few metres.
fn submaps_only() -> SlamOptions {
    let mut o = SlamOptions::default();
    o.submaps.whole_map_fallback_below = 0.0;
    o
}

fn relocalization_options() -> LoopClosureOptions {
    LoopClosureOptions {
        submap_nodes: 20,
        // 20 nodes 0.4 m apart.
        min_travel_gap: 8.0,
        sample_every: 1,
        ..LoopClosureOptions::default()
    }
}

/// The first scan after the jump matches poorly where the sensor was (measured:
/// quality 0.53, 6 m off) and the frontend's own wide search finds nothing in
/// the active submap; the search of the kept submaps places it where it is, and
/// the loop edges of the scans after it agree.
#[test]
fn a_lost_sensor_is_found_again_in_a_finished_submap() {
    let (slam, errors, _) = carried_to_the_start(submaps_only(), relocalization_options());
    assert!(errors.iter().all(|e| *e < 0.05), "{errors:.2?}");
    let (front, back) = (slam.frontend().stats(), slam.stats());
    assert_eq!(front.relocalized, 1, "{front:?}");
    assert!(
        back.relocalization_searches > 0 && back.loops > 0,
        "{back:?}"
    );
    // Loops closed, but no list of them kept, unless asked for.
    assert!(slam.loop_edges().is_empty());
}

/// With the max-grids of all but one submap dropped, every search builds the ones
/// it needs again (relocalisation for that search only): the same run, pose for
/// pose, in less memory.
#[test]
fn dropped_max_grids_are_built_again_with_the_same_result() {
    let (all, errors_all, _) = carried_to_the_start(submaps_only(), relocalization_options());
    let one = LoopClosureOptions {
        max_search_grids: 1,
        ..relocalization_options()
    };
    let (few, errors_few, built) = carried_to_the_start(submaps_only(), one);
    assert_eq!(errors_all, errors_few);
    assert_eq!(all.trajectory(), few.trajectory());
    let (a, b) = (all.stats(), few.stats());
    assert_eq!((a.loops, a.searches), (b.loops, b.searches));
    assert!(
        b.relocalization_searches > 1 && b.grid_rebuilds > 0,
        "{b:?}"
    );
    assert!(b.submap_bytes < a.submap_bytes, "{b:?} {a:?}");
    assert_eq!(built, 1);
}

/// Without it the poor match is merged and the rest of the run is metres off.
#[test]
fn without_the_kept_submaps_a_carried_sensor_maps_on_from_a_wrong_place() {
    let options = LoopClosureOptions {
        relocalization_submaps: 0,
        ..relocalization_options()
    };
    let (slam, errors, _) = carried_to_the_start(submaps_only(), options);
    assert!(errors.iter().all(|e| *e > 1.0), "{errors:.2?}");
    assert_eq!(slam.frontend().stats().relocalized, 0);
}

/// With its whole-map fallback (the default) the frontend's own wide search finds
/// it too, in the map of the whole run.
#[test]
fn the_whole_map_finds_a_carried_sensor_too() {
    let options = LoopClosureOptions {
        relocalization_submaps: 0,
        ..relocalization_options()
    };
    let (slam, errors, _) = carried_to_the_start(SlamOptions::default(), options);
    assert!(errors.iter().all(|e| *e < 0.05), "{errors:.2?}");
    assert_eq!(slam.frontend().stats().relocalized, 1);
}

/// With the optimiser on its own thread, results land while mapping goes on and
/// the path ends as good as with in-line optimisation.
#[test]
fn background_optimisation_lands_while_mapping() {
    let (slam, per_scan) = two_laps(true);
    let stats = *slam.stats();
    assert!(stats.loops >= 10 && stats.optimizations >= 2, "{stats:?}");
    let worst = worst_error(&slam, &per_scan);
    assert!(worst < 0.1, "worst {worst}");
}

#[test]
fn a_corridor_match_constrains_only_across_the_corridor() {
    // Hessian of a corridor along x: strong in y, nothing in x.
    let h = Matrix3::new(1e-3, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 50.0);
    let info = degeneracy_aware_information(&h, 0.0, [0.05, 0.05, 0.01]);
    assert!(info[(1, 1)] > 1e3 * info[(0, 0)], "{info}");
    assert!((info[(1, 1)] - 400.0).abs() < 1e-6);
    // Heading pi/2: the corridor direction is the pose's y axis.
    let info = degeneracy_aware_information(&h, std::f64::consts::FRAC_PI_2, [0.05, 0.05, 0.01]);
    assert!(info[(0, 0)] > 1e3 * info[(1, 1)], "{info}");
}
