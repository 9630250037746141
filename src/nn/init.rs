//! Orthogonal initialisation \[SMG13\], as OpenAI baselines' `ortho_init` and
//! Stable-Baselines3's PPO use it: a weight matrix is a random (semi-)orthogonal matrix times
//! a gain, biases are zero. PPO's networks (§4.7, the thesis author's code built on baselines)
//! start this way: gain √2 for hidden layers, 0.01 for the policy mean's layer, 1 for the
//! value's.

use rand_distr::{Distribution, StandardNormal};

use crate::nn::Mlp;
use crate::rng::Rng;

/// A `rows × cols` row-major matrix with orthonormal rows (`rows ≤ cols`) or columns
/// (`rows > cols`), times `gain`: Gram-Schmidt of a standard normal matrix, which is
/// Haar-distributed as the QR/SVD constructions are.
pub fn orthogonal(rows: usize, cols: usize, gain: f32, rng: &mut Rng) -> Vec<f32> {
    // Orthonormalise the shorter side's vectors of length `len`.
    let (n, len) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut v: Vec<f64> = (0..n * len).map(|_| StandardNormal.sample(rng)).collect();
    for i in 0..n {
        for j in 0..i {
            let dot: f64 = (0..len).map(|t| v[i * len + t] * v[j * len + t]).sum();
            for t in 0..len {
                v[i * len + t] -= dot * v[j * len + t];
            }
        }
        let norm = (0..len).map(|t| v[i * len + t].powi(2)).sum::<f64>().sqrt();
        for t in 0..len {
            v[i * len + t] /= norm;
        }
    }
    let mut m = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows <= cols {
                v[r * len + c]
            } else {
                v[c * len + r]
            };
            m[r * cols + c] = gain * x as f32;
        }
    }
    m
}

/// Re-initialise every layer of `net` (no tasks) orthogonally: layer `l`'s rows in the
/// groups `groups(l)` = `[(rows, gain), ..]` (each group its own orthogonal block, e.g. a
/// policy head and a value head sharing one output layer), biases zero.
pub fn orthogonal_mlp(net: &mut Mlp, groups: impl Fn(usize) -> Vec<(usize, f32)>, rng: &mut Rng) {
    let n_layers = net.sizes().len() - 1;
    for l in 0..n_layers {
        let n_in = net.sizes()[l];
        let (w, b) = net.layer_mut(l);
        let mut row = 0;
        for (rows, gain) in groups(l) {
            let block = orthogonal(rows, n_in, gain, rng);
            w[row * n_in..(row + rows) * n_in].copy_from_slice(&block);
            row += rows;
        }
        assert_eq!(row * n_in, w.len(), "groups must cover layer {l}'s rows");
        b.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_or_columns_are_orthonormal_times_the_gain() {
        let mut rng = crate::rng::stream(1, "t");
        for (r, c) in [(3, 7), (7, 3), (5, 5)] {
            let m = orthogonal(r, c, 2.0, &mut rng);
            let (n, dot): (usize, Box<dyn Fn(usize, usize) -> f32>) = if r <= c {
                (
                    r,
                    Box::new(|i, j| (0..c).map(|t| m[i * c + t] * m[j * c + t]).sum()),
                )
            } else {
                (
                    c,
                    Box::new(|i, j| (0..r).map(|t| m[t * c + i] * m[t * c + j]).sum()),
                )
            };
            for i in 0..n {
                for j in 0..n {
                    let want = if i == j { 4.0 } else { 0.0 };
                    assert!((dot(i, j) - want).abs() < 1e-4, "{r}x{c} ({i},{j})");
                }
            }
        }
    }
}
