//! Sparse Cholesky factorisation of symmetric positive definite matrices made of 3x3
//! blocks, one block row per pose: the linear solver under the pose graph.
//!
//! A pose graph's normal equations have a block wherever two poses share an edge. The
//! elimination order is chosen by minimum degree (George & Liu 1989) on that block
//! graph, which keeps the fill small for the chain-with-loops structure of a SLAM run;
//! the factor is then computed right-looking, column by column, with dense 3x3 blocks.

use nalgebra::{Matrix3, Vector3};
use std::cmp::Reverse;
use std::collections::{BTreeSet, BinaryHeap};

/// Errors of the factorisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SparseError {
    /// A pivot block was not positive definite (the system is singular or indefinite).
    #[error("the matrix is not positive definite (block column {0})")]
    NotPositiveDefinite(usize),
    /// A block refers to a row outside the matrix.
    #[error("block ({0}, {1}) is outside a matrix of {2} block rows")]
    OutOfRange(usize, usize, usize),
}

/// The sparsity pattern of a symmetric block matrix, with its elimination order and the
/// pattern of its Cholesky factor.
#[derive(Debug, Clone)]
pub struct Symbolic {
    /// `order[k]` is the block row eliminated k-th.
    order: Vec<usize>,
    /// `position[i]` is the step at which block row `i` is eliminated.
    position: Vec<usize>,
    /// For each elimination step, the later steps in its factor column, ascending.
    columns: Vec<Vec<usize>>,
}

impl Symbolic {
    /// Analyses the pattern of an `n` x `n` block matrix with off-diagonal blocks at
    /// `pairs` (either triangle; duplicates allowed).
    pub fn analyse(n: usize, pairs: &[(usize, usize)]) -> Result<Self, SparseError> {
        let mut adjacency: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); n];
        for &(i, j) in pairs {
            if i >= n || j >= n {
                return Err(SparseError::OutOfRange(i, j, n));
            }
            if i != j {
                adjacency[i].insert(j);
                adjacency[j].insert(i);
            }
        }
        // Minimum degree with a lazily updated heap; ties go to the lower index so that
        // the order is deterministic.
        let mut heap: BinaryHeap<Reverse<(usize, usize)>> =
            (0..n).map(|i| Reverse((adjacency[i].len(), i))).collect();
        let mut eliminated = vec![false; n];
        let mut order = Vec::with_capacity(n);
        let mut structure: Vec<Vec<usize>> = vec![Vec::new(); n];
        while let Some(Reverse((degree, v))) = heap.pop() {
            if eliminated[v] || degree != adjacency[v].len() {
                continue;
            }
            eliminated[v] = true;
            order.push(v);
            let neighbours: Vec<usize> = std::mem::take(&mut adjacency[v]).into_iter().collect();
            for (a, &u) in neighbours.iter().enumerate() {
                adjacency[u].remove(&v);
                for &w in &neighbours[a + 1..] {
                    adjacency[u].insert(w);
                    adjacency[w].insert(u);
                }
            }
            for &u in &neighbours {
                heap.push(Reverse((adjacency[u].len(), u)));
            }
            structure[v] = neighbours;
        }
        let mut position = vec![0; n];
        for (k, &v) in order.iter().enumerate() {
            position[v] = k;
        }
        let columns = order
            .iter()
            .map(|&v| {
                let mut c: Vec<usize> = structure[v].iter().map(|&u| position[u]).collect();
                c.sort_unstable();
                c
            })
            .collect();
        Ok(Self {
            order,
            position,
            columns,
        })
    }

    /// Number of block rows.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// True for the empty matrix.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Off-diagonal blocks in the factor (a measure of fill).
    pub fn factor_blocks(&self) -> usize {
        self.columns.iter().map(Vec::len).sum()
    }
}

/// A symmetric block matrix being assembled for one pattern, and then factorised.
#[derive(Debug, Clone)]
pub struct BlockCholesky {
    symbolic: Symbolic,
    /// Diagonal blocks by elimination step (then the factor's diagonal).
    diagonal: Vec<Matrix3<f64>>,
    /// Lower blocks by elimination step: for column k, one block per entry of
    /// `symbolic.columns[k]` (then the factor's blocks).
    lower: Vec<Vec<Matrix3<f64>>>,
}

impl BlockCholesky {
    /// A zero matrix with the pattern of `symbolic`.
    pub fn new(symbolic: Symbolic) -> Self {
        let n = symbolic.len();
        let lower = symbolic
            .columns
            .iter()
            .map(|c| vec![Matrix3::zeros(); c.len()])
            .collect();
        Self {
            symbolic,
            diagonal: vec![Matrix3::zeros(); n],
            lower,
        }
    }

