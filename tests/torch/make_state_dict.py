#!/usr/bin/env python3
"""Writes the PyTorch-import fixtures (run once, from the repository root; needs torch and
safetensors; the tests themselves do not need Python):

  tests/torch/tiny_state_dict.pt           torch.save(state_dict) of a seeded Tiny network
  tests/torch/tiny_state_dict.safetensors  the same tensors as safetensors
  tests/torch/tiny_expected.json           its dense descriptors of a 30x26 test image at a few
                                           pixels, computed by PyTorch

  ~/.cache/sdc-bench-venv/bin/python tests/torch/make_state_dict.py
"""
import json
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "bench"))
from sdc_torch import SDCNet, test_image  # noqa: E402

here = os.path.dirname(os.path.abspath(__file__))
torch.manual_seed(1234)
net = SDCNet("tiny").eval()
# Make the biases non-trivial too.
with torch.no_grad():
    for p in net.parameters():
        if p.dim() == 1:
            p.uniform_(-0.1, 0.1)
sd = {k: v.contiguous() for k, v in net.state_dict().items()}
torch.save(sd, os.path.join(here, "tiny_state_dict.pt"))
from safetensors.torch import save_file  # noqa: E402

save_file(sd, os.path.join(here, "tiny_state_dict.safetensors"))
w, h = 30, 26
with torch.no_grad():
    out = net.dense(test_image(w, h))[0]
pixels = [(0, 0), (29, 25), (15, 13), (3, 20)]
expected = {
    "image": {"width": w, "height": h, "formula": "(((x*37 + y*91 + c*17) ^ (x*y)) % 251) / 250"},
    "keys": sorted(sd.keys()),
    "pixels": [{"x": x, "y": y, "descriptor": out[:, y, x].tolist()} for (x, y) in pixels],
}
with open(os.path.join(here, "tiny_expected.json"), "w") as f:
    json.dump(expected, f)
print("wrote", sorted(os.listdir(here)))
