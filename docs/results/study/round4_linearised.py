"""Scratch (round 4): how much of a pseudo point's gradient feature g_p = d f(x_p)/d theta do the
labelled rows constrain? On the default `plot` trajectory, at each batch with pseudo points:
cosine of g_p with the labelled rows' g_i (max, mean of top 10), and the share of |g_p|^2 inside
the directions the labelled loss's Gauss-Newton curvature H = (1/n) sum s_i g_i g_i^T
(s_i = sigmoid'(f_i)) holds more stiffly than the L2 1e-4 does (eigenvalues > 1e-4)."""

import sys

import numpy as np
import torch

from service.policies import make_policy
from simulator.datasets import load_dataset

torch.set_num_threads(1)
ds_name, T, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
ds = load_dataset(ds_name)
policy = make_policy("plot", ds.n_features, seed=seed)


def gfeat(net, X):
    pre = X @ net.W1 + net.b1
    mask = (pre > 0).float()
    h = pre.clamp_min(0)
    a = mask * net.w2  # (m, h)
    gW1 = (X[:, :, None] * a[:, None, :]).reshape(len(X), -1)
    return torch.cat([gW1, a, h, torch.ones(len(X), 1)], 1).double()


rng = np.random.default_rng(seed)
rec = {1: [], 0: []}
for _t in range(T):
    rows = rng.integers(0, len(ds.y), size=32)
    X, y = ds.X[rows], ds.y[rows]
    d = policy.decide(X)
    ps = d.pseudo_labelled
    if ps.any():
        net, buf = policy._model, policy._buffer
        XL = buf.X[: buf.n]
        G = gfeat(net, XL)
        s = torch.sigmoid(net.logits(XL).double())
        s = s * (1 - s)
        A = G * (s / buf.n).sqrt()[:, None]
        e, U = torch.linalg.eigh(A @ A.T)
        keep = e > 1e-4
        gp = gfeat(net, torch.as_tensor(X[ps], dtype=torch.float32))
        kp = A @ gp.T  # (n, k)
        proj = ((U[:, keep].T @ kp) ** 2 / e[keep][:, None]).sum(0)
        share = (proj / (gp**2).sum(1)).numpy()
        # linearised optimum of L^C around the base: df = (W/N)(1 - sigmoid(f0 + df)) q,
        # q = g_p^T (H + lam I)^-1 g_p with H over the N = n + k rows (Woodbury via A A^T)
        lam, N = 1e-4, buf.n + int(ps.sum())
        An = A * (buf.n / N) ** 0.5
        M = An @ An.T + lam * torch.eye(buf.n, dtype=torch.float64)
        kn = An @ gp.T
        q = ((gp**2).sum(1) - (kn * torch.linalg.solve(M, kn)).sum(0)) / lam
        f0 = net.logits(torch.as_tensor(X[ps], dtype=torch.float32)).double()
        lo, hi = torch.zeros_like(f0), torch.full_like(f0, 1e6)
        for _ in range(100):  # bisection on df - (W/N)(1 - sigmoid(f0 + df)) q = 0
            mid = (lo + hi) / 2
            over = mid - (1 / N) * (1 - torch.sigmoid(f0 + mid)) * q > 0
            hi, lo = torch.where(over, mid, hi), torch.where(over, lo, mid)
        lin_accept = (f0 + lo >= 0).numpy()
        lin_df = lo.numpy()
        cos = (G @ gp.T) / (G.norm(dim=1)[:, None] * gp.norm(dim=1)[None, :])
        top = cos.topk(10, dim=0).values.numpy()
        for j, lab in enumerate(y[ps]):
            rec[int(lab)].append(
                (
                    share[j],
                    top[0, j],
                    top[:, j].mean(),
                    int(keep.sum()),
                    buf.n,
                    lin_accept[j],
                    lin_df[j],
                    f0[j].item(),
                    (q[j] / N).item(),
                )
            )
    policy.learn(X[d.accept], y[d.accept])
print(f"{ds_name} T={T} seed {seed}")
HEADER = [
    "label",
    "n",
    "constrained share of |g_p|^2 (median)",
    "max cos (median)",
    "top-10 cos (median)",
    "stiff directions / labelled rows (median)",
    "linearised optimum accepts",
    "its dlogit (median)",
    "base logit (median)",
    "q/N (median)",
]
print("| " + " | ".join(HEADER) + " |")
for lab in (1, 0):
    r = np.array(rec[lab])
    med = np.median(r, axis=0)
    cells = [f"y={lab}", str(len(r)), *(f"{v:.2f}" for v in med[:3])]
    cells += [f"{int(med[3])} / {int(med[4])}", f"{r[:, 5].mean():.2f}"]
    cells += [f"{med[6]:.2f}", f"{med[7]:.2f}", f"{med[8]:.1f}"]
    print("| " + " | ".join(cells) + " |")
