#!/usr/bin/env python3
"""OpenCV StereoSGBM (MODE_HH, 8 paths) on the stereo scenes of a data folder, with the same
disparity range rule and metrics as `sdc eval` (bad3 / bad3_all / EPE / density over all GT
pixels, seconds), so one run shows ours beside OpenCV's:

  python bench/opencv_stereo.py --data ../shared/data --json
  ./target/release/sdc eval --data ../shared/data --matchers sgm,wta --descriptors census --json

Disparity ranges: `sdc`'s `--max-disp D` is inclusive (0 ..= D, D + 1 disparities); OpenCV's
numDisparities counts them and must be a multiple of 16. Over a data folder both use the same
range (sdc's default, D + 1 = the GT maximum + 1 rounded up to 16); `--bench WxHxD` gives OpenCV
the multiple of 16 at or above D + 1 (exactly D + 1 when that is one).

Layouts read: Middlebury 2001 (im2/im6 + disp2.pgm at scale 8, tsukuba at 16), Middlebury 2003
(im2/im6 + disp2.png at scale 4), Middlebury 2014 / ETH3D (im0/im1 + disp0*.pfm), KITTI
(image_0|2, image_1|3, disp_noc*/ or disp_occ*/). Needs opencv-python-headless and numpy;
not a test dependency.
"""
import argparse
import glob
import json
import os
import time

import cv2
import numpy as np


def read_pfm(path):
    with open(path, "rb") as f:
        if f.readline().strip() != b"Pf":
            raise ValueError(f"{path}: not a 1-channel PFM")
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.fromfile(f, "<f4" if scale < 0 else ">f4", w * h).reshape(h, w)
    d = np.flipud(data).astype(np.float32)
    d[~np.isfinite(d)] = np.nan
    return d


def scaled(path, s):
    v = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if v.ndim == 3:
        v = v[:, :, 0]
    d = v.astype(np.float32) / s
    d[v == 0] = np.nan
    return d


def kitti(path):
    v = cv2.imread(path, cv2.IMREAD_UNCHANGED).astype(np.float32)
    d = v / 256.0
    d[v == 0] = np.nan
    return d


def scene(d):
    j = lambda *p: os.path.join(d, *p)
    if os.path.isfile(j("im2.ppm")) and os.path.isfile(j("disp2.pgm")):
        return j("im2.ppm"), j("im6.ppm"), scaled(j("disp2.pgm"), 8)
    if os.path.isfile(j("scene1.row3.col3.ppm")):
        return j("scene1.row3.col3.ppm"), j("scene1.row3.col4.ppm"), scaled(j("truedisp.row3.col3.pgm"), 16)
    if os.path.isfile(j("im2.png")) and os.path.isfile(j("disp2.png")):
        return j("im2.png"), j("im6.png"), scaled(j("disp2.png"), 4)
    if os.path.isfile(j("im0.png")):
        for g in ("disp0GT.pfm", "disp0.pfm"):
            if os.path.isfile(j(g)):
                return j("im0.png"), j("im1.png"), read_pfm(j(g))
    for l, r in (("image_0", "image_1"), ("image_2", "image_3")):
        left = glob.glob(j(l, "*_10.png"))
        if len(left) == 1:
            name = os.path.basename(left[0])
            for g in ("disp_occ", "disp_occ_0", "disp_noc", "disp_noc_0"):
                if os.path.isfile(j(g, name)):
                    return left[0], j(r, name), kitti(j(g, name))
    return None


def bench(spec, repeat, as_json):
    """Times SGBM-HH on the synthetic pair `sdc bench matcher` uses (same texture and shift)."""
    w, h, d = map(int, spec.split("x"))
    shift = d // 3
    y, x = np.mgrid[0:h, 0:w + shift].astype(np.int64)
    tex = ((((x * 37 + y * 91) ^ (x * y)) % 251) / 250.0 * 255).astype(np.uint8)
    left, right = np.ascontiguousarray(tex[:, :w]), np.ascontiguousarray(tex[:, shift:shift + w])
    nd = (d + 1 + 15) // 16 * 16
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=nd, blockSize=5,
                                 P1=8 * 25, P2=32 * 25, mode=cv2.STEREO_SGBM_MODE_HH)
    sgbm.compute(left, right)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        sgbm.compute(left, right)
        times.append(time.perf_counter() - t)
    r = {"matcher": "opencv-sgbm-hh", "width": w, "height": h, "num_disparities": nd,
         "threads": cv2.getNumThreads(), "seconds": sorted(times)[len(times) // 2], "all_seconds": times}
    print(json.dumps(r) if as_json else f"OpenCV SGBM-HH {w}x{h}, {nd} disparities: {r['seconds']:.3f} s (median of {repeat})")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--data")
    p.add_argument("--bench", metavar="WxHxD", help="time SGBM on a synthetic pair instead")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    cv2.setNumThreads(2)
    if a.bench:
        bench(a.bench, a.repeat, a.json)
        return
    if not a.data:
        p.error("--data or --bench is needed")
    out = []
    for d in sorted({os.path.dirname(f) for f in glob.glob(os.path.join(a.data, "**", "*"), recursive=True)}):
        s = scene(d)
        if s is None:
            continue
        lp, rp, gt = s
        left = cv2.imread(lp, cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(rp, cv2.IMREAD_GRAYSCALE)
        valid = np.isfinite(gt)
        # The range of `sdc eval`'s default: `--max-disp` D (inclusive) is the GT maximum
        # rounded up so that D + 1 is a multiple of 16; OpenCV counts them: numDisparities = D + 1.
        num_disp = (int(np.nanmax(gt)) + 1 + 15) // 16 * 16
        max_disp = num_disp - 1
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disp, blockSize=5,
                                     P1=8 * 25, P2=32 * 25, mode=cv2.STEREO_SGBM_MODE_HH)
        t = time.perf_counter()
        raw = sgbm.compute(left, right)
        secs = time.perf_counter() - t
        disp = raw.astype(np.float32) / 16.0
        disp[raw < 0] = np.nan
        est = valid & np.isfinite(disp)
        err = np.abs(disp - gt)
        n_gt, n_est = int(valid.sum()), int(est.sum())
        bad = int((err[est] > 3).sum())
        out.append({"scene": os.path.relpath(d, a.data), "matcher": "opencv-sgbm-hh", "max_disp": max_disp,
                    "epe": float(err[est].mean()) if n_est else None,
                    "bad3": 100.0 * bad / n_est if n_est else None,
                    "bad3_all": 100.0 * (bad + n_gt - n_est) / n_gt,
                    "density": 100.0 * n_est / n_gt, "seconds": secs})
    if a.json:
        print(json.dumps(out))
    else:
        for r in out:
            print(f"{r['scene']:<26} bad3 {r['bad3']:.2f}  bad3_all {r['bad3_all']:.2f}  EPE {r['epe']:.3f}  density {r['density']:.1f}  {r['seconds']:.3f} s")


if __name__ == "__main__":
    main()
