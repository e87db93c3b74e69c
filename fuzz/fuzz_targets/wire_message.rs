#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| gazexr::fuzz_targets::wire_message(data));
