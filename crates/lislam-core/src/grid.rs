//! Grid maps that grow as the sensor explores.
//!
//! [`MapLimits`] is the one place where world coordinates become cell indices. The
//! storage, [`TiledGrid`], is a directory of 64 x 64-cell tiles allocated on first write:
//! there is no size to give up front, memory follows the explored area, and reading or
//! writing a cell costs the same in a 20 m map as in a 2 km one.

use crate::pose::Point2;
use serde::{Deserialize, Serialize};

/// Integer index of a grid cell. Cell `(x, y)` covers
/// `[x * res, (x + 1) * res) x [y * res, (y + 1) * res)` in world metres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct CellIndex {
    /// Column (increasing with world x).
    pub x: i32,
    /// Row (increasing with world y).
    pub y: i32,
}

impl CellIndex {
    /// A cell index from its column and row.
    pub const fn new(x: i32, y: i32) -> Self {
        Self { x, y }
    }

    /// The cell one level coarser that contains this one (halved resolution).
    pub const fn parent(self) -> Self {
        Self {
            x: self.x >> 1,
            y: self.y >> 1,
        }
    }

    /// Packs the index into one sortable key (row-major).
    pub const fn key(self) -> u64 {
        (((self.y as u32) as u64) << 32) | ((self.x as u32) as u64)
    }

    /// Inverse of [`CellIndex::key`].
    pub const fn from_key(k: u64) -> Self {
        Self {
            x: (k & 0xffff_ffff) as u32 as i32,
            y: (k >> 32) as u32 as i32,
        }
    }
}

/// Errors constructing grids.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// The cell size is not a positive finite number.
    #[error("grid resolution must be positive and finite, got {0}")]
    BadResolution(f64),
}

/// `v.floor() as i32` without the call: on the x86-64 baseline, which has no rounding
/// instruction, `f64::floor` is a libm call, and it took 8 % of a mapping run (the
/// matcher floors two coordinates per point per evaluation). Saturates as `as` does;
/// NaN gives 0.
#[inline]
pub fn floor_i32(v: f64) -> i32 {
    // 1.5 * 2^52: any |v| < 2^51 added to it is rounded to the nearest integer, which
    // the sum's low 32 bits then hold in two's complement. That avoids the range and
    // NaN checks of a saturating conversion (a third of exp1's floors' instructions);
    // beyond +-(2^31 - 1), and for NaN, the conversion decides.
    const ROUNDER: f64 = 6_755_399_441_055_744.0;
    if v.abs() < 2_147_483_647.0 {
        let nearest = (v + ROUNDER).to_bits() as u32 as i32;
        // Rounded up: step back down (no overflow: nearest > v > -(2^31 - 1)). By
        // arithmetic, not a branch: which way a coordinate rounds is a coin toss, and
        // the branch, mispredicted half the time, cost the matcher a fifth of its time.
        return nearest - i32::from(f64::from(nearest) > v);
    }
    floor_i32_saturating(v)
}

/// [`floor_i32`] beyond the i32 range and for NaN: apart, so that the common path
/// stays a straight line.
#[cold]
#[inline(never)]
fn floor_i32_saturating(v: f64) -> i32 {
    let t = v as i32;
    // Truncation rounds negative non-integers up; step those back down. Saturated
    // values compare unequal only beyond the i32 range, where `t` stays saturated.
    if f64::from(t) > v {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// World/cell conversion for a grid of square cells whose cell (0, 0) has its lower-left
/// corner at the world origin. Cell centres sit at half-integer multiples of the
/// resolution; continuous grid coordinates ([`MapLimits::to_grid`]) put cell centres at
/// integers, which is what bilinear interpolation needs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapLimits {
    resolution: f64,
    inv_resolution: f64,
}

impl MapLimits {
    /// Limits for cells of `resolution` metres.
    pub fn new(resolution: f64) -> Result<Self, GridError> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(GridError::BadResolution(resolution));
        }
        Ok(Self {
            resolution,
            inv_resolution: 1.0 / resolution,
        })
    }

    /// Cell size (m).
    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    /// The same grid with cells `2^levels` times larger (for the matcher's pyramid).
    pub fn coarser(&self, levels: u32) -> Self {
        let r = self.resolution * f64::from(1u32 << levels);
        Self {
            resolution: r,
            inv_resolution: 1.0 / r,
        }
    }

    /// The cell containing a world point. Points beyond +-2^31 cells saturate.
    #[inline]
    pub fn cell_of(&self, p: Point2) -> CellIndex {
        CellIndex {
            x: floor_i32(p.x * self.inv_resolution),
            y: floor_i32(p.y * self.inv_resolution),
        }
    }

    /// World coordinates of a cell's centre.
    pub fn cell_center(&self, c: CellIndex) -> Point2 {
        Point2::new(
            (f64::from(c.x) + 0.5) * self.resolution,
            (f64::from(c.y) + 0.5) * self.resolution,
        )
    }

    /// World coordinates of a cell's lower-left corner.
    pub fn cell_corner(&self, c: CellIndex) -> Point2 {
        Point2::new(
            f64::from(c.x) * self.resolution,
            f64::from(c.y) * self.resolution,
        )
    }

    /// Continuous grid coordinates: cell `(i, j)`'s centre maps to `(i, j)`.
    #[inline]
    pub fn to_grid(&self, p: Point2) -> (f64, f64) {
        (
            p.x * self.inv_resolution - 0.5,
            p.y * self.inv_resolution - 0.5,
        )
    }

    /// Scale from metres to grid units (1 / resolution).
    pub fn cells_per_metre(&self) -> f64 {
        self.inv_resolution
    }
}

/// log2 of the tile side.
pub const TILE_BITS: u32 = 6;
/// Tile side in cells.
pub const TILE_SIZE: i32 = 1 << TILE_BITS;
const TILE_MASK: i32 = TILE_SIZE - 1;
const TILE_CELLS: usize = (TILE_SIZE * TILE_SIZE) as usize;

/// A tile position in the directory (tile column, tile row).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TileIndex {
    /// Tile column.
    pub x: i32,
    /// Tile row.
    pub y: i32,
}

/// One tile's cells, row-major: a fixed size, so that indexing within it needs no
/// bounds check.
type Tile<T> = Box<[T; TILE_CELLS]>;

/// A tile of `fill`, built on the heap (an array built on the stack and moved there
/// costs a 16 kB copy per tile).
fn new_tile<T: Copy>(fill: T) -> Tile<T> {
    match vec![fill; TILE_CELLS].into_boxed_slice().try_into() {
        Ok(tile) => tile,
        // Not taken: the vector has a tile's length.
        Err(_) => Box::new([fill; TILE_CELLS]),
    }
}

