//! Sparse Cholesky of a symmetric positive-definite matrix made of 6 × 6 blocks (the
//! normal equations of the pose graph): a minimum-degree ordering of the block graph
//! (fill-reducing, as CHOLMOD's AMD or g2o's), the filled pattern from that elimination,
//! then a right-looking block factorization `P A Pᵀ = L Lᵀ`.
//!
//! A chain of keyframes with loop edges back to the first lap fills a chronological
//! envelope completely (every row reaches back to lap 1, the factor becomes dense and
//! cubic in the keyframes); eliminated by minimum degree the same graph keeps a factor
//! of a few blocks per column.

use std::collections::BTreeSet;

use nalgebra::{Matrix6, Vector6};

/// The pattern and values of a block matrix, in elimination order.
#[derive(Debug, Clone)]
pub struct BlockCholesky {
    /// `perm[original] = position in the elimination order`.
    perm: Vec<usize>,
    /// Per column (elimination order), the rows below the diagonal, ascending.
    rows: Vec<Vec<usize>>,
    /// The blocks of those rows (A's values, then L's after [`BlockCholesky::factor`]).
    off: Vec<Vec<Matrix6<f64>>>,
    /// Diagonal blocks (A's, then the lower Cholesky factor of each).
    diag: Vec<Matrix6<f64>>,
}

