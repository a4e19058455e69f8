//! The run's record: what global SLAM keeps of every scan and node for as long as the
//! run lasts (for the trajectory written at the end), stored in fixed-size chunks.
//!
//! A doubling vector grows by copying everything it holds into one allocation twice
//! the size: over an hour in one area the copy lands on the per-scan path (megabytes
//! moved in the middle of a scan), and up to half of what it holds is spare capacity
//! (the peak heap of the README's 80-lap walk rose 4 MB within 40 s where the nodes'
//! and the scans' vectors, 1.5 MB each, doubled together; heaptrack). [`Record`]
//! appends into chunks of [`Record::CHUNK`] elements that never move, so it grows by
//! one chunk at a time.

/// An append-only list in chunks of [`Self::CHUNK`] elements that never move.
#[derive(Debug, Clone)]
pub struct Record<T> {
    /// Every chunk but the last is full.
    chunks: Vec<Vec<T>>,
}

impl<T> Default for Record<T> {
    fn default() -> Self {
        Self { chunks: Vec::new() }
    }
}

impl<T> Record<T> {
    /// Elements per chunk: 4096 nodes of 96 bytes are 384 KiB, a few minutes of a
    /// 10 Hz sensor.
    pub const CHUNK: usize = 4096;

    /// An empty record; nothing is allocated until the first push.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends an element; allocates only when the last chunk is full.
    pub fn push(&mut self, value: T) {
        match self.chunks.last_mut() {
            Some(chunk) if chunk.len() < Self::CHUNK => chunk.push(value),
            _ => {
                let mut chunk = Vec::with_capacity(Self::CHUNK);
                chunk.push(value);
                self.chunks.push(chunk);
            }
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.chunks
            .last()
            .map_or(0, |last| (self.chunks.len() - 1) * Self::CHUNK + last.len())
    }

    /// Whether nothing was pushed.
    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    /// The element at `index`, if there is one.
    pub fn get(&self, index: usize) -> Option<&T> {
        self.chunks
            .get(index / Self::CHUNK)?
            .get(index % Self::CHUNK)
    }

    /// The element at `index`, mutably, if there is one.
    pub fn get_mut(&mut self, index: usize) -> Option<&mut T> {
        self.chunks
            .get_mut(index / Self::CHUNK)?
            .get_mut(index % Self::CHUNK)
    }

    /// The last element pushed.
    pub fn last(&self) -> Option<&T> {
        self.chunks.last()?.last()
    }

    /// The elements in order.
    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &T> + '_ {
        self.into_iter()
    }

    /// The elements from `start` on, in order; none past the end.
    pub fn iter_from(&self, start: usize) -> impl Iterator<Item = &T> + '_ {
        let (first, offset) = (start / Self::CHUNK, start % Self::CHUNK);
        let head = self
            .chunks
            .get(first)
            .and_then(|c| c.get(offset..))
            .unwrap_or(&[]);
        let tail = self.chunks.get(first + 1..).unwrap_or(&[]);
        head.iter().chain(tail.iter().flatten())
    }
}

impl<'a, T> IntoIterator for &'a Record<T> {
    type Item = &'a T;
    type IntoIter = std::iter::Flatten<std::slice::Iter<'a, Vec<T>>>;

    fn into_iter(self) -> Self::IntoIter {
        self.chunks.iter().flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Whatever is pushed reads back as a vector of the same pushes would: by
        /// index, in order, backwards and from any start, with one chunk per
        /// `CHUNK` elements begun.
        #[test]
        fn reads_back_as_a_vector(n in 0usize..3 * Record::<u32>::CHUNK + 5, start in 0usize..13_000) {
            let mut record = Record::new();
            let mut vector = Vec::new();
            for k in 0..n {
                record.push(k as u32 * 7);
                vector.push(k as u32 * 7);
            }
            prop_assert_eq!(record.len(), vector.len());
            prop_assert_eq!(record.is_empty(), vector.is_empty());
            prop_assert_eq!(record.last(), vector.last());
            for k in [0, start, n.saturating_sub(1), n, n + 1] {
                prop_assert_eq!(record.get(k), vector.get(k));
            }
            prop_assert!(record.iter().eq(vector.iter()));
            prop_assert!(record.iter().rev().eq(vector.iter().rev()));
            prop_assert!((&record).into_iter().eq(vector.iter()));
            prop_assert!(record.iter_from(start).eq(vector.iter().skip(start)));
            prop_assert_eq!(record.chunks.len(), n.div_ceil(Record::<u32>::CHUNK));
        }
    }

    /// Elements already pushed stay where they are while the record grows: a chunk,
    /// once made, is never reallocated.
    #[test]
    fn elements_never_move() {
        let mut record = Record::new();
        record.push(1u64);
        let first: *const u64 = record.get(0).map_or(std::ptr::null(), |r| r);
        for k in 0..5 * Record::<u64>::CHUNK {
            record.push(k as u64);
        }
        let after: *const u64 = record.get(0).map_or(std::ptr::null(), |r| r);
        assert_eq!(first, after);
        if let Some(v) = record.get_mut(4097) {
            *v = 99;
        }
        assert_eq!(record.get(4097), Some(&99));
    }
}