/// An unbounded 2D array of `T`, stored as lazily allocated tiles. Unwritten cells read
/// as the fill value.
#[derive(Debug, Clone)]
pub struct TiledGrid<T: Copy> {
    fill: T,
    /// Directory covering tiles `[tx0, tx0 + tw) x [ty0, ty0 + th)`, row-major.
    tiles: Vec<Option<Tile<T>>>,
    tx0: i32,
    ty0: i32,
    tw: i32,
    th: i32,
    allocated: usize,
}

impl<T: Copy> TiledGrid<T> {
    /// An empty grid whose every cell reads as `fill`.
    pub fn new(fill: T) -> Self {
        Self {
            fill,
            tiles: Vec::new(),
            tx0: 0,
            ty0: 0,
            tw: 0,
            th: 0,
            allocated: 0,
        }
    }

    /// The value of unwritten cells.
    pub fn fill_value(&self) -> T {
        self.fill
    }

    /// Number of allocated tiles.
    pub fn allocated_tiles(&self) -> usize {
        self.allocated
    }

    /// Bytes held by cell storage.
    pub fn memory_bytes(&self) -> usize {
        self.allocated * TILE_CELLS * std::mem::size_of::<T>()
            + self.tiles.len() * std::mem::size_of::<Option<Tile<T>>>()
    }

    #[inline]
    fn slot(&self, tx: i32, ty: i32) -> Option<usize> {
        // Negative offsets wrap to above any width: one test per axis.
        let dx = tx.wrapping_sub(self.tx0) as u32;
        let dy = ty.wrapping_sub(self.ty0) as u32;
        if dx >= self.tw as u32 || dy >= self.th as u32 {
            return None;
        }
        Some((dy as usize) * (self.tw as usize) + dx as usize)
    }

    #[inline]
    fn split(c: CellIndex) -> (i32, i32, usize) {
        let tx = c.x >> TILE_BITS;
        let ty = c.y >> TILE_BITS;
        let i = ((c.y & TILE_MASK) << TILE_BITS) | (c.x & TILE_MASK);
        (tx, ty, i as usize)
    }

    /// The value of a cell (the fill value where nothing was written).
    #[inline]
    pub fn get(&self, c: CellIndex) -> T {
        let (tx, ty, i) = Self::split(c);
        match self.slot(tx, ty).and_then(|s| self.tiles.get(s)) {
            Some(Some(tile)) => tile.get(i).copied().unwrap_or(self.fill),
            _ => self.fill,
        }
    }

    /// The cells of tile (`tx`, `ty`), `None` if nothing was written in it.
    #[inline]
    pub fn tile(&self, tx: i32, ty: i32) -> Option<&[T; TILE_CELLS]> {
        self.slot(tx, ty)
            .and_then(|s| self.tiles.get(s))
            .and_then(|t| t.as_deref())
    }

    /// The 2 x 2 block with lower-left cell `c`: `[c, c+x, c+y, c+x+y]`. Fast when the
    /// block lies in one tile, which it does for 97 % of cells.
    #[inline(always)]
    pub fn get_quad(&self, c: CellIndex) -> [T; 4] {
        let lx = c.x & TILE_MASK;
        let ly = c.y & TILE_MASK;
        if lx < TILE_MASK && ly < TILE_MASK {
            let (tx, ty, i) = Self::split(c);
            return match self.slot(tx, ty).and_then(|s| self.tiles.get(s)) {
                Some(Some(tile)) => {
                    let s = TILE_SIZE as usize;
                    match (tile.get(i..i + 2), tile.get(i + s..i + s + 2)) {
                        (Some(a), Some(b)) => [a[0], a[1], b[0], b[1]],
                        _ => [self.fill; 4],
                    }
                }
                _ => [self.fill; 4],
            };
        }
        [
            self.get(c),
            self.get(CellIndex::new(c.x + 1, c.y)),
            self.get(CellIndex::new(c.x, c.y + 1)),
            self.get(CellIndex::new(c.x + 1, c.y + 1)),
        ]
    }

    /// The 3 x 3 cells centred on `c`, row by row from the bottom (`dy` -1, 0, 1, each
    /// `dx` -1, 0, 1): the neighbourhood a 3 x 3 filter reads, found with one tile
    /// lookup when it lies in one tile (62 x 62 of a tile's 64 x 64 centres).
    #[inline(always)]
    pub fn get_3x3(&self, c: CellIndex) -> [T; 9] {
        let lx = c.x & TILE_MASK;
        let ly = c.y & TILE_MASK;
        if lx > 0 && lx < TILE_MASK && ly > 0 && ly < TILE_MASK {
            let (tx, ty, i) = Self::split(c);
            return match self.slot(tx, ty).and_then(|s| self.tiles.get(s)) {
                Some(Some(tile)) => {
                    let s = TILE_SIZE as usize;
                    match (
                        tile.get(i - s - 1..i - s + 2),
                        tile.get(i - 1..i + 2),
                        tile.get(i + s - 1..i + s + 2),
                    ) {
                        (Some(a), Some(b), Some(d)) => {
                            [a[0], a[1], a[2], b[0], b[1], b[2], d[0], d[1], d[2]]
                        }
                        _ => [self.fill; 9],
                    }
                }
                _ => [self.fill; 9],
            };
        }
        let mut out = [self.fill; 9];
        for (k, v) in out.iter_mut().enumerate() {
            let (dx, dy) = ((k % 3) as i32 - 1, (k / 3) as i32 - 1);
            *v = self.get(CellIndex::new(c.x + dx, c.y + dy));
        }
        out
    }

    /// A mutable reference to a cell, allocating its tile (and growing the directory)
    /// when needed.
    #[inline]
    pub fn get_mut(&mut self, c: CellIndex) -> &mut T {
        let (tx, ty, i) = Self::split(c);
        &mut self.tile_mut(tx, ty)[i]
    }

    /// Tile (`tx`, `ty`)'s cells, allocating it (and growing the directory) when
    /// needed.
    #[inline]
    fn tile_mut(&mut self, tx: i32, ty: i32) -> &mut [T; TILE_CELLS] {
        let slot = match self.slot(tx, ty) {
            Some(s) => s,
            None => {
                self.grow_to(tx, ty);
                // After growing the tile is inside the directory.
                self.slot(tx, ty).unwrap_or(0)
            }
        };
        let fill = self.fill;
        if self.tiles[slot].is_none() {
            self.allocated += 1;
        }
        self.tiles[slot].get_or_insert_with(|| new_tile(fill))
    }

    /// Writes a cell.
    #[inline]
    pub fn set(&mut self, c: CellIndex, v: T) {
        *self.get_mut(c) = v;
    }

