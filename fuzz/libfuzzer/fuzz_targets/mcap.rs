#![no_main]
//! Fuzz target `mcap`: see `uw_fuzz::mcap`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::mcap(data);
});
