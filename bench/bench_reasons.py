"""The cost of a decide's reasons (service/reasons.py) beside the policy step.

    python bench/bench_reasons.py

For a PLOT policy (the default configuration) trained on 5,000 labelled rows, the time of
``explain`` for the rejections of a batch of 32 (all 32 here: the worst case), with the inputs as
a vector policy sees them (one per column) and as a schema policy groups them (a categorical
field's one-hot columns together), beside ``PLOT.decide`` on the same batch. Median of 30.
"served": the moved rows' logits from the policy's ``occluded_base_logits`` (a shift of the first
layer, as the service computes them); "forward pass": one forward pass of every moved row (the
generic way, which the service used before).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np
import torch

from service.encoding import FeatureGroup
from service.policies import make_policy
from service.reasons import explain, reference_applicant


def median_ms(run: Callable[[], object], repeats: int = 30) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append(time.perf_counter() - started)
    return 1000 * statistics.median(times)


def measure(
    width: int, group_width: int, rng: np.random.Generator
) -> tuple[int, float, float, float]:
    """(inputs, served reasons ms, forward-pass reasons ms, step ms) for a policy of ``width``
    columns in groups of that size."""
    policy = make_policy("plot", width)
    X = rng.standard_normal((5000, width)).astype(np.float32)
    policy.learn(X, (X[:, 0] > 0).astype(np.float32))
    batch = rng.standard_normal((32, width)).astype(np.float32)
    policy.decide(batch)
    groups = [
        FeatureGroup(f"g{i}", list(range(i, min(i + group_width, width))), group_width > 1)
        for i in range(0, width, group_width)
    ]
    reference = reference_applicant(policy.labelled_mean(), groups, group_width > 1)
    explained = partial(explain, policy.base_logits, batch, groups, reference)
    served = median_ms(partial(explained, occluded=policy.occluded_base_logits))
    forward = median_ms(explained)
    step = median_ms(partial(policy.decide, batch), repeats=10)
    return len(groups), served, forward, step


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    print("| inputs | columns | reasons for 32 rejects, served | by forward pass | policy step |")
    print("|---|---|---|---|---|")
    for label, width, group_width in [
        ("vector, Adult's width", 108, 1),
        ("schema, one-hot groups of 8", 108, 8),
        ("vector, MNIST's width", 784, 1),
    ]:
        inputs, served, forward, step = measure(width, group_width, rng)
        print(
            f"| {label} ({inputs} inputs) | {width} | {served:.2f} ms | {forward:.2f} ms"
            f" | {step:.1f} ms |"
        )


if __name__ == "__main__":
    main()