impl BlockCholesky {
    /// The pattern of an `n`-block matrix whose off-diagonal non-zero blocks are `pairs`
    /// (either order; repeats and self-pairs ignored), values zero.
    pub fn new(n: usize, pairs: &[(usize, usize)]) -> BlockCholesky {
        let mut adj: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); n];
        for &(a, b) in pairs {
            if a != b && a < n && b < n {
                adj[a].insert(b);
                adj[b].insert(a);
            }
        }
        // Minimum degree on the elimination graph: eliminating a node joins its
        // remaining neighbours into a clique (the fill); its neighbours then are the
        // column of L. Ties go to the lowest index, so the ordering is deterministic.
        let mut order = Vec::with_capacity(n);
        let mut done = vec![false; n];
        let mut cols: Vec<Vec<usize>> = vec![Vec::new(); n];
        let mut by_degree: BTreeSet<(usize, usize)> = (0..n).map(|v| (adj[v].len(), v)).collect();
        while let Some((_, v)) = by_degree.pop_first() {
            done[v] = true;
            order.push(v);
            let nb: Vec<usize> = adj[v].iter().copied().collect();
            for &a in &nb {
                by_degree.remove(&(adj[a].len(), a));
                adj[a].remove(&v);
            }
            for (i, &a) in nb.iter().enumerate() {
                for &b in &nb[i + 1..] {
                    adj[a].insert(b);
                    adj[b].insert(a);
                }
            }
            for &a in &nb {
                by_degree.insert((adj[a].len(), a));
            }
            cols[v] = nb;
            adj[v].clear();
        }
        let mut perm = vec![0; n];
        for (k, &v) in order.iter().enumerate() {
            perm[v] = k;
        }
        let mut rows = vec![Vec::new(); n];
        for (v, c) in cols.into_iter().enumerate() {
            let mut r: Vec<usize> = c.into_iter().map(|u| perm[u]).collect();
            r.sort_unstable();
            debug_assert!(r.iter().all(|&i| i > perm[v]));
            rows[perm[v]] = r;
        }
        let off = rows
            .iter()
            .map(|r| vec![Matrix6::zeros(); r.len()])
            .collect();
        BlockCholesky {
            perm,
            rows,
            off,
            diag: vec![Matrix6::zeros(); n],
        }
    }

    /// Number of blocks per side.
    pub fn len(&self) -> usize {
        self.diag.len()
    }

    /// Whether the matrix has no blocks.
    pub fn is_empty(&self) -> bool {
        self.diag.is_empty()
    }

    /// Blocks stored below the diagonal of the factor (its fill).
    pub fn factor_blocks(&self) -> usize {
        self.rows.iter().map(Vec::len).sum()
    }

    /// Adds `block` at block row `i`, column `j` (original indices) and its transpose at
    /// (j, i); `i == j` adds to the diagonal block. A pair outside the pattern given to
    /// [`BlockCholesky::new`] is a programming error (panics).
    pub fn add(&mut self, i: usize, j: usize, block: &Matrix6<f64>) {
        let (pi, pj) = (self.perm[i], self.perm[j]);
        if pi == pj {
            self.diag[pi] += block;
            return;
        }
        // Stored: the lower triangle, row pi > column pj in elimination order.
        let (r, c, b) = if pi > pj {
            (pi, pj, *block)
        } else {
            (pj, pi, block.transpose())
        };
        let k = self.position(c, r);
        self.off[c][k] += b;
    }

    /// Adds `d[k]` to the k-th diagonal entry of block `i` (original index).
    pub fn add_diagonal(&mut self, i: usize, d: &Vector6<f64>) {
        let p = self.perm[i];
        for k in 0..6 {
            self.diag[p][(k, k)] += d[k];
        }
    }

    /// The diagonal of block `i` (original index).
    pub fn diagonal(&self, i: usize) -> Vector6<f64> {
        self.diag[self.perm[i]].diagonal()
    }

    fn position(&self, col: usize, row: usize) -> usize {
        match self.rows[col].binary_search(&row) {
            Ok(k) => k,
            Err(_) => panic!("block ({row}, {col}) is outside the pattern"),
        }
    }

    /// Factorizes in place (`L Lᵀ`); false if the matrix is not positive definite.
    pub fn factor(&mut self) -> bool {
        let n = self.len();
        for j in 0..n {
            let Some(ch) = self.diag[j].cholesky() else {
                return false;
            };
            let l = ch.l();
            if !l.iter().all(|v| v.is_finite()) {
                return false;
            }
            self.diag[j] = l;
            // L_ij = A_ij L_jj⁻ᵀ, i.e. L_jj L_ijᵀ = A_ijᵀ.
            for b in &mut self.off[j] {
                let Some(x) = l.solve_lower_triangular(&b.transpose()) else {
                    return false;
                };
                *b = x.transpose();
            }
            // Schur complement onto the later columns.
            let col = std::mem::take(&mut self.off[j]);
            let rows = std::mem::take(&mut self.rows[j]);
            for (a, &i) in rows.iter().enumerate() {
                let li = col[a];
                self.diag[i] -= li * li.transpose();
                for (b, &k) in rows[..a].iter().enumerate() {
                    let pos = self.position(k, i);
                    self.off[k][pos] -= li * col[b].transpose();
                }
            }
            self.off[j] = col;
            self.rows[j] = rows;
        }
        true
    }

    /// Solves `A x = b` with the factor, `b` (original block order, 6 values per block)
    /// overwritten by `x`.
    pub fn solve(&self, b: &mut [f64]) {
        let n = self.len();
        let mut y: Vec<Vector6<f64>> = vec![Vector6::zeros(); n];
        for (v, &p) in self.perm.iter().enumerate() {
            y[p] = Vector6::from_column_slice(&b[v * 6..v * 6 + 6]);
        }
        // L y' = y, column by column.
        for j in 0..n {
            let yj = self.diag[j].solve_lower_triangular(&y[j]).unwrap_or(y[j]);
            y[j] = yj;
            for (a, &i) in self.rows[j].iter().enumerate() {
                y[i] -= self.off[j][a] * yj;
            }
        }
        // Lᵀ x = y', backwards.
        for j in (0..n).rev() {
            let mut s = y[j];
            for (a, &i) in self.rows[j].iter().enumerate() {
                s -= self.off[j][a].transpose() * y[i];
            }
            y[j] = self.diag[j]
                .transpose()
                .solve_upper_triangular(&s)
                .unwrap_or(s);
        }
        for (v, &p) in self.perm.iter().enumerate() {
            b[v * 6..v * 6 + 6].copy_from_slice(y[p].as_slice());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    /// A random SPD block matrix with the pattern of a chain plus loop edges, solved
    /// sparsely and densely: the same solution, and far less fill than the envelope.
    #[test]
    fn solves_like_a_dense_cholesky_with_little_fill() {
        let n = 120;
        let mut pairs: Vec<(usize, usize)> = (1..n).map(|i| (i - 1, i)).collect();
        // Laps: node i sees node i − 40 (loop closures back to the first lap).
        for i in 40..n {
            pairs.push((i, i - 40));
        }
        let mut s = 12345u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut bc = BlockCholesky::new(n, &pairs);
        let mut dense = DMatrix::<f64>::zeros(6 * n, 6 * n);
        for &(a, b) in &pairs {
            let j = Matrix6::from_fn(|_, _| rnd());
            // J Jᵀ-like coupling: contributes [[M, −M], [−M, M]] with M SPD.
            let m = j * j.transpose() + Matrix6::identity() * 0.1;
            bc.add(a, a, &m);
            bc.add(b, b, &m);
            bc.add(a, b, &(-m));
            for r in 0..6 {
                for c in 0..6 {
                    dense[(6 * a + r, 6 * a + c)] += m[(r, c)];
                    dense[(6 * b + r, 6 * b + c)] += m[(r, c)];
                    dense[(6 * a + r, 6 * b + c)] -= m[(r, c)];
                    dense[(6 * b + r, 6 * a + c)] -= m[(c, r)];
                }
            }
        }
        // A prior on node 0 (the fixed gauge) and a small damping everywhere.
        for i in 0..n {
            let d = Vector6::repeat(if i == 0 { 10.0 } else { 1e-3 });
            bc.add_diagonal(i, &d);
            for k in 0..6 {
                dense[(6 * i + k, 6 * i + k)] += d[k];
            }
        }
        let rhs: Vec<f64> = (0..6 * n).map(|_| rnd()).collect();
        let mut x = rhs.clone();
        assert!(bc.factor());
        bc.solve(&mut x);
        let xd = dense
            .clone()
            .cholesky()
            .unwrap()
            .solve(&nalgebra::DVector::from_column_slice(&rhs));
        let err = (nalgebra::DVector::from_column_slice(&x) - &xd).amax();
        assert!(err < 1e-8 * xd.amax().max(1.0), "sparse vs dense: {err}");
        // The chronological envelope of this pattern holds 40 blocks per row; minimum
        // degree keeps the factor a fraction of it.
        let envelope = 40 * (n - 40) + 39 * 40 / 2;
        assert!(
            bc.factor_blocks() * 3 < envelope,
            "fill {} blocks against an envelope of {envelope}",
            bc.factor_blocks()
        );
    }

    #[test]
    fn refuses_a_matrix_that_is_not_positive_definite() {
        let mut bc = BlockCholesky::new(2, &[(0, 1)]);
        bc.add(0, 0, &Matrix6::identity());
        bc.add(1, 1, &Matrix6::identity());
        bc.add(0, 1, &(Matrix6::identity() * 2.0));
        assert!(!bc.factor());
    }
}
