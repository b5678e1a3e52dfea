"""Scratch (round 4): does a plain-SGD clone tell pseudo-labelled repayers from defaulters?
Shadows the default `plot` trajectory (its own Adam clone decides); at each batch with pseudo
points trains, from the same base and a copy of the generator state, SGD clones (lr x W) on
labelled + pseudo rows, and SGD null clones (labelled rows only), 100 steps, L2 1e-4, minibatch
32 uniform over the rows. Reports acceptance of pseudo points by label, mean logit change at
them, and flips of the non-pseudo applicants against the base."""

import copy
import sys

import numpy as np
import torch

from service.policies import make_policy
from service.policies.trainer import _minibatch_indices
from simulator.datasets import load_dataset

torch.set_num_threads(1)
ds_name, T, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
LRS = [0.01, 0.1, 1.0, 10.0]
WS = [1.0, 10.0]


@torch.no_grad()
def sgd_fit(net, X, y, rows, steps, rng, lr, wd, weight=None):
    m = 32
    for idx in _minibatch_indices(rows, steps, m, rng):
        xb, yb = X[idx], y[idx]
        pre = xb @ net.W1 + net.b1
        h = pre.clamp_min(0)
        f = h @ net.w2 + net.b2
        delta = (torch.sigmoid(f) - yb) / m
        if weight is not None:
            delta = delta * weight[idx]
        g_w2 = h.t() @ delta
        g_b2 = delta.sum(0, keepdim=True)
        dh = delta[:, None] * net.w2 * (pre > 0)
        g_W1 = xb.t() @ dh
        g_b1 = dh.sum(0)
        grad = torch.cat([g_W1.flatten(), g_b1, g_w2, g_b2]) + wd * net.theta
        net.theta.sub_(lr * grad)


ds = load_dataset(ds_name)
policy = make_policy("plot", ds.n_features, seed=seed)
orig = policy._optimistic_clone
shadow = {}


def patched(pseudo_X):
    state = copy.deepcopy(policy._rng.bit_generator.state)
    clone = orig(pseudo_X)
    buf = policy._buffer
    n, k = buf.n, len(pseudo_X)
    # stage pseudo rows past the labelled ones (scratch: write directly)
    buf._reserve(n + k)
    Xs, ys = buf.X.clone(), buf.y.clone()
    Xs[n : n + k] = pseudo_X
    ys[n : n + k] = 1.0
    shadow.clear()
    shadow["n"] = n
    for lr in LRS:
        g = np.random.default_rng()
        g.bit_generator.state = state
        net = policy._model.clone()
        sgd_fit(net, Xs, ys, np.arange(n), 100, g, lr, 1e-4)
        shadow[("null", lr)] = net
        for W in WS:
            g = np.random.default_rng()
            g.bit_generator.state = state
            net = policy._model.clone()
            w = torch.ones(len(Xs))
            w[n : n + k] = W
            sgd_fit(net, Xs, ys, np.arange(n + k), 100, g, lr, 1e-4, weight=w)
            shadow[("sgd", lr, W)] = net
    return clone


policy._optimistic_clone = patched
rng = np.random.default_rng(seed)
acc = {}  # key -> list of arrays over pseudo points
dlog = {}
flips = {}
labels, ns = [], []
for _t in range(T):
    rows = rng.integers(0, len(ds.y), size=32)
    X, y = ds.X[rows], ds.y[rows]
    shadow.clear()
    d = policy.decide(X)
    ps = d.pseudo_labelled
    if ps.any() and shadow:
        Xt = torch.as_tensor(X, dtype=torch.float32)
        fb = policy._model.logits(Xt).numpy()
        labels.append(y[ps])
        ns.append(shadow["n"])
        acc.setdefault("adam (real clone)", []).append(d.accept[ps])
        flips.setdefault("adam (real clone)", []).append((d.accept != (fb >= 0))[~ps])
        dlog.setdefault("adam (real clone)", []).append(policy.decision_logits(X)[ps] - fb[ps])
        for key, net in shadow.items():
            if key == "n":
                continue
            f = net.logits(Xt).numpy()
            name = " ".join(str(v) for v in key)
            acc.setdefault(name, []).append((f >= 0)[ps])
            flips.setdefault(name, []).append(((f >= 0) != (fb >= 0))[~ps])
            dlog.setdefault(name, []).append(f[ps] - fb[ps])
    policy.learn(X[d.accept], y[d.accept])
Y = np.concatenate(labels)
print(
    f"{ds_name} T={T} seed {seed}: pseudo y=1 {int((Y == 1).sum())}, y=0 {int((Y == 0).sum())}; "
    f"labelled rows at pseudo batches: median {int(np.median(ns))}"
)
print(
    "| clone (lr, W) | acc y=1 | acc y=0 | ratio | mean dlogit y=1 | y=0 "
    "| non-pseudo flipped | nan |"
)
for name in acc:
    a = np.concatenate(acc[name])
    dl = np.concatenate(dlog[name])
    fl = np.concatenate(flips[name])
    a1, a0 = a[Y == 1].mean(), a[Y == 0].mean()
    r = a1 / a0 if a0 > 0 else float("inf")
    print(
        f"| {name} | {a1:.2f} | {a0:.2f} | {r:.2f} | {np.nanmean(dl[Y == 1]):+.2f} | "
        f"{np.nanmean(dl[Y == 0]):+.2f} | {fl.mean():.3f} | {int(np.isnan(dl).sum())} |",
        flush=True,
    )
