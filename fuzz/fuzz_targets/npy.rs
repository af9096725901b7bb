#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let limits = sdc_engine::io::Limits { max_width: 4096, max_height: 4096, max_pixels: 1 << 20, max_file_bytes: 1 << 24, max_alloc_bytes: 1 << 26 };
    if let Ok(array) = sdc_engine::io::decode_npy(data, &limits) {
        let shape = array.shape();
        let bytes = match &array {
            sdc_engine::io::NpyImage::F32(i) => sdc_engine::io::encode_npy_f32(i),
            sdc_engine::io::NpyImage::U8(i) => sdc_engine::io::encode_npy_u8(i),
        };
        let back = sdc_engine::io::decode_npy(&bytes, &limits).expect("round trip");
        assert_eq!(back.shape(), shape);
        // Any decoded array either becomes a feature map or is refused with an error.
        let _ = sdc_engine::descriptor::stored::feature_map_from_npy(array, None);
    }
});
