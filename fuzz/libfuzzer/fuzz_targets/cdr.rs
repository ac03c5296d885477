#![no_main]
//! Fuzz target `cdr`: see `uw_fuzz::cdr`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::cdr(data);
});
