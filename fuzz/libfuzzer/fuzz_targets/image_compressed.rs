#![no_main]
//! Fuzz target `image_compressed`: see `uw_fuzz::image_compressed`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::image_compressed(data);
});