    /// Calls `visit` with each cell of the `width` x `height` block whose lower-left
    /// cell is `lo`, row by row from the bottom, allocating tiles as [`Self::get_mut`]
    /// does: one tile lookup for a block that lies in one tile, as small blocks mostly
    /// do (a 3 x 3 block in 62 x 62 of a tile's 64 x 64 positions).
    #[inline]
    pub fn for_each_in_block_mut(
        &mut self,
        lo: CellIndex,
        width: i32,
        height: i32,
        mut visit: impl FnMut(CellIndex, &mut T),
    ) {
        let (lx, ly) = (lo.x & TILE_MASK, lo.y & TILE_MASK);
        if width > 0 && height > 0 && lx + width <= TILE_SIZE && ly + height <= TILE_SIZE {
            let (tx, ty, first) = Self::split(lo);
            let tile = self.tile_mut(tx, ty);
            for dy in 0..height {
                let row = first + (dy << TILE_BITS) as usize;
                for dx in 0..width {
                    if let Some(cell) = tile.get_mut(row + dx as usize) {
                        visit(CellIndex::new(lo.x + dx, lo.y + dy), cell);
                    }
                }
            }
            return;
        }
        for dy in 0..height {
            for dx in 0..width {
                let c = CellIndex::new(lo.x + dx, lo.y + dy);
                visit(c, self.get_mut(c));
            }
        }
    }

    /// Passes each cell of `cells` in turn, with its value, to `update`, and writes
    /// what it returns (`None`: leave the cell). The same as [`Self::get`] and
    /// [`Self::set`] cell by cell, tiles allocated only where a cell is written, but a
    /// run of cells in one tile is found with one lookup: a beam crosses up to 127 cells
    /// of a 64 x 64 tile (64 straight along a row) before it leaves it.
    pub fn update_each(
        &mut self,
        cells: impl IntoIterator<Item = CellIndex>,
        mut update: impl FnMut(CellIndex, T) -> Option<T>,
    ) {
        // The tile of the last cell, while it is allocated: most cells are found in it.
        let mut current: Option<(i32, i32, &mut [T; TILE_CELLS])> = None;
        for c in cells {
            let (tx, ty, i) = Self::split(c);
            if !matches!(&current, Some((x, y, _)) if *x == tx && *y == ty) {
                current = self
                    .slot(tx, ty)
                    .and_then(|s| self.tiles.get_mut(s))
                    .and_then(|t| t.as_deref_mut())
                    .map(|t| (tx, ty, t));
            }
            if let Some((_, _, tile)) = &mut current {
                if let Some(cell) = tile.get_mut(i) {
                    if let Some(v) = update(c, *cell) {
                        *cell = v;
                    }
                }
            } else if let Some(v) = update(c, self.fill) {
                // Nothing written in this tile yet: the cell read as the fill value, and
                // its tile is allocated now that it is written.
                current = None;
                self.set(c, v);
            }
        }
    }

    /// Grows the directory to contain tile (tx, ty), at least doubling the grown side so
    /// that growth is amortised over the exploration.
    fn grow_to(&mut self, tx: i32, ty: i32) {
        if self.tw == 0 {
            self.tx0 = tx - 2;
            self.ty0 = ty - 2;
            self.tw = 5;
            self.th = 5;
            self.tiles = (0..25).map(|_| None).collect();
            return;
        }
        let mut nx0 = self.tx0;
        let mut ny0 = self.ty0;
        let mut nx1 = self.tx0 + self.tw;
        let mut ny1 = self.ty0 + self.th;
        if tx < nx0 {
            nx0 = tx.min(nx0 - self.tw);
        }
        if tx >= nx1 {
            nx1 = (tx + 1).max(nx1 + self.tw);
        }
        if ty < ny0 {
            ny0 = ty.min(ny0 - self.th);
        }
        if ty >= ny1 {
            ny1 = (ty + 1).max(ny1 + self.th);
        }
        let nw = nx1 - nx0;
        let nh = ny1 - ny0;
        let mut tiles: Vec<Option<Tile<T>>> =
            (0..(nw as usize * nh as usize)).map(|_| None).collect();
        let old = std::mem::take(&mut self.tiles);
        for (k, t) in old.into_iter().enumerate() {
            if let Some(t) = t {
                let ox = (k % self.tw as usize) as i32 + self.tx0;
                let oy = (k / self.tw as usize) as i32 + self.ty0;
                let s = (oy - ny0) as usize * nw as usize + (ox - nx0) as usize;
                tiles[s] = Some(t);
            }
        }
        self.tiles = tiles;
        self.tx0 = nx0;
        self.ty0 = ny0;
        self.tw = nw;
        self.th = nh;
    }

    /// Copies the `width` x `height` cells whose lower-left one is `lo` into `out`,
    /// row-major from the bottom row, unwritten cells as the fill value: a tile's row
    /// at a time, for scans that read a window many times over (the matcher's search).
    pub fn copy_window(&self, lo: CellIndex, width: usize, height: usize, out: &mut Vec<T>) {
        self.copy_window_with(lo, width, height, out, |v| v);
    }

    /// As [`Self::copy_window`], each value passed through `f` (the fill value too).
    pub fn copy_window_with<U: Copy>(
        &self,
        lo: CellIndex,
        width: usize,
        height: usize,
        out: &mut Vec<U>,
        f: impl Fn(T) -> U,
    ) {
        out.clear();
        out.resize(width * height, f(self.fill));
        if width == 0 {
            return;
        }
        for (row, dst) in out.chunks_exact_mut(width).enumerate() {
            let y = lo.y.saturating_add(row as i32);
            let mut x = lo.x;
            let mut done = 0usize;
            while done < width {
                let c = CellIndex::new(x, y);
                let (tx, ty, i) = Self::split(c);
                // Cells left in this tile's row, and in the window.
                let run = ((TILE_SIZE - (x & TILE_MASK)) as usize).min(width - done);
                if let Some(Some(tile)) = self.slot(tx, ty).and_then(|s| self.tiles.get(s)) {
                    if let (Some(src), Some(d)) =
                        (tile.get(i..i + run), dst.get_mut(done..done + run))
                    {
                        for (d, s) in d.iter_mut().zip(src) {
                            *d = f(*s);
                        }
                    }
                }
                done += run;
                x = x.saturating_add(run as i32);
            }
        }
    }

    /// The same grid, tile for tile, with every value (and the fill) passed through
    /// `f`.
    pub fn map<U: Copy>(&self, f: impl Fn(T) -> U) -> TiledGrid<U> {
        TiledGrid {
            fill: f(self.fill),
            tiles: self
                .tiles
                .iter()
                .map(|t| t.as_ref().map(|t| Box::new(t.map(&f))))
                .collect(),
            tx0: self.tx0,
            ty0: self.ty0,
            tw: self.tw,
            th: self.th,
            allocated: self.allocated,
        }
    }

