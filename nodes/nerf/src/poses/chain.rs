//! The corrections' joint Gauss-Newton system: one 6×6 block per keyframe (its rays and its
//! absolute prior) coupled to the keyframes before and after it in time by the relative prior,
//! a symmetric block-tridiagonal matrix solved in one pass (block Thomas algorithm with a
//! Cholesky factor per block).
//!
//! Why jointly: with each keyframe's step taken against its neighbours held where they are,
//! the relative prior lets a chain of keyframes move together only by what each solve moves
//! the ends (a Jacobi iteration, whose smoothest mode, a slow drift, converges last), while
//! the joint step moves the whole chain where the rays and priors point at once.

use nalgebra::{Matrix6, Vector6};

/// Solves `A·x = b` for the symmetric block-tridiagonal `A` with diagonal blocks `diag` and,
/// between blocks `j` and `j + 1`, the off-diagonal block `−diag(coupling[j])` (a relative
/// prior of curvature `coupling[j]` per parameter; zero where two keyframes are not tied).
/// None when a length disagrees or `A` is not positive definite.
pub(crate) fn solve_chain(
    diag: &[Matrix6<f64>],
    coupling: &[Vector6<f64>],
    b: &[Vector6<f64>],
) -> Option<Vec<Vector6<f64>>> {
    let n = diag.len();
    if b.len() != n || coupling.len() + 1 != n.max(1) {
        return None;
    }
    // forward elimination: B'_i = B_i − Cᵀ·B'_{i−1}⁻¹·C, r'_i = r_i − Cᵀ·B'_{i−1}⁻¹·r'_{i−1}
    let mut factors = Vec::with_capacity(n);
    let mut rhs: Vec<Vector6<f64>> = Vec::with_capacity(n);
    for i in 0..n {
        let (mut d, mut r) = (diag[i], b[i]);
        if i > 0 {
            let c = Matrix6::from_diagonal(&-coupling[i - 1]);
            let previous: &nalgebra::Cholesky<f64, nalgebra::U6> = &factors[i - 1];
            d -= c.transpose() * previous.solve(&c);
            r -= c.transpose() * previous.solve(&rhs[i - 1]);
        }
        factors.push(d.cholesky()?);
        rhs.push(r);
    }
    // back substitution: x_i = B'_i⁻¹·(r'_i − C·x_{i+1})
    let mut x = vec![Vector6::zeros(); n];
    for i in (0..n).rev() {
        let mut r = rhs[i];
        if i + 1 < n {
            r -= Matrix6::from_diagonal(&-coupling[i]) * x[i + 1];
        }
        x[i] = factors[i].solve(&r);
    }
    x.iter().all(|v| v.iter().all(|e| e.is_finite())).then_some(x)
}

/// A block of the system between two keyframes that are not neighbours in time (a loop
/// constraint): `A[a][b] = block`, `A[b][a] = blockᵀ`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct OffChain {
    pub a: usize,
    pub b: usize,
    pub block: Matrix6<f64>,
}

/// Iterations of the conjugate gradients at most, and the residual they stop at (relative).
const MAX_CG_ITERATIONS: usize = 200;
const CG_TOLERANCE: f64 = 1e-10;