    /// Sets every block to zero, keeping the pattern.
    pub fn clear(&mut self) {
        self.diagonal.iter_mut().for_each(|d| *d = Matrix3::zeros());
        for c in &mut self.lower {
            c.iter_mut().for_each(|b| *b = Matrix3::zeros());
        }
    }

    /// Adds `block` at block row `i`, block column `j` (and its transpose at (j, i)).
    /// The pair must be in the analysed pattern.
    pub fn add(&mut self, i: usize, j: usize, block: &Matrix3<f64>) -> Result<(), SparseError> {
        let n = self.symbolic.len();
        if i >= n || j >= n {
            return Err(SparseError::OutOfRange(i, j, n));
        }
        let (pi, pj) = (self.symbolic.position[i], self.symbolic.position[j]);
        if pi == pj {
            self.diagonal[pi] += block;
            return Ok(());
        }
        // Stored in the column eliminated first, at the row eliminated later.
        let (col, row, b) = if pi > pj {
            (pj, pi, *block)
        } else {
            (pi, pj, block.transpose())
        };
        match self.symbolic.columns[col].binary_search(&row) {
            Ok(k) => {
                self.lower[col][k] += b;
                Ok(())
            }
            Err(_) => Err(SparseError::OutOfRange(i, j, n)),
        }
    }

    /// Adds `value` to every diagonal entry's own scale: `A_ii += lambda * diag(A_ii)`
    /// (Levenberg-Marquardt damping) plus `floor` on the diagonal.
    pub fn damp(&mut self, lambda: f64, floor: f64) {
        for d in &mut self.diagonal {
            for r in 0..3 {
                d[(r, r)] += lambda * d[(r, r)] + floor;
            }
        }
    }

    /// Factorises in place, `A = L L^T`.
    pub fn factorise(&mut self) -> Result<(), SparseError> {
        let n = self.symbolic.len();
        for k in 0..n {
            let l_kk = self.diagonal[k]
                .cholesky()
                .ok_or(SparseError::NotPositiveDefinite(self.symbolic.order[k]))?
                .l();
            let inv_t = l_kk
                .try_inverse()
                .ok_or(SparseError::NotPositiveDefinite(self.symbolic.order[k]))?
                .transpose();
            self.diagonal[k] = l_kk;
            let rows = std::mem::take(&mut self.symbolic.columns[k]);
            let mut col = std::mem::take(&mut self.lower[k]);
            for b in &mut col {
                *b *= inv_t;
            }
            // Schur complement: A_ij -= L_ik L_jk^T for rows i >= j of column k.
            for (a, &j) in rows.iter().enumerate() {
                let l_jk_t = col[a].transpose();
                self.diagonal[j] -= col[a] * l_jk_t;
                for (b, &i) in rows.iter().enumerate().skip(a + 1) {
                    let target = self.symbolic.columns[j]
                        .binary_search(&i)
                        .map_err(|_| SparseError::OutOfRange(i, j, n))?;
                    self.lower[j][target] -= col[b] * l_jk_t;
                }
            }
            self.symbolic.columns[k] = rows;
            self.lower[k] = col;
        }
        Ok(())
    }

    /// Solves `A x = b` after [`BlockCholesky::factorise`]; `b` is indexed by block row.
    pub fn solve(&self, b: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        let n = self.symbolic.len();
        let mut y: Vec<Vector3<f64>> = (0..n)
            .map(|k| b.get(self.symbolic.order[k]).copied().unwrap_or_default())
            .collect();
        // L y = b
        for k in 0..n {
            let v = forward(&self.diagonal[k], &y[k]);
            y[k] = v;
            for (a, &i) in self.symbolic.columns[k].iter().enumerate() {
                y[i] -= self.lower[k][a] * v;
            }
        }
        // L^T x = y
        for k in (0..n).rev() {
            let mut v = y[k];
            for (a, &i) in self.symbolic.columns[k].iter().enumerate() {
                v -= self.lower[k][a].transpose() * y[i];
            }
            y[k] = backward(&self.diagonal[k], &v);
        }
        let mut x = vec![Vector3::zeros(); n];
        for (k, v) in y.into_iter().enumerate() {
            x[self.symbolic.order[k]] = v;
        }
        x
    }
}

/// Solves `L v = b` for a lower-triangular 3x3 `L`.
fn forward(l: &Matrix3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    let x0 = b[0] / l[(0, 0)];
    let x1 = (b[1] - l[(1, 0)] * x0) / l[(1, 1)];
    let x2 = (b[2] - l[(2, 0)] * x0 - l[(2, 1)] * x1) / l[(2, 2)];
    Vector3::new(x0, x1, x2)
}