    /// Allocated tiles with their index, in row-major order.
    pub fn tiles(&self) -> impl Iterator<Item = (TileIndex, &[T])> + '_ {
        self.tiles.iter().enumerate().filter_map(move |(k, t)| {
            t.as_ref().map(|t| {
                let x = (k % self.tw.max(1) as usize) as i32 + self.tx0;
                let y = (k / self.tw.max(1) as usize) as i32 + self.ty0;
                (TileIndex { x, y }, &t[..])
            })
        })
    }

    /// The first cell of a tile.
    pub fn tile_origin(t: TileIndex) -> CellIndex {
        CellIndex::new(t.x << TILE_BITS, t.y << TILE_BITS)
    }

    /// Inclusive bounds of the cells for which `pred` holds, or `None` if none does.
    pub fn bounds_where(&self, pred: impl Fn(T) -> bool) -> Option<(CellIndex, CellIndex)> {
        let mut lo = CellIndex::new(i32::MAX, i32::MAX);
        let mut hi = CellIndex::new(i32::MIN, i32::MIN);
        let mut any = false;
        for (t, cells) in self.tiles() {
            let o = Self::tile_origin(t);
            for (i, v) in cells.iter().enumerate() {
                if pred(*v) {
                    let x = o.x + (i as i32 & TILE_MASK);
                    let y = o.y + (i as i32 >> TILE_BITS);
                    lo.x = lo.x.min(x);
                    lo.y = lo.y.min(y);
                    hi.x = hi.x.max(x);
                    hi.y = hi.y.max(y);
                    any = true;
                }
            }
        }
        any.then_some((lo, hi))
    }
}

/// Value of a cell never observed.
pub const UNKNOWN: f32 = -1.0;

/// Cells below this existence probability are free space: map_server's default
/// `free_thresh`, the export's default too (a match's points hit from behind where
/// the cell beyond them is free, see [`crate::matcher::seen_from_behind`]).
pub const FREE_BELOW: f32 = 0.196;

/// The stored code of a cell never observed in a frozen map (see
/// [`encode_probability`]).
pub const UNKNOWN_CODE: u16 = 0;

/// Probability per code step: codes 1..=65535 stand for 0..=1.
const CODE_STEP: f32 = 1.0 / 65534.0;

/// A probability as a frozen map stores it (see [`ProbabilityGrid::freeze`]): 16
/// bits, code 0 for unknown and 1 + p * 65534 (rounded) for p in [0, 1], as
/// Cartographer keeps its grids in small integers. Half the bytes of an f32, for a
/// rounding of at most 7.6e-6, far below what one scan changes (a hit's blob peaks at
/// 0.3, a miss takes 0.02). Codes order as their probabilities do, unknown below 0.
#[inline]
pub fn encode_probability(p: f32) -> u16 {
    let p = if p.is_nan() { 0.0 } else { p.clamp(0.0, 1.0) };
    // In [1, 65535] after the clamp.
    1 + (p * 65534.0).round() as u16
}

/// The probability of a stored code, [`UNKNOWN`] for [`UNKNOWN_CODE`].
#[inline]
pub fn decode_probability(code: u16) -> f32 {
    if code == UNKNOWN_CODE {
        UNKNOWN
    } else {
        f32::from(code - 1) * CODE_STEP
    }
}

/// The probability of a stored code with unknown read as 0 (no evidence of an
/// obstacle), as matching reads the map; without a branch.
#[inline]
pub fn decode_or_zero(code: u16) -> f32 {
    f32::from(code.max(1) - 1) * CODE_STEP
}

/// Options of the map grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridOptions {
    /// Cell size (m). Default 0.04, the paper's 4 cm.
    pub resolution: f64,
}

impl Default for GridOptions {
    fn default() -> Self {
        Self { resolution: 0.04 }
    }
}

/// The map: per cell, the existence probability of an obstacle in [0, 1], or
/// [`UNKNOWN`] for cells never observed ("unknown" is not "free").
///
/// Every write goes through [`ProbabilityGrid::set`], which records the cells whose
/// value changed so that derived structures (the matcher's pyramid, a viewer) update
/// only what changed.
#[derive(Debug, Clone)]
pub struct ProbabilityGrid {
    limits: MapLimits,
    cells: Cells,
    changed: Vec<CellIndex>,
}

/// A map's storage: exact while it is drawn, 16-bit codes once frozen.
#[derive(Debug, Clone)]
enum Cells {
    /// Probabilities, [`UNKNOWN`] where unobserved.
    Exact(TiledGrid<f32>),
    /// Codes (see [`encode_probability`]).
    Coded(TiledGrid<u16>),
}

/// Reads 2 x 2 blocks of values (see [`TiledGrid::get_quad`]): what bilinear
/// sampling needs, from whichever grid the caller's loop was written for.
pub trait QuadReader {
    /// How the grid read holds a cell.
    type Cell: Copy;
    /// The grid read.
    fn cells(&self) -> &TiledGrid<Self::Cell>;
    /// A cell's value as read.
    fn value(cell: Self::Cell) -> f32;
    /// The block whose lower-left cell is `c`: `[c, c + x, c + y, c + x + y]`.
    #[inline(always)]
    fn quad(&self, c: CellIndex) -> [f32; 4] {
        self.cells().get_quad(c).map(Self::value)
    }
}

impl QuadReader for TiledGrid<f32> {
    type Cell = f32;
    #[inline(always)]
    fn cells(&self) -> &TiledGrid<f32> {
        self
    }
    #[inline(always)]
    fn value(cell: f32) -> f32 {
        cell
    }
}

/// A map's probabilities with unknown read as 0 (see [`ProbabilityGrid::zero_unknown`]).
#[derive(Debug, Clone, Copy)]
pub struct ExactOrZero<'a>(&'a TiledGrid<f32>);

impl QuadReader for ExactOrZero<'_> {
    type Cell = f32;
    #[inline(always)]
    fn cells(&self) -> &TiledGrid<f32> {
        self.0
    }
    #[inline(always)]
    fn value(cell: f32) -> f32 {
        cell.max(0.0)
    }
}

/// A map's probability codes decoded, unknown read as 0 (see
/// [`ProbabilityGrid::zero_unknown`]).
#[derive(Debug, Clone, Copy)]
pub struct CodedOrZero<'a>(&'a TiledGrid<u16>);

impl QuadReader for CodedOrZero<'_> {
    type Cell = u16;
    #[inline(always)]
    fn cells(&self) -> &TiledGrid<u16> {
        self.0
    }
    #[inline(always)]
    fn value(cell: u16) -> f32 {
        decode_or_zero(cell)
    }
}

/// Reads 2 x 2 blocks as [`QuadReader::quad`] does, remembering the tile of the last
/// one: the points of a scan come in order along its walls, so most fall in the tile
/// of the one before, and are read without looking the tile up (the matcher reads a
/// block per point per evaluation).
#[derive(Debug)]
pub struct QuadCursor<'a, R: QuadReader> {
    reader: &'a R,
    /// The tile last looked up (`i32::MIN` before any: no cell's tile).
    tile: (i32, i32),
    /// Its cells, `None` where nothing was written.
    cells: Option<&'a [R::Cell; TILE_CELLS]>,
}

