//! Run-time selection of AVX2/FMA code for the per-pixel loops.

/// Pixels per block in the loops written for the vectorizer (one AVX2 register of f32).
pub(crate) const LANES: usize = 8;

/// Inside a function, defines an AVX2/FMA copy of `$generic` (an `#[inline(always)]` function
/// with the given arguments) and calls it where the CPU has those features, else `$generic`.
/// Same results either way: Rust does not fuse multiply-adds on its own.
macro_rules! dispatch_avx2 {
    ($generic:ident, $avx2:ident, ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn $avx2($($arg: $ty),*) {
            $generic($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU features the function is compiled for were just detected
            unsafe { $avx2($($arg),*) };
            return;
        }
        $generic($($arg),*)
    };
}
pub(crate) use dispatch_avx2;
