#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| gazexr_fuzz::image(data));
