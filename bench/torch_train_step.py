"""One triplet training step in PyTorch CPU, the same as `sdc bench train-step`: `batch`
triplets of receptive-field-sized patches (81x81 for sdc, 25x25 for tiny) through the network
with shared weights (valid convolutions, so each patch yields one descriptor), the thresholded
hinge loss (tau = 0.3, m = 1.0 on squared distances), backward and one Adam step.

    ~/.cache/sdc-bench-venv/bin/python bench/torch_train_step.py --preset sdc --batch 32 --threads 2 --repeat 3 --json
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn.functional as F

from sdc_torch import SDCNet


def rf(net):
    return 2 * net.margin + 1


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="tiny", choices=["sdc", "tiny"])
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", action="store_true")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast + channels_last (PyTorch's best CPU mode)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = SDCNet(a.preset)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    s = rf(net)
    # Reference, positive and negative patches of one batch, stacked as the burn step does.
    x = torch.randn(3 * a.batch, 3, s, s)
    import contextlib
    if a.bf16:
        net = net.to(memory_format=torch.channels_last)
        x = x.to(memory_format=torch.channels_last)
    amp = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if a.bf16 else contextlib.nullcontext

    def step():
        opt.zero_grad()
        with amp():
            f = net(x).flatten(1).float()
            r, q, n = f[: a.batch], f[a.batch : 2 * a.batch], f[2 * a.batch :]
            dp = ((r - q) ** 2).sum(1)
            dn = ((r - n) ** 2).sum(1)
            loss = (F.relu(dp - 0.3) + F.relu(1.0 + 0.3 - dn)).mean()
        loss.backward()
        opt.step()
        return float(loss.detach())

    step()  # warm-up
    times = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    out = {
        "tool": "pytorch",
        "version": torch.__version__,
        "preset": a.preset,
        "batch": a.batch,
        "patch": s,
        "threads": a.threads,
        "precision": "bf16" if a.bf16 else "fp32",
        "seconds": statistics.median(times),
        "all_seconds": times,
    }
    print(json.dumps(out) if a.json else f"{a.preset}: {out['seconds']:.3f} s per step")


if __name__ == "__main__":
    main()
