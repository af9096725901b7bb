#!/usr/bin/env python3
"""Writes the .npy fixtures of tests/tests/npy_numpy.rs with NumPy itself (run from this
folder: `python make_npy.py`; made with NumPy 2.4.6). Each value is a formula of its index
that the Rust test recomputes."""
import numpy as np

h, w, c = 3, 5, 4
y, x, k = np.meshgrid(np.arange(h), np.arange(w), np.arange(c), indexing="ij")
np.save("float32_3x5x4.npy", (x * 100 + y * 10 + k - 7.5).astype(np.float32))
np.save("float64_3x5.npy", (x[:, :, 0] * 0.25 - y[:, :, 0]).astype(np.float64))
np.save("bigendian_3x5x4.npy", (x * 100 + y * 10 + k - 7.5).astype(">f4"))
# Packed bits: bit j of pixel (x, y) is set when (x + 2 y + j) % 3 == 0, 12 bits in 2 bytes.
bits = ((x[:, :, :1] + 2 * y[:, :, :1] + np.arange(12)) % 3 == 0).astype(np.uint8)
np.save("bits_3x5x2.npy", np.packbits(bits, axis=2, bitorder="little"))
np.save("fortran_3x5x4.npy", np.asfortranarray((x + y + k).astype(np.float32)))
np.save("int32_3x5.npy", (x[:, :, 0] + y[:, :, 0]).astype(np.int32))
np.save("float16_3x5x4.npy", (x * 100 + y * 10 + k - 7.5).astype(np.float16))
