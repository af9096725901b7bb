#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = sdc_engine::io::Limits { max_width: 4096, max_height: 4096, max_pixels: 1 << 20, max_file_bytes: 1 << 24, max_alloc_bytes: 1 << 26 };
    if let Ok(img) = sdc_engine::io::decode_pfm(data, &limits) {
        // Whatever decodes must encode and decode to the same size.
        let bytes = sdc_engine::io::encode_pfm(&img, sdc_engine::io::pfm::Endian::Big).expect("encode");
        let back = sdc_engine::io::decode_pfm(&bytes, &limits).expect("round trip");
        assert_eq!(back.size(), img.size());
    }
});
