// Prelude of the kernels that read the MLP weights (`network.wgsl`'s and the backward pass):
// they come from a uniform copy of that part of `params`, which the kernel declares as
// `weights` (`array<vec4<f32>, MLP_VEC4>`). A uniform read at the same address for every
// thread is a broadcast on GPUs and one scalar load on lavapipe, where a storage read is
// fetched thread by thread.

// Weight `i` of the MLPs, counted from the density MLP's first.
fn wt(i: u32) -> f32 {
    return weights[i >> 2u][i & 3u];
}

// Where each layer's weights start, counted like `wt`: the density MLP's enc → 64 and 64 → 16,
// then the color MLP's 32 → 64, 64 → 64 and 64 → 3.
fn density_out_weights() -> u32 { return cfg.enc_dim * WIDTH; }
fn color_in_weights() -> u32 { return density_out_weights() + WIDTH * DENSITY_OUT; }
fn color_hidden_weights() -> u32 { return color_in_weights() + COLOR_IN * WIDTH; }
fn color_out_weights() -> u32 { return color_hidden_weights() + WIDTH * WIDTH; }
