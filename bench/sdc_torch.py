"""The SDC / Tiny networks (and Table 1's stride-1 baselines DilNet and LargeNet) in PyTorch, written to match engine/src/nn/model.rs exactly:
valid convolutions, every branch centre-cropped to the block's common size, ELU, per-pixel L2
normalisation. Module paths (blocks.{i}.convs.{j}.weight|bias) equal the burn module's, so a
state_dict of this module loads with `sdc eval --weights FILE.pt`.
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

MEAN = [0.3534, 0.3448, 0.3295]
STD = [0.2492, 0.2465, 0.2446]


class SDCBlock(nn.Module):
    def __init__(self, cin, branch, k, dilations, share=False, activation=True):
        super().__init__()
        self.k, self.dilations, self.activation = k, list(dilations), activation
        n = 1 if share else len(self.dilations)
        self.convs = nn.ModuleList([nn.Conv2d(cin, branch, k) for _ in range(n)])
        self.margin = (k - 1) // 2 * max(self.dilations)

    def forward(self, x):
        h, w = x.shape[-2:]
        outs = []
        for i, d in enumerate(self.dilations):
            conv = self.convs[min(i, len(self.convs) - 1)]
            o = self.margin - (self.k - 1) // 2 * d
            xi = x[:, :, o:h - o, o:w - o]
            outs.append(F.conv2d(xi, conv.weight, conv.bias, dilation=d))
        y = torch.cat(outs, 1)
        return F.elu(y) if self.activation else y


def preset(name):
    if name == "sdc":
        widths, cin, blocks = [64, 64, 128, 256, 128], 3, []
        for c in widths:
            blocks.append(SDCBlock(cin, c // 4, 5, [1, 2, 3, 4]))
            cin = c
        return blocks
    if name == "tiny":
        cin, blocks = 3, []
        for b in [16, 32, 56, 40]:
            blocks.append(SDCBlock(cin, b, 3, [1, 2, 3], share=True))
            cin = 3 * b
        return blocks
    # Table 1's stride-1 baselines (engine/src/nn/model.rs: one-branch blocks).
    if name == "dilnet":
        k, layers = 7, [(64, 1), (64, 2), (128, 3), (128, 4), (128, 3), (256, 2), (128, 1)]
    elif name == "largenet":
        k, layers = 17, [(64, 1), (64, 1), (128, 1), (256, 1), (128, 1)]
    else:
        raise ValueError(name)
    cin, blocks = 3, []
    for c, d in layers:
        blocks.append(SDCBlock(cin, c, k, [d]))
        cin = c
    return blocks


class SDCNet(nn.Module):
    def __init__(self, name):
        super().__init__()
        self.blocks = nn.ModuleList(preset(name))
        self.margin = sum(b.margin for b in self.blocks)

    def forward(self, x):
        for b in self.blocks:
            x = b(x)
        return x / torch.sqrt((x * x).sum(1, keepdim=True) + 1e-12)

    def dense(self, rgb):
        """rgb: [1, 3, h, w] in [0, 1] -> [1, dim, h, w], reflection-padded as the engine."""
        mean = torch.tensor(MEAN).view(1, 3, 1, 1)
        std = torch.tensor(STD).view(1, 3, 1, 1)
        x = (rgb - mean) / std
        m = self.margin
        return self(F.pad(x, (m, m, m, m), mode="reflect"))


def test_image(w, h):
    """The deterministic image `sdc bench descriptor` uses."""
    img = torch.empty(1, 3, h, w)
    for y in range(h):
        for x in range(w):
            for c in range(3):
                img[0, c, y, x] = (((x * 37 + y * 91 + c * 17) ^ (x * y)) % 251) / 250.0
    return img
