//! Fully connected networks without biases (as tiny-cuda-nn's fully fused MLPs), ReLU between
//! layers and a linear output; the caller applies the output activation. A batch is a row-major
//! `n × width` matrix, so each layer is one matrix product.

use crate::real::{Mat, MatMut, Real};
use uw_common::Rng;

/// Layer widths `[input, hidden…, output]`; weights of layer `i` are `dims[i] × dims[i+1]`,
/// row-major, stored one after another.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    dims: Vec<usize>,
}

impl Mlp {
    /// A network with these widths (at least input and output).
    pub fn new(dims: &[usize]) -> Self {
        assert!(dims.len() >= 2 && dims.iter().all(|&d| d > 0), "an MLP needs at least two non-zero widths");
        Mlp { dims: dims.to_vec() }
    }
    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.dims[0]
    }
    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.dims[self.dims.len() - 1]
    }
    /// Number of weights.
    pub fn param_count(&self) -> usize {
        self.dims.windows(2).map(|w| w[0] * w[1]).sum()
    }
    /// Hidden activations per sample (sum of the hidden widths).
    pub fn hidden_dim(&self) -> usize {
        self.dims[1..self.dims.len() - 1].iter().sum()
    }
    /// Widest layer.
    pub fn max_dim(&self) -> usize {
        self.dims.iter().copied().max().unwrap_or(0)
    }
    /// Multiply-adds per sample of the forward pass.
    pub fn macs(&self) -> usize {
        self.param_count()
    }

    /// Glorot-uniform weights (tiny-cuda-nn's default).
    pub fn init<T: Real>(&self, rng: &mut Rng, params: &mut [T]) {
        let mut off = 0;
        for w in self.dims.windows(2) {
            let bound = (6.0 / (w[0] + w[1]) as f64).sqrt();
            for p in &mut params[off..off + w[0] * w[1]] {
                *p = T::c(rng.range(-bound, bound));
            }
            off += w[0] * w[1];
        }
    }

    fn layers(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        let mut off = 0;
        self.dims.windows(2).map(move |w| {
            let o = off;
            off += w[0] * w[1];
            (o, w[0], w[1])
        })
    }

    /// Forward pass of `n` samples: `input` is `n × input_dim` (row-major, or feature-major —
    /// `input_dim × n` — with `feature_major`), `hidden` receives the post-ReLU activations
    /// (`n × hidden_dim`, layer after layer), `output` the linear output.
    pub fn forward<T: Real>(
        &self,
        params: &[T],
        input: &[T],
        feature_major: bool,
        n: usize,
        hidden: &mut [T],
        output: &mut [T],
    ) {
        let input_view = |din: usize| {
            if feature_major {
                Mat { data: &input[..n * din], rs: 1, cs: n }
            } else {
                Mat::rows(&input[..n * din], din)
            }
        };
        let last = self.dims.len() - 2;
        let mut hid_off = 0;
        for (i, (off, din, dout)) in self.layers().enumerate() {
            let w = Mat::rows(&params[off..off + din * dout], dout);
            let (src_off, src) = if i == 0 { (0, input) } else { (hid_off - n * din, &*hidden) };
            if i == last {
                let x = if i == 0 { input_view(din) } else { Mat::rows(&src[src_off..src_off + n * din], din) };
                T::gemm(n, din, dout, T::one(), x, w, T::zero(), MatMut::rows(&mut output[..n * dout], dout));
            } else {
                // split so that the source (previous hidden block) and destination don't alias
                let (before, after) = hidden.split_at_mut(hid_off);
                let x = if i == 0 { input_view(din) } else { Mat::rows(&before[src_off..src_off + n * din], din) };
                let dst = &mut after[..n * dout];
                T::gemm(n, din, dout, T::one(), x, w, T::zero(), MatMut::rows(dst, dout));
                dst.iter_mut().for_each(|v| *v = v.max(T::zero()));
                hid_off += n * dout;
            }
        }
    }

    /// Backward pass: adds the weight gradients of `d_output` (`n × output_dim`) to `grad` and,
    /// when asked, writes the input gradient to `d_input` (`n × input_dim`, in the layout of
    /// `input`). `scratch` needs `2·n·max_dim` values.
    #[allow(clippy::too_many_arguments)]
    pub fn backward<T: Real>(
        &self,
        params: &[T],
        input: &[T],
        feature_major: bool,
        hidden: &[T],
        n: usize,
        d_output: &[T],
        grad: &mut [T],
        d_input: Option<&mut [T]>,
        scratch: &mut [T],
    ) {
        let nl = self.dims.len() - 1;
        let (buf_a, buf_b) = scratch[..2 * n * self.max_dim()].split_at_mut(n * self.max_dim());
        let mut d_cur: &mut [T] = buf_a;
        let mut d_next: &mut [T] = buf_b;
        d_cur[..n * self.output_dim()].copy_from_slice(&d_output[..n * self.output_dim()]);
        // weight offset of layer i, and offset in `hidden` of layer i's input (i ≥ 1)
        let weight_offset = |i: usize| self.dims.windows(2).take(i).map(|w| w[0] * w[1]).sum::<usize>();
        let hidden_offset = |i: usize| n * self.dims[1..i].iter().sum::<usize>();
        let mut d_input = d_input;
        for i in (0..nl).rev() {
            let (off, din, dout) = (weight_offset(i), self.dims[i], self.dims[i + 1]);
            let x = if i == 0 { &input[..n * din] } else { &hidden[hidden_offset(i)..hidden_offset(i) + n * din] };
            let dy = Mat::rows(&d_cur[..n * dout], dout);
            // dW += Xᵀ·dY
            let x_t = if i == 0 && feature_major { Mat::rows(x, n) } else { Mat::rows_t(x, din) };
            T::gemm(din, n, dout, T::one(), x_t, dy, T::one(), MatMut::rows(&mut grad[off..off + din * dout], dout));
            let w_t = Mat::rows_t(&params[off..off + din * dout], dout);
            if i > 0 {
                T::gemm(n, dout, din, T::one(), dy, w_t, T::zero(), MatMut::rows(&mut d_next[..n * din], din));
                // through the ReLU of the layer below
                for (d, a) in d_next[..n * din].iter_mut().zip(x) {
                    if *a <= T::zero() {
                        *d = T::zero();
                    }
                }
                std::mem::swap(&mut d_cur, &mut d_next);
            } else if let Some(dx) = d_input.as_deref_mut() {
                let dst = if feature_major {
                    MatMut { data: &mut dx[..n * din], rs: 1, cs: n }
                } else {
                    MatMut::rows(&mut dx[..n * din], din)
                };
                T::gemm(n, dout, din, T::one(), dy, w_t, T::zero(), dst);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backward_matches_finite_differences() {
        let mlp = Mlp::new(&[5, 7, 6, 3]);
        let mut rng = Rng::new(4, 0);
        let mut params = vec![0.0f64; mlp.param_count()];
        mlp.init(&mut rng, &mut params);
        let n = 4;
        let input: Vec<f64> = (0..n * 5).map(|_| rng.range(-1.0, 1.0)).collect();
        let d_out: Vec<f64> = (0..n * 3).map(|_| rng.range(-1.0, 1.0)).collect();
        let loss = |p: &[f64], x: &[f64]| {
            let mut hidden = vec![0.0; n * mlp.hidden_dim()];
            let mut out = vec![0.0; n * 3];
            mlp.forward(p, x, false, n, &mut hidden, &mut out);
            out.iter().zip(&d_out).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut hidden = vec![0.0; n * mlp.hidden_dim()];
        let mut out = vec![0.0; n * 3];
        mlp.forward(&params, &input, false, n, &mut hidden, &mut out);
        let mut grad = vec![0.0; mlp.param_count()];
        let mut d_in = vec![0.0; n * 5];
        let mut scratch = vec![0.0; 2 * n * mlp.max_dim()];
        mlp.backward(&params, &input, false, &hidden, n, &d_out, &mut grad, Some(&mut d_in), &mut scratch);
        // the same through the feature-major input layout
        let input_fm: Vec<f64> = (0..n * 5).map(|j| input[(j % n) * 5 + j / n]).collect();
        let mut hidden_fm = vec![0.0; n * mlp.hidden_dim()];
        let mut out_fm = vec![0.0; n * 3];
        mlp.forward(&params, &input_fm, true, n, &mut hidden_fm, &mut out_fm);
        assert_eq!(out_fm, out);
        let mut grad_fm = vec![0.0; mlp.param_count()];
        let mut d_in_fm = vec![0.0; n * 5];
        mlp.backward(&params, &input_fm, true, &hidden_fm, n, &d_out, &mut grad_fm, Some(&mut d_in_fm), &mut scratch);
        for (a, b) in grad.iter().zip(&grad_fm) {
            assert!((a - b).abs() < 1e-12);
        }
        for j in 0..n * 5 {
            assert!((d_in_fm[j] - d_in[(j % n) * 5 + j / n]).abs() < 1e-12);
        }
        let h = 1e-6;
        for i in 0..params.len() {
            let mut p = params.clone();
            p[i] += h;
            let up = loss(&p, &input);
            p[i] -= 2.0 * h;
            let fd = (up - loss(&p, &input)) / (2.0 * h);
            assert!((fd - grad[i]).abs() < 1e-6, "weight {i}: fd {fd} vs {}", grad[i]);
        }
        for i in 0..input.len() {
            let mut x = input.clone();
            x[i] += h;
            let up = loss(&params, &x);
            x[i] -= 2.0 * h;
            let fd = (up - loss(&params, &x)) / (2.0 * h);
            assert!((fd - d_in[i]).abs() < 1e-6, "input {i}: fd {fd} vs {}", d_in[i]);
        }
    }
}