/// Solves the chain's system with blocks beyond the chain added (`loops`; their diagonal
/// parts already in `diag`), by conjugate gradients preconditioned with the chain alone
/// ([`solve_chain`]): the chain part is solved exactly in every iteration, so they converge in
/// about as many iterations as there are loops. Without loops it is [`solve_chain`]. None as
/// there, or when a loop names a block beyond the system.
pub(crate) fn solve_with_loops(
    diag: &[Matrix6<f64>],
    coupling: &[Vector6<f64>],
    loops: &[OffChain],
    b: &[Vector6<f64>],
) -> Option<Vec<Vector6<f64>>> {
    if loops.is_empty() {
        return solve_chain(diag, coupling, b);
    }
    let n = diag.len();
    if loops.iter().any(|l| l.a >= n || l.b >= n || l.a == l.b) || b.len() != n {
        return None;
    }
    let multiply = |x: &[Vector6<f64>]| -> Vec<Vector6<f64>> {
        let mut y: Vec<Vector6<f64>> = diag.iter().zip(x).map(|(d, v)| d * v).collect();
        for (j, c) in coupling.iter().enumerate() {
            y[j] -= c.component_mul(&x[j + 1]);
            y[j + 1] -= c.component_mul(&x[j]);
        }
        for l in loops {
            y[l.a] += l.block * x[l.b];
            y[l.b] += l.block.transpose() * x[l.a];
        }
        y
    };
    let dot = |u: &[Vector6<f64>], v: &[Vector6<f64>]| u.iter().zip(v).map(|(a, b)| a.dot(b)).sum::<f64>();
    let norm_b = dot(b, b).sqrt();
    let mut x = vec![Vector6::zeros(); n];
    if norm_b == 0.0 {
        return Some(x);
    }
    let mut r = b.to_vec();
    let mut z = solve_chain(diag, coupling, &r)?;
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    for _ in 0..MAX_CG_ITERATIONS {
        let ap = multiply(&p);
        let pap = dot(&p, &ap);
        if pap.is_nan() || pap <= 0.0 {
            return None;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += p[i] * alpha;
            r[i] -= ap[i] * alpha;
        }
        if dot(&r, &r).sqrt() <= CG_TOLERANCE * norm_b {
            break;
        }
        z = solve_chain(diag, coupling, &r)?;
        let rz_next = dot(&r, &z);
        let beta = rz_next / rz;
        rz = rz_next;
        for i in 0..n {
            p[i] = z[i] + p[i] * beta;
        }
    }
    x.iter().all(|v| v.iter().all(|e| e.is_finite())).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn the_chain_solve_equals_the_dense_solve() {
        let mut rng = uw_common::Rng::new(5, 0);
        let n = 7;
        let diag: Vec<Matrix6<f64>> = (0..n)
            .map(|_| {
                let m = Matrix6::from_fn(|_, _| rng.normal());
                m * m.transpose() + Matrix6::identity() * 0.5
            })
            .collect();
        // one pair untied, as across an odometry jump
        let coupling: Vec<Vector6<f64>> = (0..n - 1)
            .map(|j| if j == 3 { Vector6::zeros() } else { Vector6::from_fn(|_, _| 2.0 + rng.normal().abs()) })
            .collect();
        let b: Vec<Vector6<f64>> = (0..n).map(|_| Vector6::from_fn(|_, _| rng.normal())).collect();
        let mut a = DMatrix::zeros(6 * n, 6 * n);
        for i in 0..n {
            let mut d = diag[i];
            for j in [i.wrapping_sub(1), i] {
                if let Some(c) = coupling.get(j) {
                    d += Matrix6::from_diagonal(c);
                }
            }
            a.view_mut((6 * i, 6 * i), (6, 6)).copy_from(&d);
            if i + 1 < n {
                let c = Matrix6::from_diagonal(&-coupling[i]);
                a.view_mut((6 * i, 6 * i + 6), (6, 6)).copy_from(&c);
                a.view_mut((6 * i + 6, 6 * i), (6, 6)).copy_from(&c);
            }
        }
        let rhs = nalgebra::DVector::from_iterator(6 * n, b.iter().flat_map(|v| v.iter().copied()));
        let dense = a.clone().cholesky().unwrap().solve(&rhs);
        // the chain solver takes the coupling's curvature on the diagonal blocks as given
        let full_diag: Vec<Matrix6<f64>> = (0..n).map(|i| a.fixed_view::<6, 6>(6 * i, 6 * i).into_owned()).collect();
        let x = solve_chain(&full_diag, &coupling, &b).unwrap();
        for i in 0..n {
            for k in 0..6 {
                assert!(
                    (x[i][k] - dense[6 * i + k]).abs() < 1e-9,
                    "block {i}, {k}: {} vs {}",
                    x[i][k],
                    dense[6 * i + k]
                );
            }
        }
        // a block with no curvature at all has no solution
        let mut singular = full_diag.clone();
        singular[2] = Matrix6::zeros();
        let untied = vec![Vector6::zeros(); n - 1];
        assert!(solve_chain(&singular, &untied, &b).is_none());
        assert!(solve_chain(&full_diag[..3], &coupling, &b[..3]).is_none(), "lengths disagree");
        assert_eq!(solve_chain(&[], &[], &[]).map(|x| x.len()), Some(0));
    }

    #[test]
    fn loops_beyond_the_chain_are_solved_with_it() {
        let mut rng = uw_common::Rng::new(7, 0);
        let n = 9;
        let mut diag: Vec<Matrix6<f64>> = (0..n)
            .map(|_| {
                let m = Matrix6::from_fn(|_, _| rng.normal());
                m * m.transpose() + Matrix6::identity() * 0.5
            })
            .collect();
        let coupling: Vec<Vector6<f64>> =
            (0..n - 1).map(|_| Vector6::from_fn(|_, _| 1.0 + rng.normal().abs())).collect();
        for (j, c) in coupling.iter().enumerate() {
            diag[j] += Matrix6::from_diagonal(c);
            diag[j + 1] += Matrix6::from_diagonal(c);
        }
        // two loop constraints ½·|J_a x_a + J_b x_b|² between far keyframes
        let mut loops = Vec::new();
        for (a, b) in [(0, 6), (2, 8)] {
            let ja = Matrix6::from_fn(|_, _| rng.normal());
            let jb = Matrix6::identity();
            diag[a] += ja.transpose() * ja;
            diag[b] += jb.transpose() * jb;
            loops.push(OffChain { a, b, block: ja.transpose() * jb });
        }
        let rhs: Vec<Vector6<f64>> = (0..n).map(|_| Vector6::from_fn(|_, _| rng.normal())).collect();
        let mut dense = DMatrix::zeros(6 * n, 6 * n);
        for i in 0..n {
            dense.view_mut((6 * i, 6 * i), (6, 6)).copy_from(&diag[i]);
        }
        for (j, c) in coupling.iter().enumerate() {
            let off = Matrix6::from_diagonal(&-c);
            dense.view_mut((6 * j, 6 * j + 6), (6, 6)).copy_from(&off);
            dense.view_mut((6 * j + 6, 6 * j), (6, 6)).copy_from(&off);
        }
        for l in &loops {
            dense.view_mut((6 * l.a, 6 * l.b), (6, 6)).copy_from(&l.block);
            dense.view_mut((6 * l.b, 6 * l.a), (6, 6)).copy_from(&l.block.transpose());
        }
        let flat = nalgebra::DVector::from_iterator(6 * n, rhs.iter().flat_map(|v| v.iter().copied()));
        let want = dense.cholesky().unwrap().solve(&flat);
        let x = solve_with_loops(&diag, &coupling, &loops, &rhs).unwrap();
        for i in 0..n {
            for k in 0..6 {
                assert!((x[i][k] - want[6 * i + k]).abs() < 1e-7, "block {i}, {k}: {} vs {}", x[i][k], want[6 * i + k]);
            }
        }
        let beyond = [OffChain { a: 0, b: n, block: Matrix6::identity() }];
        assert!(solve_with_loops(&diag, &coupling, &beyond, &rhs).is_none());
    }
}
