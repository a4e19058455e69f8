//! The stream's messages, shared by the server and the tests (and mirrored by the
//! page's script).
//!
//! - Binary: one map tile. `b"T"`, tile x (i32 LE), tile y (i32 LE), then
//!   `TILE_SIZE * TILE_SIZE` bytes, row by row from the tile's lowest y: 255 for
//!   unknown, else the existence probability times 254, rounded.
//! - Text: a JSON [`StateMessage`] after the tiles of each update.

use lislam_core::grid::{TILE_BITS, TILE_SIZE};
use lislam_core::{CellIndex, ProbabilityGrid};
use serde::Serialize;

/// A tile's index: cell index divided by the tile size, rounded down.
pub type TileKey = (i32, i32);

/// Byte of an unknown cell.
pub const UNKNOWN_BYTE: u8 = 255;

/// The tile holding a cell.
pub fn tile_of(c: CellIndex) -> TileKey {
    (c.x >> TILE_BITS, c.y >> TILE_BITS)
}

/// One byte per cell of a tile (see the module documentation).
pub fn encode_tile(grid: &ProbabilityGrid, key: TileKey) -> Vec<u8> {
    let n = TILE_SIZE as usize;
    let mut out = Vec::with_capacity(n * n);
    for y in 0..TILE_SIZE {
        for x in 0..TILE_SIZE {
            let c = CellIndex::new((key.0 << TILE_BITS) + x, (key.1 << TILE_BITS) + y);
            out.push(cell_byte(grid.get(c)));
        }
    }
    out
}

/// The byte of a cell value.
pub fn cell_byte(p: f32) -> u8 {
    if p < 0.0 || !p.is_finite() {
        UNKNOWN_BYTE
    } else {
        (p.clamp(0.0, 1.0) * 254.0).round() as u8
    }
}

/// The binary message of a tile.
pub fn tile_message(key: TileKey, data: &[u8]) -> Vec<u8> {
    let mut m = Vec::with_capacity(9 + data.len());
    m.push(b'T');
    m.extend_from_slice(&key.0.to_le_bytes());
    m.extend_from_slice(&key.1.to_le_bytes());
    m.extend_from_slice(data);
    m
}

/// Decodes a tile message.
pub fn parse_tile_message(m: &[u8]) -> Option<(TileKey, &[u8])> {
    let n = (TILE_SIZE * TILE_SIZE) as usize;
    if m.len() != 9 + n || m.first() != Some(&b'T') {
        return None;
    }
    let x = i32::from_le_bytes(m.get(1..5)?.try_into().ok()?);
    let y = i32::from_le_bytes(m.get(5..9)?.try_into().ok()?);
    Some(((x, y), m.get(9..)?))
}

/// The status panel.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Status {
    /// What is being mapped (a log's name, a device).
    pub source: String,
    /// Scans processed.
    pub scans: usize,
    /// Scans per second, recent.
    pub rate: f64,
    /// Match quality of the last scan.
    pub quality: f32,
    /// Scans dropped (rejected by the matcher, or lost by the sensor link).
    pub dropped: usize,
    /// Seconds since the start.
    pub elapsed: f64,
    /// Whether a replay is paused.
    pub paused: bool,
    /// Whether the run has ended (the page keeps showing the final map).
    pub finished: bool,
    /// Whether the pause button applies (log replays only).
    pub can_pause: bool,
}

/// The text message of an update.
#[derive(Debug, Serialize)]
pub struct StateMessage<'a> {
    /// Map version after this update.
    pub version: u64,
    /// Cell size (m).
    pub resolution: f64,
    /// Cells per tile side.
    pub tile_size: i32,
    /// `[x, y, theta]` of the sensor, if known.
    pub pose: Option<[f64; 3]>,
    /// The last scan's points, world frame.
    pub scan: &'a [[f32; 2]],
    /// Whether `trajectory` replaces the path (loop closure moved it) or extends it.
    pub trajectory_reset: bool,
    /// Path points, world frame.
    pub trajectory: &'a [[f32; 2]],
    /// The status panel.
    pub status: &'a Status,
}

#[cfg(test)]
mod tests {
    use super::*;
    use lislam_core::GridOptions;

    #[test]
    fn tiles_round_trip_through_their_messages() {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        g.set(CellIndex::new(-1, -1), 1.0);
        g.set(CellIndex::new(-64, -2), 0.5);
        g.set(CellIndex::new(-3, -64), 0.0);
        let key = tile_of(CellIndex::new(-1, -1));
        assert_eq!(key, (-1, -1));
        let data = encode_tile(&g, key);
        let m = tile_message(key, &data);
        let (k, d) = parse_tile_message(&m).unwrap();
        assert_eq!(k, key);
        // Cell (-1, -1) is the last of the tile's top row.
        assert_eq!(d[63 * 64 + 63], 254);
        assert_eq!(d[62 * 64], 127);
        assert_eq!(d[61], 0);
        assert_eq!(d[5], UNKNOWN_BYTE);
        assert!(parse_tile_message(&m[..100]).is_none());
    }
}
