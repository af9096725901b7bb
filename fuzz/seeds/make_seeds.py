"""Writes the weights fuzz target's seed corpus into fuzz/corpus/weights/ (no torch needed).

- tiny.pt, tiny.safetensors: Tiny's test fixtures, valid;
- nan.safetensors, inf.safetensors: the same with one value non-finite;
- expanded.pt: a real tensor name whose zero-stride tensor is 40000 x 40000 from one stored
  float (a few bytes on disk, 6.4 GB if materialised), as PyTorch writes `zeros(1).expand(...)`.

Run from the repository root: python3 fuzz/seeds/make_seeds.py
"""
import io
import os
import shutil
import struct
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
OUT = os.path.join(ROOT, "fuzz", "corpus", "weights")
FIXTURES = os.path.join(ROOT, "tests", "torch")


def pickle_expanded():
    """The pickle protocol-2 bytes of {name: _rebuild_tensor_v2(storage, 0, size, stride)}."""
    b = io.BytesIO()
    w = b.write

    def unicode(s):
        s = s.encode()
        w(b"X" + struct.pack("<I", len(s)) + s)

    def int_(v):
        w(b"J" + struct.pack("<i", v))

    w(b"\x80\x02}(")  # PROTO 2, EMPTY_DICT, MARK
    unicode("blocks.0.convs.0.weight")
    w(b"ctorch._utils\n_rebuild_tensor_v2\n(")  # GLOBAL, MARK
    w(b"(")
    unicode("storage")
    w(b"ctorch\nFloatStorage\n")
    unicode("0")
    unicode("cpu")
    int_(1)
    w(b"tQ")  # TUPLE, BINPERSID
    int_(0)
    w(b"(")
    int_(40000)
    int_(40000)
    w(b"t(")
    int_(0)
    int_(0)
    w(b"t\x89")  # TUPLE, NEWFALSE
    w(b"ccollections\nOrderedDict\n)R")  # GLOBAL, EMPTY_TUPLE, REDUCE
    w(b"tR")  # TUPLE, REDUCE
    w(b"u.")  # SETITEMS, STOP
    return b.getvalue()


def write_pt(path, pkl, storages):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", pkl)
        z.writestr("archive/byteorder", "little")
        z.writestr("archive/.format_version", "1")
        for key, data in storages.items():
            z.writestr(f"archive/data/{key}", data)


def with_value(src, dst, value):
    data = bytearray(open(src, "rb").read())
    header = 8 + struct.unpack("<Q", data[:8])[0]
    at = header + (len(data) - header) // 8 * 4
    data[at : at + 4] = struct.pack("<f", value)
    open(dst, "wb").write(bytes(data))


def main():
    os.makedirs(OUT, exist_ok=True)
    shutil.copy(os.path.join(FIXTURES, "tiny_state_dict.pt"), os.path.join(OUT, "tiny.pt"))
    st = os.path.join(FIXTURES, "tiny_state_dict.safetensors")
    shutil.copy(st, os.path.join(OUT, "tiny.safetensors"))
    with_value(st, os.path.join(OUT, "nan.safetensors"), float("nan"))
    with_value(st, os.path.join(OUT, "inf.safetensors"), float("inf"))
    write_pt(os.path.join(OUT, "expanded.pt"), pickle_expanded(), {"0": struct.pack("<f", 0.0)})
    print("seeds in", OUT, sorted(os.listdir(OUT)))


if __name__ == "__main__":
    main()
