"""Which pseudo-labelled applicants does PLOT's clone lend to? A table by base logit and label.

    python bench/pseudo_label_anatomy.py --dataset adult --steps 300 --seed 100
    python bench/pseudo_label_anatomy.py --dataset adult --steps 300 --seed 100 \
        --policies plot,plot:weight=0.1 --null-clone

Runs PLOT in process (cold start, i.i.d. batches, outcomes at once) and, for every pseudo-labelled
applicant, records its base-model logit, its true label and whether the clone accepted it. It
prints, per base-logit bucket and label, how many were pseudo-labelled and the share accepted;
once for the authors' settings (``plot_paper``) and once for the default ``plot``. It is the
measurement behind the study in docs/RESULTS.md: why the authors' clone lends to pseudo-labelled
defaulters nearly as often as to repayers, and what the default does instead.

With ``--null-clone`` each batch that has pseudo points also trains a *null clone*: a copy of the
same base model, trained with the policy's own clone trainer for the same number of steps, from a
copy of the policy's generator state (so the policy's own trajectory is unchanged), on the
labelled rows only, with no pseudo row. Two columns more give, per bucket and label, the share of
the pseudo-labelled applicants the null clone accepts: what the clone's extra training would lend
to without the pseudo labels. A second table gives, among the applicants of those batches that
were *not* pseudo-labelled, the share whose decision the clone and the null clone flip against
the base model. The real clone minus the null clone is the effect of the pseudo labels.

With ``--spill`` a third table counts the clone's *spill*: the applicants that were not
pseudo-labelled but whose decision differs from the base model's (base rejects lent to, base
accepts turned down), by true label and by where the margin puts them (a base reject is within
it if ``f_screen(x) >= -kappa``, on the base logits without a screen). It is the measurement
behind PLOT's ``decide_with="band"`` (docs/RESULTS.md, round 8):

    python bench/pseudo_label_anatomy.py --dataset mnist --steps 1000 --seed 127 \
        --policies plot,plot:decide_with=band --spill

With ``--exposure`` a table per policy and quarter of the run counts how often the clone's
minibatches drew each pseudo row: the clone trains on ``D_t`` plus the pseudo rows by uniform
minibatches, so with ``n`` labelled rows a pseudo row is drawn about ``clone_steps x batch_size /
n`` times, and once ``n`` passes that budget most clones never train on their pseudo points. It
splits the clone's acceptance of pseudo-labelled applicants, by label, into those whose row was
drawn at least once and those never drawn (whose acceptance is the extra training's, not the
pseudo label's):

    python bench/pseudo_label_anatomy.py --dataset adult --steps 2000 --seed 219 \
        --policies plot --exposure
"""

from __future__ import annotations

import argparse
import copy
import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from service.policies import make_policy, trainer
from service.policies.base import Decisions, Policy
from service.policies.network import MLP
from service.policies.plot import PLOT
from simulator.datasets import Dataset, load_dataset
from simulator.specs import parse_policy

BUCKETS = [-np.inf, -20, -10, -5, -2, -1, 0]
_MINIBATCH_INDICES = trainer._minibatch_indices  # the trainer's own, which Exposure wraps


@dataclass
class NullClone:
    """Wraps a PLOT policy's ``_optimistic_clone`` so that every clone it trains is shadowed by a
    null clone: the same base, the same trainer and step budget, a copy of the generator state,
    the labelled rows only. ``last`` is the null clone of the latest batch (None if it had no
    pseudo point)."""

    policy: PLOT
    last: MLP | None = None
    _original: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._original = self.policy._optimistic_clone
        self.policy._optimistic_clone = self._clone  # type: ignore[method-assign]

    def _clone(self, pseudo_X: torch.Tensor) -> MLP:
        policy = self.policy
        state = copy.deepcopy(policy._rng.bit_generator.state)
        clone = self._original(pseudo_X)  # the policy's own clone, from its own generator
        null = policy._model.clone()  # the base model is unchanged by the clone's training
        generator = np.random.default_rng()
        generator.bit_generator.state = state
        steps = 8 * policy.steps if policy.clone_steps is None else policy.clone_steps
        policy._clone_trainer.fit(
            null, policy._buffer.X, policy._buffer.y, policy._buffer.rows(), steps, generator
        )
        self.last = null
        return clone