impl<'a, R: QuadReader> QuadCursor<'a, R> {
    /// A cursor over `reader`'s grid, with no tile looked up yet.
    pub fn new(reader: &'a R) -> Self {
        Self {
            reader,
            tile: (i32::MIN, i32::MIN),
            cells: None,
        }
    }

    /// The block whose lower-left cell is `c` (see [`QuadReader::quad`]).
    #[inline(always)]
    pub fn quad(&mut self, c: CellIndex) -> [f32; 4] {
        let lx = c.x & TILE_MASK;
        let ly = c.y & TILE_MASK;
        if lx == TILE_MASK || ly == TILE_MASK {
            // The block spans tiles.
            return self.reader.quad(c);
        }
        let (tx, ty, i) = TiledGrid::<R::Cell>::split(c);
        if self.tile != (tx, ty) {
            self.tile = (tx, ty);
            self.cells = self.reader.cells().tile(tx, ty);
        }
        let grid = self.reader.cells();
        let q = match self.cells {
            Some(tile) => {
                let s = TILE_SIZE as usize;
                match (tile.get(i..i + 2), tile.get(i + s..i + s + 2)) {
                    (Some(a), Some(b)) => [a[0], a[1], b[0], b[1]],
                    _ => [grid.fill; 4],
                }
            }
            None => [grid.fill; 4],
        };
        q.map(R::value)
    }
}

