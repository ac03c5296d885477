#![no_main]
//! Fuzz target `transforms_json`: see `uw_fuzz::transforms_json`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::transforms_json(data);
});
