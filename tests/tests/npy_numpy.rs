//! `.npy` interchange with NumPy: the fixtures in `tests/numpy/` were written by `np.save`
//! (`make_npy.py`); we read every variant it wrote, write byte-identical files, and refuse
//! the layouts we cannot read faithfully with a message naming the file.

use sdc_engine::descriptor::{read_feature_map, Distance};
use sdc_engine::image::Image;
use sdc_engine::io::{self, Limits, NpyImage};
use sdc_tests::root;

fn fixture(name: &str) -> std::path::PathBuf {
    root().join("tests/numpy").join(name)
}

fn expected_f32() -> Image<f32> {
    Image::from_fn(5, 3, 4, |x, y, k| (x * 100 + y * 10 + k) as f32 - 7.5).expect("size")
}

#[test]
fn numpy_arrays_read_as_numpy_wrote_them() {
    let lim = Limits::default();
    // The values are exact in float16 too.
    for name in [
        "float32_3x5x4.npy",
        "bigendian_3x5x4.npy",
        "float16_3x5x4.npy",
    ] {
        let got = io::read_npy(&fixture(name), &lim).expect(name);
        assert_eq!(got, NpyImage::F32(expected_f32()), "{name}");
    }
    let NpyImage::F32(d) = io::read_npy(&fixture("float64_3x5.npy"), &lim).expect("f8") else {
        panic!("float64 reads as float");
    };
    assert_eq!((d.width(), d.height(), d.channels()), (5, 3, 1));
    assert_eq!(d.get(3, 2, 0), 3.0 * 0.25 - 2.0);
    // Packed bits, little bit order: bit j of pixel (x, y) set when (x + 2y + j) % 3 == 0.
    let bits = read_feature_map(&fixture("bits_3x5x2.npy"), &lim, None).expect("bits");
    assert_eq!((bits.distance, bits.dim()), (Distance::Hamming, 16));
    let sdc_engine::descriptor::Features::Binary { words, .. } = &bits.features else {
        panic!("uint8 reads as binary");
    };
    for (x, y) in [(0, 0), (4, 2), (1, 1)] {
        let code = words.pixel(x, y)[0];
        for j in 0..16 {
            let want = j < 12 && (x + 2 * y + j) % 3 == 0;
            assert_eq!(code >> j & 1 == 1, want, "pixel ({x}, {y}) bit {j}");
        }
    }
}

#[test]
fn written_arrays_are_byte_identical_to_np_save() {
    let ours = io::encode_npy_f32(&expected_f32());
    let theirs = std::fs::read(fixture("float32_3x5x4.npy")).expect("fixture");
    assert_eq!(ours, theirs);
    let ours = io::encode_npy_f16(&expected_f32());
    let theirs = std::fs::read(fixture("float16_3x5x4.npy")).expect("fixture");
    assert_eq!(ours, theirs);
}

#[test]
fn layouts_that_would_be_misread_are_refused_naming_the_file() {
    let lim = Limits::default();
    for (name, needle) in [
        ("fortran_3x5x4.npy", "Fortran"),
        ("int32_3x5.npy", "dtype `<i4`"),
    ] {
        let e = io::read_npy(&fixture(name), &lim)
            .expect_err(name)
            .to_string();
        assert!(e.contains(name) && e.contains(needle), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
}
