#!/usr/bin/env python3
"""Dense SDC / Tiny descriptors computed by PyTorch, written as `.npy` feature maps that
`sdc eval --features-left/--features-right`, `sdc triplets` and the explorer read: the
round trip of a descriptor computed outside SDC Explorer, and a cross-check of our inference
against PyTorch's with the same weights.

  sdc export --descriptor sdc --out sdc.safetensors          # the shipped weights
  python bench/torch_features.py --weights sdc.safetensors --descriptor sdc \
      --out feats/ L.png R.png [--compare ours/]             # feats/L.torch.npy, feats/R.torch.npy

The input is prepared as `engine/src/nn/dense.rs` prepares it: RGB in [0, 1] (gray replicated,
16-bit PNGs divided by 65535), normalised with the mean / std of the weights' config
(`sdc_config` metadata of `sdc export`), reflection-padded by half the receptive field; then
valid convolutions (`bench/sdc_torch.py`), fp32. `--compare DIR` reads `DIR/<stem>.<descriptor>.npy`
(from `sdc describe --precision fp32 ... --out DIR`) and prints the largest absolute difference
and the mean and lowest per-pixel cosine. Needs torch, numpy, safetensors and
opencv-python-headless (bench/README.md); not a test dependency.
"""
import argparse
import json
import os
import sys

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from safetensors import safe_open
from safetensors.torch import load_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from sdc_torch import MEAN, STD, SDCNet  # noqa: E402


def read_rgb(path):
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise SystemExit(f"{path}: cannot read the image")
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    img = img.astype(np.float32) / scale
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def main():
    p = argparse.ArgumentParser()
    p.add_argument("images", nargs="+")
    p.add_argument("--weights", required=True, help=".safetensors from `sdc export`")
    p.add_argument("--descriptor", default="sdc", choices=["sdc", "tiny"])
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--compare", help="folder of `sdc describe` maps to compare with")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    a = p.parse_args()
    stems = [os.path.splitext(os.path.basename(i))[0] for i in a.images]
    if len(set(stems)) != len(stems):
        raise SystemExit("two images of the same name would write one file: use one --out per image")
    outs = [os.path.join(a.out, f"{s}.torch.npy") for s in stems]
    for out in outs:
        if os.path.exists(out) and not a.overwrite:
            raise SystemExit(f"{out}: exists (pass --overwrite to replace it)")
    torch.set_num_threads(a.threads)
    net = SDCNet(a.descriptor).eval()
    net.load_state_dict(load_file(a.weights))
    mean, std = MEAN, STD
    with safe_open(a.weights, "pt") as f:
        meta = f.metadata() or {}
    if "sdc_config" in meta:
        config = json.loads(meta["sdc_config"])
        mean, std = config["mean"], config["std"]
    os.makedirs(a.out, exist_ok=True)
    m = net.margin
    for path, stem, out in zip(a.images, stems, outs):
        img = read_rgb(path)
        x = (img - np.array(mean, np.float32)) / np.array(std, np.float32)
        x = torch.from_numpy(x).permute(2, 0, 1)[None]
        x = F.pad(x, (m, m, m, m), mode="reflect")
        with torch.no_grad():
            y = net(x)[0].permute(1, 2, 0).contiguous().numpy()
        tmp = out + ".partial.npy"
        np.save(tmp, y.astype(np.float32))
        os.replace(tmp, out)
        line = {"image": path, "out": out, "shape": list(y.shape)}
        if a.compare:
            ours = np.load(os.path.join(a.compare, f"{stem}.{a.descriptor}.npy"))
            cos = (ours * y).sum(2) / np.maximum(
                np.linalg.norm(ours, axis=2) * np.linalg.norm(y, axis=2), 1e-12
            )
            line.update(
                max_abs_diff=float(np.abs(ours - y).max()),
                mean_cosine=float(cos.mean()),
                min_cosine=float(cos.min()),
            )
        print(json.dumps(line))


if __name__ == "__main__":
    main()
