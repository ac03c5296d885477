#![no_main]
//! Fuzz target `image_raw`: see `uw_fuzz::image_raw`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::image_raw(data);
});
