#!/usr/bin/python3
"""Peer measurement for the edge-posterior test (tests/test_sbi.c, sbi/toy_edge).

Trains an sbi-style conditional MAF in plain PyTorch on the toy's simulations
and scores its posterior samples with the test's distance, so that the test's
thresholds rest on what the reference recipe reaches on the same data:

  flow      3 MADE blocks (nflows layout: hidden degrees (k mod (D-1)) + 1,
            a tanh context layer added to the first hidden layer, 3 tanh layers
            of 80 units), affine scale softplus(a) + 1e-3, a random permutation
            after every block; theta and x z-scored by the training split.
  training  Adam lr 5e-4, batch 128, global grad-norm clip 5, 10% validation,
            early stopping with patience 20, best weights restored (sbi train()).
  sampling  z ~ N(0, I) through the inverse, samples outside the prior box
            rejected and redrawn (sbi's default for a bounded prior); the
            rejected fraction is the "leakage".

Usage: PPD_TOY_OUT=DIR build/test_all --filter sbi/toy_edge   (writes the data)
       tools/toy_edge_peer.py DIR [SEED]
Prints the W1/sd of each marginal and the mode weight for observations A and B.
"""
import math
import sys

import numpy as np
import torch
from torch import nn

D, C, H, T = 2, 2, 80, 3


class Made(nn.Module):
    def __init__(self, gen):
        super().__init__()
        ind = torch.arange(1, D + 1)
        hid = torch.arange(H) % max(1, D - 1) + min(1, D - 1)
        outd = ind.repeat_interleave(2)
        self.register_buffer("m0", (hid[:, None] >= ind[None, :]).float())
        self.register_buffer("mh", (hid[:, None] >= hid[None, :]).float())
        self.register_buffer("mo", (outd[:, None] > hid[None, :]).float())
        self.l0, self.lc = nn.Linear(D, H), nn.Linear(C, H)
        self.l1, self.l2 = nn.Linear(H, H), nn.Linear(H, H)
        self.lo = nn.Linear(H, 2 * D)

    def forward(self, u, c):
        h = torch.tanh(nn.functional.linear(u, self.l0.weight * self.m0, self.l0.bias) + torch.tanh(self.lc(c)))
        h = torch.tanh(nn.functional.linear(h, self.l1.weight * self.mh, self.l1.bias))
        h = torch.tanh(nn.functional.linear(h, self.l2.weight * self.mh, self.l2.bias))
        o = nn.functional.linear(h, self.lo.weight * self.mo, self.lo.bias).view(-1, D, 2)
        return nn.functional.softplus(o[..., 0]) + 1e-3, o[..., 1]


class Maf(nn.Module):
    def __init__(self, gen):
        super().__init__()
        self.blocks = nn.ModuleList(Made(gen) for _ in range(T))
        self.perms = [torch.randperm(D, generator=gen) for _ in range(T)]

    def log_prob(self, u, c):
        ld = torch.zeros(u.shape[0])
        for b, p in zip(self.blocks, self.perms):
            s, t = b(u, c)
            u = (s * u + t)[:, p]
            ld = ld + torch.log(s).sum(1)
        return -0.5 * (u * u).sum(1) - 0.5 * D * math.log(2 * math.pi) + ld

    @torch.no_grad()
    def sample(self, z, c):
        u = z
        for b, p in zip(reversed(self.blocks), reversed(self.perms)):
            inv = torch.argsort(p)
            y = u[:, inv]
            x = torch.zeros_like(y)
            for _ in range(D):
                s, t = b(x, c)
                x = (y - t) / s
            u = x
        return u


def w1_over_sd(smp, which, obs):
    g = 4000
    h = 2.0 / g
    t = -1.0 + (np.arange(g) + 0.5) * h
    if which == 0:
        x = 0.85 if obs == 0 else 0.0
        pdf = np.exp(-0.5 * ((x - t * t) / 0.03) ** 2)
    else:
        x = 0.0 if obs == 0 else 1.02
        pdf = np.exp(-0.5 * ((x - t) / 0.05) ** 2)
    pdf /= pdf.sum()
    mu = (pdf * t).sum()
    sd = math.sqrt((pdf * (t - mu) ** 2).sum())
    b = np.clip(np.floor((smp + 1.0) / h).astype(int), 0, g - 1)
    cs = np.cumsum(np.bincount(b, minlength=g) / len(smp))
    return np.abs(cs - np.cumsum(pdf)).sum() * h / sd


def main():
    d = sys.argv[1]
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    th = torch.from_numpy(np.load(d + "/theta.npy").astype(np.float32))
    x = torch.from_numpy(np.load(d + "/x.npy").astype(np.float32))
    n = th.shape[0]
    idx = torch.randperm(n, generator=gen)
    nv = n // 10
    tr, va = idx[nv:], idx[:nv]
    tm, ts = th[tr].mean(0), th[tr].std(0).clamp_min(1e-14)
    xm, xs = x[tr].mean(0), x[tr].std(0).clamp_min(1e-7)
    u, c = (th - tm) / ts, (x - xm) / xs
    flow = Maf(gen)
    opt = torch.optim.Adam(flow.parameters(), lr=5e-4)
    best, best_state, bad, ep = -1e30, None, 0, 0
    while bad < 20:
        ep += 1
        perm = tr[torch.randperm(len(tr), generator=gen)]
        for k in range(0, len(perm) - 127, 128):
            b = perm[k:k + 128]
            loss = -(flow.log_prob(u[b], c[b]) - torch.log(ts).sum()).mean()
            opt.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(flow.parameters(), 5.0)
            opt.step()
        with torch.no_grad():
            v = flow.log_prob(u[va], c[va]).mean().item()
        if v > best:
            best, bad = v, 0
            best_state = {k2: t2.clone() for k2, t2 in flow.state_dict().items()}
        else:
            bad += 1
        print("epoch %d val %.4f best %.4f" % (ep, v, best), file=sys.stderr)
    flow.load_state_dict(best_state)
    for o, xo in enumerate(([0.85, 0.0], [0.0, 1.02])):
        co = ((torch.tensor(xo) - xm) / xs).expand(20000, C)
        acc, drawn = [], 0
        while sum(len(a) for a in acc) < 20000:
            s = flow.sample(torch.randn(20000, D, generator=gen), co) * ts + tm
            drawn += len(s)
            acc.append(s[((s >= -1) & (s <= 1)).all(1)])
        s = torch.cat(acc)[:20000].numpy()
        print("obs %s: epochs %d, W1/sd theta0 %.3f theta1 %.3f; mode weight theta0 > 0: %.3f; leakage %.3f"
              % ("AB"[o], ep, w1_over_sd(s[:, 0], 0, o), w1_over_sd(s[:, 1], 1, o), (s[:, 0] > 0).mean(),
                 1.0 - sum(len(a) for a in acc) / drawn))


if __name__ == "__main__":
    main()
