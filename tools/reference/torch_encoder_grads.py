"""PyTorch reference for uwdt's fused CNN encoder (tests/torch_gradients.rs).

Reads from --dir: x.npy [n, H, W, C] (channels last), keep{i}.npy [n, O_i] (dropout
multipliers), w{i}.npy [k, k, C, O], g{i}.npy, b{i}.npy [O] per block, pw.npy [flat, d],
pb.npy [d], r.npy [n, d]. Runs conv (stride 2, padding 1, no bias) -> BatchNorm2d in
training mode (batch statistics) -> ReLU -> x keep, for each block, then flatten in
channels-last order and the linear layer, in float64; loss = sum(out * r). Writes out.npy
and the gradient of every parameter as grad_<name>.npy (in uwdt's layouts).
"""

import argparse
import os

import numpy as np
import torch
import torch.nn.functional as F


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", required=True)
    a = ap.parse_args()
    load = lambda n: torch.tensor(np.load(os.path.join(a.dir, n + ".npy")), dtype=torch.float64)
    x = load("x").permute(0, 3, 1, 2)  # NCHW
    blocks = 0
    while os.path.exists(os.path.join(a.dir, f"w{blocks}.npy")):
        blocks += 1
    params = {}
    for i in range(blocks):
        for n in ("w", "g", "b"):
            params[f"{n}{i}"] = load(f"{n}{i}").requires_grad_(True)
    params["pw"] = load("pw").requires_grad_(True)
    params["pb"] = load("pb").requires_grad_(True)
    h = x
    for i in range(blocks):
        w = params[f"w{i}"].permute(3, 2, 0, 1)  # [k,k,C,O] -> [O,C,k,k]
        h = F.conv2d(h, w, stride=2, padding=1)
        h = F.batch_norm(h, None, None, params[f"g{i}"], params[f"b{i}"], training=True, eps=1e-5)
        h = F.relu(h) * load(f"keep{i}")[:, :, None, None]
    flat = h.permute(0, 2, 3, 1).reshape(h.shape[0], -1)  # channels-last flatten
    out = flat @ params["pw"] + params["pb"]
    (out * load("r")).sum().backward()
    np.save(os.path.join(a.dir, "out.npy"), out.detach().numpy().astype(np.float32))
    for k, v in params.items():
        np.save(os.path.join(a.dir, f"grad_{k}.npy"), v.grad.numpy().astype(np.float32))


if __name__ == "__main__":
    main()