class Exposure:
    """While open, wraps a PLOT policy's ``_optimistic_clone`` and the trainer's minibatch
    draws, so that ``last`` holds, after each clone, how many times each pseudo row was drawn
    (in the order of the batch's pseudo-labelled applicants; None for a batch without a clone).
    Leaving the ``with`` block puts both back.

    Examples
    --------
    With 40 labelled rows, 100 clone steps of 32 draws reach every pseudo row; with 20,000 the
    pseudo rows (staged after the labelled ones) are drawn about 3,200 / 20,000 times each:

    >>> from simulator.datasets import load_dataset
    >>> data = load_dataset("xor", seed=0)
    >>> few = make_policy("plot", 2, seed=0, epsilon=1.0, margin=None)
    >>> few.learn(data.X[:40], data.y[:40])
    >>> with Exposure(few) as probe:
    ...     decisions = few.decide(data.X[40:72])
    >>> k = int(decisions.pseudo_labelled.sum())
    >>> k > 0 and probe.pseudo_rows.tolist() == list(range(40, 40 + k))
    True
    >>> bool((probe.last > 0).all()) and int(probe.last.sum()) <= 100 * 32
    True
    >>> many = make_policy("plot", 2, seed=0, epsilon=1.0, margin=None)
    >>> many.learn(np.tile(data.X, (5, 1)), np.tile(data.y, 5))  # the 4,000 rows five times
    >>> with Exposure(many) as probe:
    ...     decisions = many.decide(data.X[40:72])
    >>> k = int(decisions.pseudo_labelled.sum())
    >>> k > 0 and probe.pseudo_rows.tolist() == list(range(20_000, 20_000 + k))
    True
    >>> bool(0.05 < probe.last.mean() < 0.5)  # about 3,200 / 20,000
    True
    >>> many.pseudo_draws = 3  # each pseudo row pinned to 3 slots, however many rows
    >>> with Exposure(many) as probe:
    ...     decisions = many.decide(data.X[72:104])
    >>> int(decisions.pseudo_labelled.sum()) > 0 and set(probe.last.tolist()) == {3}
    True
    >>> # both wrappers are gone once the block is left
    >>> "_optimistic_clone" in vars(many), trainer._minibatch_indices is _MINIBATCH_INDICES
    (False, True)
    """

    def __init__(self, policy: PLOT) -> None:
        self.policy = policy
        self.last: np.ndarray | None = None
        self.pseudo_rows = np.empty(0, np.int64)  # the latest clone's staged pseudo rows
        self._pseudo = 0
        self._drawn: list[np.ndarray] = []

    def __enter__(self) -> Exposure:
        original_clone = self.policy._optimistic_clone

        def clone(pseudo_X: torch.Tensor) -> MLP:
            self._pseudo, self._drawn = len(pseudo_X), []
            self.pseudo_rows = np.full(len(pseudo_X), -1)  # a fit that draws nothing: no row
            try:
                model = original_clone(pseudo_X)
            finally:
                self._pseudo = 0
            drawn = np.concatenate(self._drawn) if self._drawn else np.empty(0, np.int64)
            self.last = (drawn[:, None] == self.pseudo_rows[None, :]).sum(0)
            return model

        def draws(rows: np.ndarray, *args: Any, **pins: Any) -> Any:
            for idx in _MINIBATCH_INDICES(rows, *args, **pins):
                if self._pseudo:  # a clone's fit: the staged pseudo rows are pinned, or last
                    pinned = pins.get("pinned")
                    staged = np.asarray(rows)[-self._pseudo :] if pinned is None else pinned
                    self.pseudo_rows = np.asarray(staged)
                    self._drawn.append(idx.numpy().ravel())
                yield idx

        self.policy._optimistic_clone = clone  # type: ignore[method-assign]
        trainer._minibatch_indices = draws
        return self

    def __exit__(self, *exc: object) -> None:
        del self.policy._optimistic_clone  # the instance attribute: the method shows again
        trainer._minibatch_indices = _MINIBATCH_INDICES


