"""Round 19's probe by quarter of the run: where ``pseudo_draws=1`` gains or loses against the
default, from the experiment runner's reward curves.

    python docs/results/study/round19_quarters.py docs/results/study/round19_curves.jsonl

The records are those of ``python -m simulator experiment --datasets bank,mnist,adult --policies
plot,plot:pseudo_draws=1 --seeds 3 --first-seed 220 --steps 2000 --out DIR`` (the probe's books
and seeds; their final rewards are the screen's). Each cell: the reward the variant earned in
that quarter minus the default's, same seed, mean ± standard error over the seeds.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict

import numpy as np

VARIANT, DEFAULT = "plot:pseudo_draws=1", "plot"


def main(path: str) -> None:
    curves: dict[tuple[str, str], dict[int, np.ndarray]] = defaultdict(dict)
    with open(path) as lines:
        for line in lines:
            record = json.loads(line)
            curve = np.asarray(record["reward_curve"], dtype=np.float64)  # cumulative
            curves[record["dataset"], record["policy"]][record["seed"]] = curve
    print("| book | quarter 1 | quarter 2 | quarter 3 | quarter 4 | whole run |")
    print("|---|---|---|---|---|---|")
    for book in sorted({book for book, _ in curves}):
        variant, default = curves[book, VARIANT], curves[book, DEFAULT]
        rows = []
        for seed in sorted(variant):
            gap = variant[seed] - default[seed]
            ends = gap[[len(gap) * q // 4 - 1 for q in (1, 2, 3, 4)]]
            rows.append([*np.diff(ends, prepend=0.0), ends[-1]])
        table = np.array(rows)
        mean, error = table.mean(0), table.std(0, ddof=1) / np.sqrt(len(table))
        cells = " | ".join(f"{m:+.1f} ± {e:.1f}" for m, e in zip(mean, error, strict=True))
        print(f"| {book} | {cells} |")


if __name__ == "__main__":
    main(sys.argv[1])
