"""PyTorch CPU reference for `uwdt bench train`: the same network and training step.

The paper's model as uwdt builds it (crates/nn/src/model.rs): CNN encoder (3x3 stride-2
convolutions 4->32->64->128, batch norm, ReLU, spatial dropout, flatten, linear to d=32),
tokens (R_t, s_t, a_t) + timestep embedding, LayerNorm, 4 pre-LN GPT-2 blocks with one
head, final LayerNorm, action head on the state tokens; masked cross-entropy, AdamW,
gradient-norm clip. Only the valid (non-padding) states go through the encoder.

Prints one JSON object: median milliseconds per training step (B, K) and per decision
(one window of K steps: one encoder pass for the new state + the transformer).

    python bench/pytorch_reference.py --threads 2 --batch 16 --context 20 --runs 30
"""

import argparse
import json
import math
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Block(nn.Module):
    def __init__(self, d, heads, ratio, p):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.qkv, self.proj = nn.Linear(d, 3 * d), nn.Linear(d, d)
        self.fc, self.out = nn.Linear(d, ratio * d), nn.Linear(ratio * d, d)
        self.heads, self.p = heads, p
        self.drop = nn.Dropout(p)

    def forward(self, x, mask):
        b, t, d = x.shape
        h = self.heads
        q, k, v = self.qkv(self.ln1(x)).split(d, dim=-1)
        q, k, v = (z.view(b, t, h, d // h).transpose(1, 2) for z in (q, k, v))
        att = (q @ k.transpose(-2, -1)) / math.sqrt(d // h) + mask
        att = self.drop(att.softmax(-1))
        y = (att @ v).transpose(1, 2).reshape(b, t, d)
        x = x + self.drop(self.proj(y))
        return x + self.drop(self.out(F.gelu(self.fc(self.ln2(x)), approximate="tanh")))


class DecisionTransformer(nn.Module):
    def __init__(self, grid=(4, 50, 41), channels=(32, 64, 128), d=32, layers=4, heads=1,
                 actions=5, max_t=64, p_spatial=0.1, p=0.1):
        super().__init__()
        conv, c = [], grid[0]
        for o in channels:
            conv += [nn.Conv2d(c, o, 3, 2, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(),
                     nn.Dropout2d(p_spatial)]
            c = o
        self.conv = nn.Sequential(*conv, nn.Flatten())
        self.proj = nn.LazyLinear(d)
        self.rtg = nn.Linear(1, d)
        self.action = nn.Embedding(actions + 1, d)
        self.time = nn.Embedding(max_t, d)
        self.ln = nn.LayerNorm(d)
        self.blocks = nn.ModuleList(Block(d, heads, 4, p) for _ in range(layers))
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, actions)
        self.drop = nn.Dropout(p)
        self.d = d

    def encode(self, states):
        return self.proj(self.conv(states))

    def logits(self, emb, rtg, act, ts, valid):
        b, k, d = emb.shape
        te = self.time(ts)
        x = torch.stack([self.rtg(rtg) + te, emb + te, self.action(act) + te], 2).reshape(b, 3 * k, d)
        x = self.drop(self.ln(x))
        t = 3 * k
        causal = torch.triu(torch.ones(t, t, dtype=torch.bool), 1)
        keys = ~valid.repeat_interleave(3, 1)
        mask = torch.zeros(b, 1, t, t).masked_fill(causal | keys[:, None, None, :], -1e9)
        for blk in self.blocks:
            x = blk(x, mask)
        return self.head(self.ln_f(x).reshape(b, k, 3, d)[:, :, 1])


def median_ms(f, runs):
    f()
    v = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        v.append((time.perf_counter() - t0) * 1000)
    return statistics.median(v)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--context", type=int, default=20)
    ap.add_argument("--runs", type=int, default=30)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    b, k = a.batch, a.context
    m = DecisionTransformer()
    m.encode(torch.zeros(2, 4, 50, 41))  # materialise the lazy layer
    opt = torch.optim.AdamW(m.parameters(), lr=1e-5, weight_decay=5e-5)
    states = torch.rand(b * k, 4, 50, 41) * 2 - 1
    rtg = torch.rand(b, k, 1)
    act = torch.randint(0, 5, (b, k))
    ts = torch.arange(k).repeat(b, 1)
    valid = torch.ones(b, k, dtype=torch.bool)
    target = torch.randint(0, 5, (b, k))

    def step():
        m.train()
        emb = m.encode(states).reshape(b, k, -1)
        logits = m.logits(emb, rtg, act, ts, valid)
        loss = F.cross_entropy(logits.reshape(-1, 5), target.reshape(-1))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 0.25)
        opt.step()

    train_ms = median_ms(step, a.runs)
    m.eval()
    cache = m.encode(states[:k]).detach()[None]
    one = states[:1]

    @torch.no_grad()
    def decide():
        e = m.encode(one)
        emb = torch.cat([cache[:, 1:], e[None]], 1)
        m.logits(emb, rtg[:1], act[:1], ts[:1], valid[:1]).softmax(-1)

    infer_ms = median_ms(decide, a.runs * 10)
    print(json.dumps({
        "framework": f"pytorch {torch.__version__}",
        "threads": a.threads,
        "batch": b,
        "context": k,
        "train_step_ms": train_ms,
        "decision_ms": infer_ms,
        "parameters": sum(p.numel() for p in m.parameters()),
    }))


if __name__ == "__main__":
    main()