def exposure(spec: str, dataset_name: str, steps: int, seed: int) -> list[str]:
    """The ``--exposure`` table's rows for one PLOT spec: per quarter of the run."""
    dataset = load_dataset(dataset_name)
    policy = _policy(spec, dataset, seed)
    if not isinstance(policy, PLOT):
        raise SystemExit(f"--exposure needs a PLOT policy, got {spec!r}")
    quarters: list[dict[str, list[Any]]] = [
        {"n": [], "draws": [], "label": [], "accept": []} for _ in range(4)
    ]
    with Exposure(policy) as probe:
        for t, _, y, decisions in _play(policy, dataset, steps, seed, spec, probe):
            quarter = quarters[4 * t // steps]
            quarter["n"].append(policy._buffer.n)
            if probe.last is not None:
                pseudo = decisions.pseudo_labelled
                quarter["draws"].append(probe.last)
                quarter["label"].append(y[pseudo])
                quarter["accept"].append(decisions.accept[pseudo])
    lines = []
    for k, quarter in enumerate(quarters):
        draws, y, a = (_joined(quarter[key]) for key in ("draws", "label", "accept"))
        drawn = draws > 0
        cells = [
            f"{_share(a, mask & (y == 1))} / {_share(a, mask & (y == 0))}"
            for mask in (drawn, ~drawn)
        ]
        lines.append(
            f"| {spec} | {k + 1} | {np.mean(quarter['n']):.0f} | {len(draws)} "
            f"| {_share(draws, draws >= 0)} | {_share(drawn, draws >= 0)} "
            f"| {cells[0]} | {cells[1]} |"
        )
    return lines


def _policy(spec: str, dataset: Dataset, seed: int) -> Policy:
    """The policy of ``spec`` (``algorithm[:name=value...]``) for ``dataset``, seeded."""
    algorithm, params = parse_policy(spec, {})
    return make_policy(algorithm, dataset.n_features, **{"seed": seed, **params})


def _play(
    policy: Policy, dataset: Dataset, steps: int, seed: int, desc: str, probe: Any = None
) -> Iterator[tuple[int, np.ndarray, np.ndarray, Decisions]]:
    """``steps`` i.i.d. batches of 32 from ``seed``: yields each batch's index, features,
    labels and decisions, then teaches the policy the accepted labels. A probe's ``last`` (a
    clone's record) is cleared before each decide, so a batch without a clone leaves None.

    >>> from types import SimpleNamespace
    >>> data = load_dataset("xor", seed=0)
    >>> policy, probe = _policy("greedy", data, 0), SimpleNamespace(last="the last clone's")
    >>> batches = _play(policy, data, 2, 0, "doctest", probe)
    >>> t, X, y, decisions = next(batches)
    >>> probe.last is None, t, X.shape, bool(decisions.accept.all())  # the accept-all start
    (True, 0, (32, 2), True)
    >>> _ = list(batches)
    >>> policy._buffer.n >= 32  # the first batch's labels, taught after it was yielded
    True
    """
    rng = np.random.default_rng(seed)
    for t in tqdm(range(steps), desc=desc, leave=False):
        rows = rng.integers(0, len(dataset.y), size=32)
        X, y = dataset.X[rows], dataset.y[rows]
        if probe is not None:
            probe.last = None
        decisions = policy.decide(X)
        yield t, X, y, decisions
        policy.learn(X[decisions.accept], y[decisions.accept])


def _joined(parts: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.empty(0)


def _share(values: np.ndarray, mask: np.ndarray) -> str:
    return f"{values[mask].mean():.2f}" if mask.any() else "-"


@dataclass
class Spill:
    """Counts of the clone's decisions that differ from the base model's off the pseudo set:
    ``counts[(flip, label, within the margin)]``."""

    counts: dict[tuple[str, int, bool], int] = field(default_factory=dict)

    def add(self, policy: PLOT, X: np.ndarray, decisions: Any, labels: np.ndarray) -> None:
        features = torch.as_tensor(X, dtype=torch.float32)
        screen = policy._model if policy._screen is None else policy._screen
        margin = np.inf if policy.margin is None else policy.margin
        within = screen.logits(features).numpy() >= -margin
        base_accept = decisions.p_base >= 0.5
        others = ~decisions.pseudo_labelled
        for flip, mask in (
            ("base reject lent to", others & ~base_accept & decisions.accept),
            ("base accept turned down", others & base_accept & ~decisions.accept),
        ):
            for label, inside in itertools.product((1, 0), (True, False)):
                key = (flip, label, inside)
                hits = int((mask & (labels == label) & (within == inside)).sum())
                self.counts[key] = self.counts.get(key, 0) + hits

    def rows(self, spec: str) -> list[str]:
        lines = []
        for flip in ("base reject lent to", "base accept turned down"):
            for label, name in ((1, "repayers"), (0, "defaulters")):
                inside, beyond = self.counts[(flip, label, True)], self.counts[(flip, label, False)]
                lines.append(f"| {spec} | {flip} | {name} | {inside} | {beyond} |")
        return lines


def anatomy(
    spec: str, dataset_name: str, steps: int, seed: int, null_clone: bool = False
) -> tuple[list[str], list[str], list[str]]:
    """The table's rows for one policy spec (``algorithm[:name=value...]``), with
    ``null_clone`` the row of the flip table and, for a PLOT policy, the rows of the spill table
    (empty lists where there are none)."""
    dataset = load_dataset(dataset_name)
    policy = _policy(spec, dataset, seed)
    probe = None
    if null_clone:
        if not isinstance(policy, PLOT):
            raise SystemExit(f"--null-clone needs a PLOT policy, got {spec!r}")
        probe = NullClone(policy)
    spill = Spill() if isinstance(policy, PLOT) else None
    logits, labels, accepted, null_accepted = [], [], [], []
    flips_clone, flips_null = [], []
    for _, X, batch_y, decisions in _play(policy, dataset, steps, seed, spec, probe):
        pseudo = decisions.pseudo_labelled
        if pseudo.any():
            base = np.log(decisions.p_base[pseudo]) - np.log1p(-decisions.p_base[pseudo])
            logits.append(base)
            labels.append(batch_y[pseudo])
            accepted.append(decisions.accept[pseudo])
            if probe is not None and probe.last is not None:
                features = torch.as_tensor(X, dtype=torch.float32)
                null_accept = probe.last.logits(features).numpy() >= 0
                base_accept = policy._model.logits(features).numpy() >= 0  # the base, unchanged
                null_accepted.append(null_accept[pseudo])
                flips_clone.append((decisions.accept != base_accept)[~pseudo])
                flips_null.append((null_accept != base_accept)[~pseudo])
        if spill is not None and policy.model_version > 0:
            spill.add(policy, X, decisions, batch_y)  # type: ignore[arg-type]
    f, y, a, n = (_joined(v) for v in (logits, labels, accepted, null_accepted))
    lines = []
    for low, high in itertools.pairwise(BUCKETS):
        cells = []
        for label in (1, 0):
            inside = (f >= low) & (f < high) & (y == label)
            cell = f"{int(inside.sum())} | {_share(a, inside)}"
            if null_clone:
                cell += f" | {_share(n, inside)}"
            cells.append(cell)
        lines.append(f"| {spec} | [{low:g}, {high:g}) | {' | '.join(cells)} |")
    spilled = [] if spill is None else spill.rows(spec)
    if null_clone:
        cells = [
            f"{int((y == label).sum())} | {_share(a, y == label)} | {_share(n, y == label)}"
            for label in (1, 0)
        ]
        lines.append(f"| {spec} | all | {' | '.join(cells)} |")
        fc, fn = (_joined(v) for v in (flips_clone, flips_null))
        every = np.ones(len(fc), bool)
        flips = [f"| {spec} | {len(fc)} | {_share(fc, every)} | {_share(fn, every)} |"]
        return lines, flips, spilled
    rates = [a[y == label].mean() if (y == label).any() else float("nan") for label in (1, 0)]
    lines.append(
        f"| {spec} | all | {int((y == 1).sum())} | {rates[0]:.2f} | "
        f"{int((y == 0).sum())} | {rates[1]:.2f} |"
    )
    return lines, [], spilled


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default="adult")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--policies", default="plot_paper,plot")
    parser.add_argument(
        "--null-clone",
        action="store_true",
        help="also the share a null clone (same base and budget, no pseudo rows) accepts",
    )
    parser.add_argument(
        "--spill",
        action="store_true",
        help="also the clone's decisions off the pseudo set that differ from the base model's",
    )
    parser.add_argument(
        "--exposure",
        action="store_true",
        help="only how often the clone's minibatches drew each pseudo row, by quarter of the run",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.exposure:
        print(f"{args.dataset}, T = {args.steps}, seed {args.seed}: the clone's pseudo rows")
        print(
            "| policy | quarter | labelled rows (mean) | pseudo points | draws per point "
            "| drawn at least once | accepted y=1 / y=0, drawn | accepted y=1 / y=0, never drawn |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for spec in args.policies.split(","):
            print("\n".join(exposure(spec, args.dataset, args.steps, args.seed)), flush=True)
        return
    print(f"{args.dataset}, T = {args.steps}, seed {args.seed}: pseudo-labelled applicants")
    if args.null_clone:
        print(
            "| policy | base logit | repayers | accepted | null accepted "
            "| defaulters | accepted | null accepted |"
        )
        print("|---|---|---|---|---|---|---|---|")
    else:
        print("| policy | base logit | repayers | accepted | defaulters | accepted |")
        print("|---|---|---|---|---|---|")
    flip_rows, spill_rows = [], []
    for spec in args.policies.split(","):
        lines, flips, spilled = anatomy(spec, args.dataset, args.steps, args.seed, args.null_clone)
        print("\n".join(lines), flush=True)
        flip_rows += flips
        spill_rows += spilled
    if args.null_clone:
        print()
        print("Applicants not pseudo-labelled, in batches with pseudo points: decision flipped")
        print("against the base model")
        print("| policy | applicants | by the clone | by the null clone |")
        print("|---|---|---|---|")
        print("\n".join(flip_rows))
    if args.spill:
        print()
        print("Applicants not pseudo-labelled whose decision differs from the base model's (the")
        print("clone's spill), by where the margin puts them (batches after the first)")
        print("| policy | flip | label | within the margin | beyond it |")
        print("|---|---|---|---|---|")
        print("\n".join(spill_rows))


if __name__ == "__main__":
    main()
