#!/usr/bin/env python3
"""Times the SDC / Tiny (or DilNet / LargeNet) forward in PyTorch on the CPU, the way `sdc bench descriptor` times ours:
same network, same input size, same thread count, median of --repeat runs after one warm-up.

  python bench/torch_sdc.py --descriptor sdc --width 620 --height 375 --threads 2 --json

--bf16 runs PyTorch's best CPU mode here: bfloat16 autocast with channels_last tensors (oneDNN
picks its AMX / AVX512-BF16 kernels where the CPU has them).

--mode valid (default) runs exactly our work: valid convolutions on the image padded by RF/2.
--mode same runs the usual PyTorch formulation (zero 'same' padding in every layer on the
unpadded image), which does slightly less work and gives different border descriptors.
Needs torch (see bench/README.md); not a test dependency.
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn.functional as F

from sdc_torch import SDCNet


def same_forward(net, x):
    for b in net.blocks:
        outs = []
        for i, d in enumerate(b.dilations):
            conv = b.convs[min(i, len(b.convs) - 1)]
            outs.append(F.conv2d(x, conv.weight, conv.bias, dilation=d, padding=(b.k - 1) // 2 * d))
        x = F.elu(torch.cat(outs, 1))
    return x / torch.sqrt((x * x).sum(1, keepdim=True) + 1e-12)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--descriptor", default="sdc", choices=["sdc", "tiny", "dilnet", "largenet"])
    p.add_argument("--width", type=int, default=620)
    p.add_argument("--height", type=int, default=375)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--mode", default="valid", choices=["valid", "same"])
    p.add_argument("--json", action="store_true")
    p.add_argument("--bf16", action="store_true", help="bfloat16 autocast + channels_last")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    net = SDCNet(a.descriptor).eval()
    m = net.margin
    if a.mode == "valid":
        x = torch.rand(1, 3, a.height + 2 * m, a.width + 2 * m)
        run = lambda: net(x)
    else:
        x = torch.rand(1, 3, a.height, a.width)
        run = lambda: same_forward(net, x)
    if a.bf16:
        net = net.to(memory_format=torch.channels_last)
        x = x.to(memory_format=torch.channels_last)
    import contextlib
    amp = torch.autocast("cpu", dtype=torch.bfloat16) if a.bf16 else contextlib.nullcontext()
    with torch.no_grad(), amp:
        run()
        times = []
        for _ in range(a.repeat):
            t = time.perf_counter()
            y = run()
            times.append(time.perf_counter() - t)
    assert y.shape[-2:] == (a.height, a.width), y.shape
    macs = sum(
        b.convs[0].weight.numel() * len(b.dilations) for b in net.blocks
    )
    gflop = 2.0 * macs * a.width * a.height / 1e9
    med = statistics.median(times)
    r = {"descriptor": a.descriptor, "impl": f"pytorch-{torch.__version__}-{a.mode}",
         "precision": "bf16" if a.bf16 else "fp32", "width": a.width,
         "height": a.height, "threads": a.threads, "seconds": med, "all_seconds": times,
         "gflop": gflop, "gflops": gflop / med}
    print(json.dumps(r) if a.json else f"{a.descriptor} pytorch ({a.mode}, {'bf16' if a.bf16 else 'fp32'}) {a.width}x{a.height}: {med:.3f} s, {gflop / med:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
