#![no_main]
//! Fuzz target `params_yaml`: see `uw_fuzz::params_yaml`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let _ = uw_fuzz::params_yaml(data);
});
