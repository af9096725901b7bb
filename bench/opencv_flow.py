#!/usr/bin/env python3
"""OpenCV optical flow (DIS at PRESET_MEDIUM, and Farneback) on the flow scenes of a data
folder, with the metrics of `sdc eval --task flow` (EPE, bad3 = % of GT pixels with end-point
error > 3 px, over all GT pixels that are not marked invalid; noc where an occlusion mask
exists) and seconds, so one run shows ours beside OpenCV's:

  python bench/opencv_flow.py --data ../shared/data --json
  ./target/release/sdc eval --data ../shared/data --task flow --matchers cpm,ffpp --descriptors sift,tiny

Layouts read: Sintel (clean|final/frame_A.png, frame_B.png, flow/frame_A.flo, occlusions/,
invalid/; `clean` preferred), FlyingChairs (<id>-img0.ppm, <id>-img1.ppm, <id>-gt.flo),
KITTI flow (image_2/<id>_10.png, _11.png, flow_occ|flow_noc/<id>_10.png). Both methods
run on gray images and are dense (density 100 %). Needs opencv-python-headless and numpy;
not a test dependency.
"""
import argparse
import glob
import json
import os
import time

import cv2
import numpy as np


def read_flo(path):
    with open(path, "rb") as f:
        tag = np.fromfile(f, "<f4", 1)[0]
        if abs(tag - 202021.25) > 1e-3:
            raise ValueError(f"{path}: not a .flo file")
        w, h = np.fromfile(f, "<i4", 2)
        data = np.fromfile(f, "<f4", 2 * w * h).reshape(h, w, 2)
    data = data.astype(np.float32)
    data[np.abs(data) > 1e9] = np.nan
    return data


def read_kitti_flow(path):
    v = cv2.imread(path, cv2.IMREAD_UNCHANGED)[:, :, ::-1].astype(np.float32)  # BGR -> RGB
    f = (v[:, :, :2] - 32768.0) / 64.0
    f[v[:, :, 2] == 0] = np.nan
    return f


def mask(path):
    m = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    return None if m is None else m > 0


def scene(d):
    j = lambda *p: os.path.join(d, *p)
    flo = glob.glob(j("flow", "*.flo"))
    if len(flo) == 1:
        name = os.path.splitext(os.path.basename(flo[0]))[0]  # frame_A
        for pas in ("clean", "final"):
            a = j(pas, name + ".png")
            if os.path.isfile(a):
                pngs = sorted(glob.glob(j(pas, "*.png")))
                b = pngs[pngs.index(a) + 1] if pngs.index(a) + 1 < len(pngs) else None
                if b is None:
                    return None
                occ = mask(j("occlusions", name + ".png")) if os.path.isfile(j("occlusions", name + ".png")) else None
                inv = mask(j("invalid", name + ".png")) if os.path.isfile(j("invalid", name + ".png")) else None
                return a, b, read_flo(flo[0]), occ, inv
    gt = glob.glob(j("*-gt.flo"))
    if len(gt) == 1:
        stem = gt[0][: -len("-gt.flo")]
        return stem + "-img0.ppm", stem + "-img1.ppm", read_flo(gt[0]), None, None
    left = glob.glob(j("image_2", "*_10.png"))
    if len(left) == 1:
        name = os.path.basename(left[0])
        for g in ("flow_occ", "flow_noc"):
            if os.path.isfile(j(g, name)):
                return left[0], left[0].replace("_10.png", "_11.png"), read_kitti_flow(j(g, name)), None, None
    return None


def metrics(flow, gt, noc, invalid):
    valid = np.isfinite(gt).all(axis=2)
    if invalid is not None:
        valid &= ~invalid
    err = np.linalg.norm(flow - gt, axis=2)
    out = {"epe": float(err[valid].mean()), "bad3": 100.0 * float((err[valid] > 3).mean()), "density": 100.0}
    if noc is not None:
        v = valid & noc
        out["noc"] = {"epe": float(err[v].mean()), "bad3": 100.0 * float((err[v] > 3).mean())}
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--data", required=True)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    cv2.setNumThreads(2)
    out = []
    for d in sorted({os.path.dirname(f) for f in glob.glob(os.path.join(a.data, "**", "*"), recursive=True)}):
        s = scene(d)
        if s is None:
            continue
        fa, fb, gt, occ, inv = s
        g1 = cv2.imread(fa, cv2.IMREAD_GRAYSCALE)
        g2 = cv2.imread(fb, cv2.IMREAD_GRAYSCALE)
        noc = None if occ is None else ~occ
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        methods = {
            "opencv-dis-medium": lambda: dis.calc(g1, g2, None),
            "opencv-farneback": lambda: cv2.calcOpticalFlowFarneback(g1, g2, None, 0.5, 5, 15, 3, 5, 1.2, 0),
        }
        for name, run in methods.items():
            t = time.perf_counter()
            flow = run()
            secs = time.perf_counter() - t
            r = {"scene": os.path.relpath(d, a.data), "matcher": name, "seconds": secs}
            r.update(metrics(flow, gt, noc, inv))
            out.append(r)
    if a.json:
        print(json.dumps(out))
    else:
        for r in out:
            noc = f"  noc bad3 {r['noc']['bad3']:.2f}" if "noc" in r else ""
            print(f"{r['scene']:<22} {r['matcher']:<18} EPE {r['epe']:.3f}  bad3 {r['bad3']:.2f}{noc}  {r['seconds']:.3f} s")


if __name__ == "__main__":
    main()
