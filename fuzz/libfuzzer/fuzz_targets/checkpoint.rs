#![no_main]
//! Fuzz target `checkpoint`: see `uw_fuzz::checkpoint`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::checkpoint(data);
});
