#!/usr/bin/env python3
"""Writes the bad-file corpus (run from this folder; standard library only).

Every file here must make its reader return an error, never panic or succeed:
tests/tests/bad_files.rs asserts that for each of them.
"""
import struct
import zlib


def png(width, height, bit_depth, color_type, raw_rows):
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    data = b"".join(b"\x00" + r for r in raw_rows)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(data)) + chunk(b"IEND", b"")


def write(name, data):
    with open(name, "wb") as f:
        f.write(data)


gray8 = png(16, 8, 8, 0, [bytes(range(16))] * 8)
write("truncated.png", gray8[: len(gray8) // 2])
write("empty.png", b"")
write("not_an_image.png", b"this is plain text, not a PNG\n")
# PNG whose IHDR claims 100000 x 100000 pixels (over the default limits) with a tiny IDAT.
write("lying_size.png", png(100000, 100000, 8, 0, [b"\x00"]))
write("kitti_disparity_8bit.png", gray8)
write("kitti_flow_gray16.png", png(4, 4, 16, 0, [b"\x00\x01" * 4] * 4))
write("scaled_disparity_rgb_mixed.png", png(2, 2, 8, 2, [b"\x10\x20\x30" * 2] * 2))
write("mask_16bit.png", png(4, 4, 16, 0, [b"\xff\xff" * 4] * 4))

write("bad_magic.pfm", b"P7\n4 4\n-1.0\n" + b"\x00" * 64)
write("truncated.pfm", b"Pf\n100 100\n-1.0\n" + struct.pack("<10f", *range(10)))
write("lying_size.pfm", b"Pf\n1000000 1000000\n-1.0\n" + b"\x00" * 16)
write("zero_scale.pfm", b"Pf\n2 2\n0.0\n" + b"\x00" * 16)
write("nan_scale.pfm", b"Pf\n2 2\nnan\n" + b"\x00" * 16)
write("bad_width.pfm", b"Pf\n-2 2\n-1.0\n" + b"\x00" * 16)
write("color.pfm", b"PF\n2 2\n-1.0\n" + b"\x00" * 48)  # 3 channels: not a disparity map
write("empty.pfm", b"")

tag = struct.pack("<f", 202021.25)
write("bad_tag.flo", struct.pack("<fii", 1.0, 2, 2) + b"\x00" * 32)
write("truncated.flo", tag + struct.pack("<ii", 10, 10) + b"\x00" * 40)
write("lying_size.flo", tag + struct.pack("<ii", 2_000_000_000, 2_000_000_000) + b"\x00" * 8)
write("negative_size.flo", tag + struct.pack("<ii", -4, 4) + b"\x00" * 8)
write("nan.flo", tag + struct.pack("<ii", 1, 1) + struct.pack("<2f", float("nan"), 0.0))
write("empty.flo", b"")

# A valid 8x8 PFM whose size does not match tsukuba (384x288) when used as its GT.
write("gt_wrong_size.pfm", b"Pf\n8 8\n-1.0\n" + struct.pack("<64f", *([1.0] * 64)))
# Pair of differently sized images.
write("pair_left_16x8.png", gray8)
write("pair_right_8x8.png", png(8, 8, 8, 0, [bytes(range(8))] * 8))

write("scene_unknown_key.toml", b'first = "pair_left_16x8.png"\nsecond = "pair_left_16x8.png"\ncolour = "red"\n')
write("scene_missing_image.toml", b'first = "does_not_exist.png"\nsecond = "pair_left_16x8.png"\n')
write("scene_not_toml.toml", b"first = = =\n")
write("scene_pair_mismatch.toml", b'first = "pair_left_16x8.png"\nsecond = "pair_right_8x8.png"\n')


def npy(descr, shape, data, version=1):
    """A .npy file as NumPy writes it (header padded to 64 bytes), with any data after it."""
    dict_ = "{'descr': '%s', 'fortran_order': False, 'shape': %s, }" % (descr, shape)
    pad = -(10 + len(dict_) + 1) % 64
    header = (dict_ + " " * pad + "\n").encode()
    return b"\x93NUMPY" + bytes([version, 0]) + struct.pack("<H", len(header)) + header + data


write("truncated.npy", npy("<f4", "(4, 4, 2)", b"\x00" * 20))
write("lying_shape.npy", npy("<f4", "(100000, 100000, 128)", b"\x00" * 16))
write("not_numpy.npy", b"\x93NUMPX\x01\x00" + b"\x00" * 32)
write("nan_features.npy", npy("<f4", "(1, 2, 2)", struct.pack("<4f", 0.5, float("nan"), 0.0, 1.0)))
write("complex.npy", npy("<c8", "(2, 2)", b"\x00" * 32))
write("bad_header.npy", npy("<f4", "[2, 2]", b"\x00" * 16))