/// A map's cells as matching reads them, by storage (see
/// [`ProbabilityGrid::zero_unknown`]).
#[derive(Debug, Clone, Copy)]
pub enum ZeroUnknown<'a> {
    /// A map held as probabilities.
    Exact(ExactOrZero<'a>),
    /// A map held as codes.
    Coded(CodedOrZero<'a>),
}

/// One tile of a map, as [`ProbabilityGrid::tiles`] yields it: read with
/// [`TileCells::get`].
#[derive(Debug, Clone, Copy)]
pub enum TileCells<'a> {
    /// An exact map's tile.
    Exact(&'a [f32]),
    /// A frozen map's tile.
    Coded(&'a [u16]),
}

impl TileCells<'_> {
    /// Cells in the tile (row-major, `TILE_SIZE` per row).
    pub fn len(&self) -> usize {
        match self {
            TileCells::Exact(v) => v.len(),
            TileCells::Coded(v) => v.len(),
        }
    }

    /// Whether the tile holds no cells (never, for a tile of a map).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The probability of cell `i` of the tile, [`UNKNOWN`] if unobserved or beyond
    /// the tile.
    #[inline]
    pub fn get(&self, i: usize) -> f32 {
        match self {
            TileCells::Exact(v) => v.get(i).copied().unwrap_or(UNKNOWN),
            TileCells::Coded(v) => v.get(i).map_or(UNKNOWN, |c| decode_probability(*c)),
        }
    }
}

impl ProbabilityGrid {
    /// An empty (all unknown) map.
    pub fn new(options: &GridOptions) -> Result<Self, GridError> {
        Ok(Self {
            limits: MapLimits::new(options.resolution)?,
            cells: Cells::Exact(TiledGrid::new(UNKNOWN)),
            changed: Vec::new(),
        })
    }

    /// World/cell conversion of this map.
    pub fn limits(&self) -> &MapLimits {
        &self.limits
    }

    /// Stores the map in 16-bit codes from now on (see [`encode_probability`]): half
    /// the bytes, for a map that is only read from here (a finished submap). Writes
    /// still work, to the code's precision.
    pub fn freeze(&mut self) {
        if let Cells::Exact(g) = &self.cells {
            // Negative is unknown here (`set` clamps), the fill of unwritten cells too.
            let code = |v: f32| {
                if v < 0.0 {
                    UNKNOWN_CODE
                } else {
                    encode_probability(v)
                }
            };
            self.cells = Cells::Coded(g.map(code));
        }
    }

    /// Whether [`Self::freeze`] has run.
    pub fn is_frozen(&self) -> bool {
        matches!(self.cells, Cells::Coded(_))
    }

    /// The allocated tiles with their index, in row-major order.
    pub fn tiles(&self) -> Box<dyn Iterator<Item = (TileIndex, TileCells<'_>)> + '_> {
        match &self.cells {
            Cells::Exact(g) => Box::new(g.tiles().map(|(t, v)| (t, TileCells::Exact(v)))),
            Cells::Coded(g) => Box::new(g.tiles().map(|(t, v)| (t, TileCells::Coded(v)))),
        }
    }

    /// The probability of a cell, [`UNKNOWN`] if never observed.
    #[inline(always)]
    pub fn get(&self, c: CellIndex) -> f32 {
        match &self.cells {
            Cells::Exact(g) => g.get(c),
            Cells::Coded(g) => decode_probability(g.get(c)),
        }
    }

    /// The probability of a cell with unknown read as 0 (no evidence of an obstacle).
    #[inline(always)]
    pub fn get_or_zero(&self, c: CellIndex) -> f32 {
        match &self.cells {
            Cells::Exact(g) => g.get(c).max(0.0),
            Cells::Coded(g) => decode_or_zero(g.get(c)),
        }
    }

    /// The 2 x 2 block with lower-left cell `c` (see [`TiledGrid::get_quad`]),
    /// unknown read as 0.
    #[inline(always)]
    pub fn get_quad_or_zero(&self, c: CellIndex) -> [f32; 4] {
        match self.zero_unknown() {
            ZeroUnknown::Exact(r) => r.quad(c),
            ZeroUnknown::Coded(r) => r.quad(c),
        }
    }

    /// The cells as matching reads them, unknown as 0, with the storage chosen once:
    /// a loop over many cells, written for any [`QuadReader`], then branches on it
    /// once instead of at every cell.
    #[inline]
    pub fn zero_unknown(&self) -> ZeroUnknown<'_> {
        match &self.cells {
            Cells::Exact(g) => ZeroUnknown::Exact(ExactOrZero(g)),
            Cells::Coded(g) => ZeroUnknown::Coded(CodedOrZero(g)),
        }
    }

    /// The 3 x 3 probabilities centred on `c` (see [`TiledGrid::get_3x3`]), unknown
    /// read as 0.
    #[inline(always)]
    pub fn get_3x3_or_zero(&self, c: CellIndex) -> [f32; 9] {
        match &self.cells {
            Cells::Exact(g) => g.get_3x3(c).map(|v| v.max(0.0)),
            Cells::Coded(g) => g.get_3x3(c).map(decode_or_zero),
        }
    }

    /// The `width` x `height` cells from `lo` (see [`TiledGrid::copy_window`]),
    /// unknown read as 0.
    pub fn copy_window_or_zero(
        &self,
        lo: CellIndex,
        width: usize,
        height: usize,
        out: &mut Vec<f32>,
    ) {
        match &self.cells {
            Cells::Exact(g) => g.copy_window_with(lo, width, height, out, |v| v.max(0.0)),
            Cells::Coded(g) => g.copy_window_with(lo, width, height, out, decode_or_zero),
        }
    }

    /// Sets a cell's probability (clamped to [0, 1]), recording it as changed.
    #[inline(always)]
    pub fn set(&mut self, c: CellIndex, p: f32) {
        let changed = match &mut self.cells {
            Cells::Exact(g) => {
                let p = p.clamp(0.0, 1.0);
                let cell = g.get_mut(c);
                let changed = *cell != p;
                *cell = p;
                changed
            }
            Cells::Coded(g) => {
                let code = encode_probability(p);
                let cell = g.get_mut(c);
                let changed = *cell != code;
                *cell = code;
                changed
            }
        };
        if changed {
            self.changed.push(c);
        }
    }

    /// Passes each cell of `cells` in turn, with its probability ([`UNKNOWN`] if never
    /// observed), to `update`, and writes what it returns as [`Self::set`] does
    /// (clamped, recorded as changed); `None` leaves the cell. The same as `get` and
    /// `set` cell by cell, with one tile lookup for a run of cells in one tile (see
    /// [`TiledGrid::update_each`]): the beams of a scan's insertion, cell by cell, were
    /// 12 % of a mapping run's instructions (exp1, 2026-12-24).
    pub fn update_cells(
        &mut self,
        cells: impl IntoIterator<Item = CellIndex>,
        mut update: impl FnMut(f32) -> Option<f32>,
    ) {
        let changed = &mut self.changed;
        match &mut self.cells {
            Cells::Exact(g) => g.update_each(cells, |c, v| {
                let p = update(v)?.clamp(0.0, 1.0);
                if p != v {
                    changed.push(c);
                }
                Some(p)
            }),
            Cells::Coded(g) => g.update_each(cells, |c, code| {
                let p = encode_probability(update(decode_probability(code))?);
                if p != code {
                    changed.push(c);
                }
                Some(p)
            }),
        }
    }

    /// The cells changed since the last call, leaving the list empty (its memory is kept).
    pub fn take_changed(&mut self, out: &mut Vec<CellIndex>) {
        out.clear();
        std::mem::swap(out, &mut self.changed);
    }

    /// Inclusive cell bounds of the observed part of the map.
    pub fn known_bounds(&self) -> Option<(CellIndex, CellIndex)> {
        match &self.cells {
            Cells::Exact(g) => g.bounds_where(|v| v >= 0.0),
            Cells::Coded(g) => g.bounds_where(|v| v != UNKNOWN_CODE),
        }
    }

    /// Bytes of cell storage.
    pub fn memory_bytes(&self) -> usize {
        match &self.cells {
            Cells::Exact(g) => g.memory_bytes(),
            Cells::Coded(g) => g.memory_bytes(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_ends_of_the_code_range_are_exact() {
        assert_eq!(decode_probability(UNKNOWN_CODE), UNKNOWN);
        assert_eq!(decode_or_zero(UNKNOWN_CODE), 0.0);
        assert_eq!(decode_probability(encode_probability(0.0)), 0.0);
        assert_eq!(decode_probability(encode_probability(1.0)), 1.0);
        assert_eq!(encode_probability(f32::NAN), encode_probability(0.0));
        assert_eq!(encode_probability(-3.0), encode_probability(0.0));
        assert_eq!(encode_probability(f32::INFINITY), u16::MAX);
    }

    #[test]
    fn rejects_bad_resolution() {
        assert!(MapLimits::new(0.0).is_err());
        assert!(MapLimits::new(-1.0).is_err());
        assert!(MapLimits::new(f64::NAN).is_err());
    }

    #[test]
    fn cell_of_negative_coordinates_floors() {
        let l = MapLimits::new(0.04).unwrap_or_else(|_| unreachable!());
        assert_eq!(l.cell_of(Point2::new(-0.01, 0.01)), CellIndex::new(-1, 0));
        assert_eq!(l.cell_of(Point2::new(0.08, -0.04)), CellIndex::new(2, -1));
        let c = l.cell_center(CellIndex::new(-1, 0));
        assert!((c.x + 0.02).abs() < 1e-12 && (c.y - 0.02).abs() < 1e-12);
        let (gx, gy) = l.to_grid(c);
        assert!((gx + 1.0).abs() < 1e-12 && gy.abs() < 1e-12);
    }

    #[test]
    fn tiled_grid_grows_in_every_direction() {
        let mut g = TiledGrid::new(0u8);
        let cells = [
            CellIndex::new(0, 0),
            CellIndex::new(-1000, 5),
            CellIndex::new(70_000, -3),
            CellIndex::new(-5, -90_000),
            CellIndex::new(63, 64),
        ];
        for (k, c) in cells.iter().enumerate() {
            g.set(*c, k as u8 + 1);
        }
        for (k, c) in cells.iter().enumerate() {
            assert_eq!(g.get(*c), k as u8 + 1);
        }
        assert_eq!(g.get(CellIndex::new(1, 1)), 0);
        assert_eq!(g.allocated_tiles(), 5);
        let b = g.bounds_where(|v| v > 0);
        assert_eq!(
            b,
            Some((CellIndex::new(-1000, -90_000), CellIndex::new(70_000, 64)))
        );
    }

    #[test]
    fn quad_matches_single_reads_across_tile_edges() {
        let mut g = TiledGrid::new(0i32);
        for y in -70..70 {
            for x in -70..70 {
                g.set(CellIndex::new(x, y), x * 1000 + y);
            }
        }
        for (x, y) in [(0, 0), (63, 5), (5, 63), (63, 63), (-1, -1), (-65, 62)] {
            let c = CellIndex::new(x, y);
            let q = g.get_quad(c);
            assert_eq!(
                q,
                [
                    g.get(c),
                    g.get(CellIndex::new(x + 1, y)),
                    g.get(CellIndex::new(x, y + 1)),
                    g.get(CellIndex::new(x + 1, y + 1))
                ]
            );
        }
    }

    #[test]
    fn three_by_three_matches_single_reads_across_tile_edges() {
        let mut g = TiledGrid::new(-7i32);
        for y in -70..70 {
            for x in -70..70 {
                g.set(CellIndex::new(x, y), x * 1000 + y);
            }
        }
        // Inside a tile, on each of its edges and corners, and beyond what was written.
        let cells = [
            (5, 5),
            (0, 0),
            (63, 5),
            (5, 63),
            (63, 63),
            (64, 0),
            (-1, -1),
        ];
        for (x, y) in cells
            .into_iter()
            .chain([(-65, 62), (-64, -64), (69, 69), (300, 2)])
        {
            let c = CellIndex::new(x, y);
            let mut expect = Vec::new();
            for dy in -1..=1 {
                for dx in -1..=1 {
                    expect.push(g.get(CellIndex::new(x + dx, y + dy)));
                }
            }
            assert_eq!(g.get_3x3(c).to_vec(), expect, "at {c:?}");
        }
    }

    #[test]
    fn probability_grid_records_changes_and_unknown() {
        let mut g =
            ProbabilityGrid::new(&GridOptions::default()).unwrap_or_else(|_| unreachable!());
        let c = CellIndex::new(3, -4);
        assert_eq!(g.get(c), UNKNOWN);
        assert_eq!(g.get_or_zero(c), 0.0);
        g.set(c, 1.5);
        assert_eq!(g.get(c), 1.0);
        g.set(c, 1.0);
        let mut changed = Vec::new();
        g.take_changed(&mut changed);
        assert_eq!(changed, vec![c]);
        assert_eq!(g.known_bounds(), Some((c, c)));
    }

    /// A map with `writes` (x, y, probability) set, and a frozen copy of it.
    fn written_and_frozen(writes: &[(i32, i32, f32)]) -> (ProbabilityGrid, ProbabilityGrid) {
        let mut g =
            ProbabilityGrid::new(&GridOptions::default()).unwrap_or_else(|_| unreachable!());
        for (x, y, p) in writes {
            g.set(CellIndex::new(*x, *y), *p);
        }
        let mut frozen = g.clone();
        frozen.freeze();
        (g, frozen)
    }

    proptest! {
        #[test]
        fn cell_center_round_trip(x in -1_000_000i32..1_000_000, y in -1_000_000i32..1_000_000, res in 0.01..0.5f64) {
            let l = MapLimits::new(res).unwrap_or_else(|_| unreachable!());
            let c = CellIndex::new(x, y);
            prop_assert_eq!(l.cell_of(l.cell_center(c)), c);
        }

        #[test]
        fn point_lies_in_its_cell(px in -500.0..500.0f64, py in -500.0..500.0f64) {
            let l = MapLimits::new(0.04).unwrap_or_else(|_| unreachable!());
            let c = l.cell_of(Point2::new(px, py));
            let lo = l.cell_corner(c);
            prop_assert!(px >= lo.x - 1e-9 && px < lo.x + 0.04 + 1e-9);
            prop_assert!(py >= lo.y - 1e-9 && py < lo.y + 0.04 + 1e-9);
        }

        #[test]
        fn copy_window_reads_what_get_reads(
            writes in proptest::collection::vec((-150i32..150, -150i32..150, 1u16..1000), 0..60),
            x0 in -200i32..200, y0 in -200i32..200, w in 0usize..140, h in 0usize..20,
        ) {
            // Windows that straddle tiles, start in unallocated ones or leave the
            // directory altogether.
            let mut g = TiledGrid::new(0u16);
            for (x, y, v) in &writes {
                g.set(CellIndex::new(*x, *y), *v);
            }
            let mut out = vec![7u16; 3];
            g.copy_window(CellIndex::new(x0, y0), w, h, &mut out);
            prop_assert_eq!(out.len(), w * h);
            for (i, v) in out.iter().enumerate() {
                let c = CellIndex::new(x0 + (i % w.max(1)) as i32, y0 + (i / w.max(1)) as i32);
                prop_assert_eq!(*v, g.get(c));
            }
        }

        #[test]
        fn floor_i32_is_floor_at_the_edges_of_its_shortcut(k in -3i32..3, frac in 0.0..1.0f64) {
            // Around the range where the rounding constant does the work, and at the
            // ties it rounds to even.
            for edge in [2_147_483_647.0f64, -2_147_483_647.0, 0.0, 0.5, -0.5, 1.5, -2.5] {
                let v = edge + f64::from(k) + frac;
                prop_assert_eq!(floor_i32(v), v.floor() as i32);
                let tie = edge + f64::from(k) + 0.5;
                prop_assert_eq!(floor_i32(tie), tie.floor() as i32);
            }
            for v in [-0.0, 1e-300, -1e-300, f64::MIN_POSITIVE, -f64::MIN_POSITIVE] {
                prop_assert_eq!(floor_i32(v), v.floor() as i32);
            }
        }

        #[test]
        fn floor_i32_is_floor(v in any::<f64>(), small in -1e4..1e4f64) {
            // Any bit pattern (NaN, infinities, beyond the i32 range), and values where
            // the fractional part matters.
            prop_assert_eq!(floor_i32(v), v.floor() as i32);
            prop_assert_eq!(floor_i32(small), small.floor() as i32);
            prop_assert_eq!(floor_i32(small.round()), small.round() as i32);
        }

        #[test]
        fn a_probability_survives_its_code(p in 0.0..=1.0f32, q in 0.0..=1.0f32) {
            // Within half a code step, in order, and the max of two codes is the
            // code of the max.
            let (a, b) = (encode_probability(p), encode_probability(q));
            prop_assert!(a != UNKNOWN_CODE);
            prop_assert!((decode_probability(a) - p).abs() <= 0.5 / 65534.0 + 1e-7);
            prop_assert_eq!(decode_or_zero(a), decode_probability(a));
            prop_assert_eq!(encode_probability(decode_probability(a)), a);
            prop_assert!(p >= q || a <= b);
            prop_assert_eq!(a.max(b), encode_probability(p.max(q)));
        }

        #[test]
        fn a_frozen_map_reads_as_it_did(
            writes in proptest::collection::vec((-150i32..150, -150i32..150, -0.5..1.5f32), 1..60),
            probe in proptest::collection::vec((-200i32..200, -200i32..200), 1..40),
        ) {
            let (g, mut frozen) = written_and_frozen(&writes);
            prop_assert!(frozen.is_frozen() && !g.is_frozen());
            prop_assert_eq!(frozen.known_bounds(), g.known_bounds());
            prop_assert_eq!(frozen.tiles().count(), g.tiles().count());
            // Two bytes a cell instead of four; the tile directory is the same.
            prop_assert_eq!(
                g.memory_bytes() - frozen.memory_bytes(),
                g.tiles().count() * TILE_CELLS * 2
            );
            let cells = writes.iter().map(|(x, y, _)| (*x, *y)).chain(probe);
            let near = |a: f32, b: f32| (a - b).abs() <= 0.5 / 65534.0 + 1e-7;
            for (x, y) in cells {
                let c = CellIndex::new(x, y);
                let (a, b) = (g.get(c), frozen.get(c));
                // Unknown stays unknown, exactly.
                prop_assert!((a == UNKNOWN) == (b == UNKNOWN), "{:?}: {} {}", c, a, b);
                prop_assert!(near(a, b), "{:?}: {} {}", c, a, b);
                prop_assert!(near(g.get_or_zero(c), frozen.get_or_zero(c)));
                let (qa, qb) = (g.get_quad_or_zero(c), frozen.get_quad_or_zero(c));
                prop_assert!(qa.iter().zip(&qb).all(|(a, b)| near(*a, *b)));
            }
            let (mut wa, mut wb) = (Vec::new(), Vec::new());
            g.copy_window_or_zero(CellIndex::new(-100, -20), 90, 30, &mut wa);
            frozen.copy_window_or_zero(CellIndex::new(-100, -20), 90, 30, &mut wb);
            prop_assert!(wa.iter().zip(&wb).all(|(a, b)| near(*a, *b)));
            // A frozen map still takes writes, to the code's precision.
            frozen.set(CellIndex::new(0, 0), 0.25);
            prop_assert!(near(frozen.get(CellIndex::new(0, 0)), 0.25));
        }

        #[test]
        fn block_reads_match_single_reads_in_both_storages(
            writes in proptest::collection::vec((-140i32..140, -140i32..140, -0.5..1.5f32), 1..80),
            probe in proptest::collection::vec((-150i32..150, -150i32..150), 1..40),
        ) {
            let (g, frozen) = written_and_frozen(&writes);
            let cells = writes.iter().map(|(x, y, _)| (*x, *y)).chain(probe);
            for (x, y) in cells {
                let c = CellIndex::new(x, y);
                for m in [&g, &frozen] {
                    let at = |dx: i32, dy: i32| m.get_or_zero(CellIndex::new(x + dx, y + dy));
                    let quad = [at(0, 0), at(1, 0), at(0, 1), at(1, 1)];
                    prop_assert_eq!(m.get_quad_or_zero(c), quad);
                    let nine: Vec<f32> = (0..9).map(|k| at(k % 3 - 1, k / 3 - 1)).collect();
                    prop_assert_eq!(m.get_3x3_or_zero(c).to_vec(), nine);
                }
            }
        }

        #[test]
        fn updating_cells_in_runs_is_updating_them_one_by_one(
            writes in proptest::collection::vec((-150i32..150, -150i32..150, 0.0..=1.0f32), 0..40),
            start in (-150i32..150, -150i32..150),
            steps in proptest::collection::vec(0usize..5, 0..400),
            frozen in any::<bool>(),
        ) {
            // Runs of cells along a path that wanders across tiles, some written before
            // and some not, in a map frozen or not; the update skips, clears and
            // lowers, as a beam does.
            let (exact, coded) = written_and_frozen(&writes);
            let mut by_runs = if frozen { coded } else { exact };
            let mut one_by_one = by_runs.clone();
            // A walk of unit steps (a beam's cells) with jumps of 70 cells between runs.
            let mut c = CellIndex::new(start.0, start.1);
            let mut cells = Vec::new();
            for step in steps {
                let (dx, dy) = [(1, 0), (-1, 0), (0, 1), (0, -1), (70, -70)][step];
                c = CellIndex::new(c.x + dx, c.y + dy);
                cells.push(c);
            }
            let update = |v: f32| {
                if v < 0.0 {
                    Some(0.0)
                } else if v > 0.5 {
                    Some(v - 0.02)
                } else {
                    None
                }
            };
            by_runs.update_cells(cells.iter().copied(), update);
            for &c in &cells {
                if let Some(p) = update(one_by_one.get(c)) {
                    one_by_one.set(c, p);
                }
            }
            let (mut a, mut b) = (Vec::new(), Vec::new());
            by_runs.take_changed(&mut a);
            one_by_one.take_changed(&mut b);
            prop_assert_eq!(a, b);
            prop_assert_eq!(by_runs.memory_bytes(), one_by_one.memory_bytes());
            for &c in &cells {
                prop_assert_eq!(by_runs.get(c).to_bits(), one_by_one.get(c).to_bits());
            }
        }

        #[test]
        fn a_cursor_reads_the_blocks_the_grid_reads(
            writes in proptest::collection::vec((-150i32..150, -150i32..150, 0.0..=1.0f32), 0..60),
            start in (-150i32..150, -150i32..150),
            steps in proptest::collection::vec(0usize..5, 0..300),
        ) {
            // Along a walk that stays in a tile, crosses its borders and jumps, in a
            // map held exactly and frozen, and in a plain grid (a pyramid level).
            let (exact, coded) = written_and_frozen(&writes);
            let mut level: TiledGrid<f32> = TiledGrid::new(0.0);
            for (x, y, p) in &writes {
                level.set(CellIndex::new(*x, *y), *p);
            }
            let (ZeroUnknown::Exact(e), ZeroUnknown::Coded(f)) =
                (exact.zero_unknown(), coded.zero_unknown())
            else {
                unreachable!()
            };
            let (mut ce, mut cf, mut cl) =
                (QuadCursor::new(&e), QuadCursor::new(&f), QuadCursor::new(&level));
            let mut c = CellIndex::new(start.0, start.1);
            for step in steps {
                let (dx, dy) = [(1, 0), (-1, 0), (0, 1), (0, -1), (70, -70)][step];
                c = CellIndex::new(c.x + dx, c.y + dy);
                prop_assert_eq!(ce.quad(c), e.quad(c));
                prop_assert_eq!(cf.quad(c), f.quad(c));
                prop_assert_eq!(cl.quad(c), level.quad(c));
                prop_assert_eq!(ce.quad(c), exact.get_quad_or_zero(c));
            }
        }

        #[test]
        fn a_block_is_visited_row_by_row_as_cell_by_cell(
            x in -200i32..200, y in -200i32..200, w in 0i32..7, h in 0i32..7,
        ) {
            // Blocks inside one tile and across tile borders alike.
            let mut g: TiledGrid<i32> = TiledGrid::new(-1);
            let mut seen = Vec::new();
            let lo = CellIndex::new(x, y);
            g.for_each_in_block_mut(lo, w, h, |c, v| {
                *v = c.x * 1000 + c.y;
                seen.push(c);
            });
            let mut expected = Vec::new();
            for dy in 0..h {
                for dx in 0..w {
                    expected.push(CellIndex::new(x + dx, y + dy));
                }
            }
            prop_assert_eq!(&seen, &expected);
            for c in expected {
                prop_assert_eq!(g.get(c), c.x * 1000 + c.y);
            }
            prop_assert_eq!(g.get(CellIndex::new(x - 1, y)), -1);
            prop_assert_eq!(g.get(CellIndex::new(x + w, y)), -1);
        }

        #[test]
        fn key_round_trip(x in any::<i32>(), y in any::<i32>()) {
            let c = CellIndex::new(x, y);
            prop_assert_eq!(CellIndex::from_key(c.key()), c);
        }
    }
}
