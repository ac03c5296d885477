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
}
