// Prelude of the kernels that read the MLP weights (`network.wgsl`'s and the backward pass):
// they come from a uniform copy of that part of `params`, which the kernel declares as
// `weights` (`array<vec4<f32>, MLP_VEC4>`). A uniform read at the same address for every
// thread is a broadcast on GPUs and one scalar load on lavapipe, where a storage read is
// fetched thread by thread.

// Weight `i` of the MLPs, counted from the density MLP's first.
fn wt(i: u32) -> f32 {
    return weights[i >> 2u][i & 3u];
}
