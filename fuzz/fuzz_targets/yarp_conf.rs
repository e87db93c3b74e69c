#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| gazexr::fuzz_targets::yarp_conf(data));
