#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = sdc_engine::io::Limits { max_width: 4096, max_height: 4096, max_pixels: 1 << 20, max_file_bytes: 1 << 24, max_alloc_bytes: 1 << 26 };
    let _ = sdc_engine::io::decode_kitti_disparity(data, &limits);
    let _ = sdc_engine::io::decode_kitti_flow(data, &limits);
});