/// Solves `L^T v = b` for a lower-triangular 3x3 `L`.
fn backward(l: &Matrix3<f64>, b: &Vector3<f64>) -> Vector3<f64> {
    let x2 = b[2] / l[(2, 2)];
    let x1 = (b[1] - l[(2, 1)] * x2) / l[(1, 1)];
    let x0 = (b[0] - l[(1, 0)] * x1 - l[(2, 0)] * x2) / l[(0, 0)];
    Vector3::new(x0, x1, x2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use proptest::prelude::*;

    /// A random SPD block matrix on a random pattern, solved sparse and dense.
    fn check(n: usize, pairs: &[(usize, usize)], seed: u64) {
        let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        let mut dense = DMatrix::<f64>::zeros(3 * n, 3 * n);
        let symbolic = Symbolic::analyse(n, pairs).unwrap();
        let mut m = BlockCholesky::new(symbolic);
        // A = sum over pairs of J^T J with J = [B_i, B_j], plus a diagonal: SPD.
        for &(i, j) in pairs.iter().filter(|(i, j)| i != j) {
            let bi = Matrix3::from_fn(|_, _| rnd());
            let bj = Matrix3::from_fn(|_, _| rnd());
            let blocks = [
                (i, i, bi.transpose() * bi),
                (j, j, bj.transpose() * bj),
                (i, j, bi.transpose() * bj),
            ];
            for (r, c, b) in blocks {
                m.add(r, c, &b).unwrap();
                dense.view_mut((3 * r, 3 * c), (3, 3)).add_assign(&b);
                if r != c {
                    dense
                        .view_mut((3 * c, 3 * r), (3, 3))
                        .add_assign(&b.transpose());
                }
            }
        }
        for i in 0..n {
            let d = Matrix3::identity() * 0.5;
            m.add(i, i, &d).unwrap();
            dense.view_mut((3 * i, 3 * i), (3, 3)).add_assign(&d);
        }
        let b: Vec<Vector3<f64>> = (0..n).map(|_| Vector3::new(rnd(), rnd(), rnd())).collect();
        m.factorise().unwrap();
        let x = m.solve(&b);
        let flat =
            nalgebra::DVector::from_iterator(3 * n, b.iter().flat_map(|v| v.iter().copied()));
        let expected = dense.cholesky().unwrap().solve(&flat);
        for i in 0..n {
            for r in 0..3 {
                assert!(
                    (x[i][r] - expected[3 * i + r]).abs() < 1e-8,
                    "{i},{r}: {} vs {}",
                    x[i][r],
                    expected[3 * i + r]
                );
            }
        }
    }

    use std::ops::AddAssign;

    #[test]
    fn a_loop_solves_like_the_dense_factorisation() {
        let n = 40;
        let mut pairs: Vec<(usize, usize)> = (1..n).map(|i| (i - 1, i)).collect();
        pairs.push((0, n - 1));
        pairs.push((5, 30));
        check(n, &pairs, 7);
    }

    #[test]
    fn minimum_degree_keeps_a_chain_free_of_fill() {
        let pairs: Vec<(usize, usize)> = (1..100).map(|i| (i - 1, i)).collect();
        let s = Symbolic::analyse(100, &pairs).unwrap();
        assert_eq!(s.factor_blocks(), 99);
    }

    #[test]
    fn a_pattern_outside_the_matrix_is_an_error() {
        assert!(Symbolic::analyse(3, &[(0, 3)]).is_err());
        let mut m = BlockCholesky::new(Symbolic::analyse(3, &[(0, 1)]).unwrap());
        assert!(m.add(0, 2, &Matrix3::identity()).is_err());
    }

    #[test]
    fn an_indefinite_matrix_is_an_error() {
        let mut m = BlockCholesky::new(Symbolic::analyse(2, &[(0, 1)]).unwrap());
        m.add(0, 0, &Matrix3::identity()).unwrap();
        m.add(1, 1, &(-Matrix3::identity())).unwrap();
        assert!(matches!(
            m.factorise(),
            Err(SparseError::NotPositiveDefinite(_))
        ));
    }

    proptest! {
        #[test]
        fn random_patterns_solve_like_the_dense_factorisation(
            n in 2usize..25,
            extra in proptest::collection::vec((0usize..25, 0usize..25), 0..30),
            seed in 0u64..1000,
        ) {
            let mut pairs: Vec<(usize, usize)> = (1..n).map(|i| (i - 1, i)).collect();
            pairs.extend(extra.into_iter().map(|(a, b)| (a % n, b % n)));
            check(n, &pairs, seed);
        }
    }
}
