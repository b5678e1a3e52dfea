"""The benchmark protocol's loop (shared/docs/PROTOCOL.md), written once for every client.

For t = 1..T: draw a batch of B applicants, let the policy decide, collect reward
``a (2y - 1)``, and hand the labels of accepted applicants back (now or later). Regret is
counted decision by decision against the full-data baseline.

Two starts: ``cold`` (the paper's: the policy starts with no data, so its first batch is
accepted whole) and ``incumbent`` (a lender's: before batch 1 the policy is given the outcomes of
the loans an incumbent scorecard granted among N history applicants, :mod:`simulator.incumbent`).
In both, the incumbent scores every batch applicant, so every record says how often the policy
lent to applicants the incumbent would have rejected, and what the incumbent itself would have
earned on the same batches.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from simulator.baseline import Baseline
from simulator.clients import PolicyClient
from simulator.datasets import Dataset
from simulator.delays import DelayQueue
from simulator.incumbent import History, Segment, build_history

HISTORY_CHUNK = 5000  # loans per history import: the same grouping in process and over HTTP
STARTS = ("cold", "incumbent")


@dataclass(frozen=True)
class Episode:
    """One run of the protocol: the knobs that are not the policy's."""

    steps: int = 2000
    batch: int = 32
    seed: int = 0
    delay: str = "0"
    order: str = "iid"
    start: str = "cold"
    history: int = 2000
    incumbent_accept: float = 0.3
    incumbent_segment: bool = False


def batches(
    dataset: Dataset, episode: Episode, rng: np.random.Generator, first_row: int = 0
) -> Iterator[np.ndarray]:
    """Row indices of each batch: i.i.d. with replacement, or each row once in file order
    (from ``first_row`` on: with an incumbent start the file's first rows are its history)."""
    n = len(dataset.y)
    if episode.order == "iid":
        for _ in range(episode.steps):
            yield rng.integers(0, n, size=episode.batch)
    elif episode.order == "file":
        end = min(n, first_row + episode.steps * episode.batch)
        for start in range(first_row, end, episode.batch):
            yield np.arange(start, min(start + episode.batch, n))
    else:
        raise ValueError(f"order must be 'iid' or 'file', got {episode.order!r}")


def episode_history(dataset: Dataset, episode: Episode) -> History:
    """The incumbent and the loan book it left, for this episode's seed and settings (built for
    a cold start too: every record reports against the incumbent)."""
    return build_history(
        dataset,
        episode.seed,
        episode.history,
        episode.incumbent_accept,
        episode.order,
        episode.incumbent_segment,
    )


def run_episode(
    client: PolicyClient,
    dataset: Dataset,
    baseline: Baseline,
    episode: Episode,
    on_batch: Callable[[int], object] | None = None,
    schedule: Iterable[np.ndarray] | None = None,
    history: History | None = None,
) -> dict[str, Any]:
    """Play one episode and return its record (the fields of results.jsonl).

    ``schedule`` replaces the protocol's batch draws with given row indices (a scenario such as a
    context shift); ``on_batch(t)`` is called after each batch (progress bars, snapshots). With
    ``episode.start == "incumbent"`` the client first imports the incumbent's loan book
    (``client.import_history``, in chunks of ``HISTORY_CHUNK`` loans). ``history``: the
    episode's :func:`episode_history`, if the caller built it already (None: built here).
    """
    if episode.start not in STARTS:
        raise ValueError(f"start must be one of {STARTS}, got {episode.start!r}")
    started = time.perf_counter()
    history = episode_history(dataset, episode) if history is None else history
    incumbent = history.incumbent
    first_row = 0
    if episode.start == "incumbent":
        if episode.order == "file":
            first_row = len(history.rows)
            if first_row >= len(dataset.y):
                raise ValueError(
                    f"--history {episode.history} leaves no row of the file to replay "
                    f"({len(dataset.y)} rows)"
                )
        for begin in range(0, len(history.accepted), HISTORY_CHUNK):
            rows = history.accepted[begin : begin + HISTORY_CHUNK]
            client.import_history(dataset.X[rows], dataset.y[rows])
    sampler = np.random.default_rng(episode.seed)
    delays = DelayQueue(episode.delay, np.random.default_rng((episode.seed, 1)))
    y_reward = 2.0 * dataset.y - 1.0  # +1 repaid, -1 default
    mu_reward = None if dataset.mu is None else 2.0 * dataset.mu - 1.0

    regret_curve, reward_curve, pseudo_curve = [], [], []
    regret = reward = pseudo_regret = 0.0
    n_decided = n_accepted = n_exploratory = 0
    # pseudo-labelled points by true label: [negatives, positives], and how many were accepted
    pseudo_seen, pseudo_accepted = np.zeros(2, int), np.zeros(2, int)
    # batch applicants by the incumbent's decision: [it rejects, it accepts], and the policy's
    # accepts among them; the incumbent's own reward on the same applicants
    incumbent_seen, incumbent_agreed = np.zeros(2, int), np.zeros(2, int)
    incumbent_reward = 0.0
    # a segment incumbent: batch applicants outside its segment by true label, [y=0, y=1],
    # the policy's and the full-data baseline's accepts among them, and the policy's reward there
    outside_seen, outside_accepted = np.zeros(2, int), np.zeros(2, int)
    outside_baseline = np.zeros(2, int)
    outside_reward = 0.0

    if schedule is None:
        schedule = batches(dataset, episode, sampler, first_row)
    for t, rows in enumerate(schedule):
        due = delays.pop_due(t)
        if due:
            due_ids, due_at = zip(*due, strict=True)
            due_rows = np.array(due_at)
            client.feedback(list(due_ids), dataset.X[due_rows], dataset.y[due_rows])

        X = dataset.X[rows]
        ids, decisions = client.decide(X)
        a = decisions.accept.astype(float)
        # r_policy = a (2y - 1); r_baseline = a* (2y - 1); regret = sum r_baseline - r_policy
        r_policy = a * y_reward[rows]
        r_baseline = baseline.accept[rows] * y_reward[rows]
        regret += float((r_baseline - r_policy).sum())
        reward += float(r_policy.sum())
        if mu_reward is not None:
            # pseudo-regret: max(0, 2mu - 1) - a (2mu - 1)
            pseudo_regret += float((np.maximum(0, mu_reward[rows]) - a * mu_reward[rows]).sum())
        n_decided += len(rows)
        n_accepted += int(a.sum())
        n_exploratory += int(decisions.exploratory.sum())
        labels = dataset.y[rows]
        np.add.at(pseudo_seen, labels[decisions.pseudo_labelled], 1)
        np.add.at(pseudo_accepted, labels[decisions.pseudo_labelled & decisions.accept], 1)
        incumbent_lends = incumbent.accepts(X)
        np.add.at(incumbent_seen, incumbent_lends.astype(int), 1)
        np.add.at(incumbent_agreed, incumbent_lends[decisions.accept].astype(int), 1)
        incumbent_reward += float((incumbent_lends * y_reward[rows]).sum())
        if incumbent.segment is not None:
            outside = ~incumbent.segment.contains(X)
            np.add.at(outside_seen, labels[outside], 1)
            np.add.at(outside_accepted, labels[outside & decisions.accept], 1)
            np.add.at(outside_baseline, labels[outside & baseline.accept[rows]], 1)
            outside_reward += float(r_policy[outside].sum())

        accepted = np.flatnonzero(decisions.accept)
        delays.push(t, [(ids[i], rows[i]) for i in accepted])
        regret_curve.append(round(regret, 3))
        reward_curve.append(round(reward, 3))
        pseudo_curve.append(pseudo_accepted / np.maximum(pseudo_seen, 1))
        if on_batch is not None:
            on_batch(t)

    n_batches = len(regret_curve)
    rates = pseudo_accepted / np.maximum(pseudo_seen, 1)
    every_10th = np.array(pseudo_curve[9::10]).reshape(-1, 2)
    return {
        "dataset": dataset.name,
        "seed": episode.seed,
        "steps": n_batches,
        "batch": episode.batch,
        "delay": episode.delay,
        "order": episode.order,
        "regret": regret,
        # the authors' figures sum batch-mean regret over every 10th batch: about R(T)/(10 B)
        "regret_paper_units": regret / (10 * episode.batch),
        "pseudo_regret": None if mu_reward is None else pseudo_regret,
        "reward": reward,
        "accept_rate": n_accepted / max(n_decided, 1),
        "exploratory_accepts": n_exploratory,
        "baseline_accuracy": baseline.accuracy,
        "pseudo_labelled_pos": int(pseudo_seen[1]),
        "pseudo_labelled_neg": int(pseudo_seen[0]),
        "pseudo_accept_rate_pos": float(rates[1]) if pseudo_seen[1] else None,
        "pseudo_accept_rate_neg": float(rates[0]) if pseudo_seen[0] else None,
        "pseudo_accept_curve_pos": [round(float(r), 4) for r in every_10th[:, 1]],
        "pseudo_accept_curve_neg": [round(float(r), 4) for r in every_10th[:, 0]],
        "outcomes_undelivered": len(delays),
        "start": episode.start,
        "history": episode.history,
        "incumbent_accept": episode.incumbent_accept,
        # the loans given to the policy before batch 1 (0 with a cold start)
        "history_loans": len(history.accepted) if episode.start == "incumbent" else 0,
        "history_repaid": int(dataset.y[history.accepted].sum())
        if episode.start == "incumbent"
        else 0,
        # the policy's acceptance among batch applicants the incumbent would reject / accept
        "accept_rate_incumbent_rejects": float(incumbent_agreed[0] / incumbent_seen[0])
        if incumbent_seen[0]
        else None,
        "accept_rate_incumbent_accepts": float(incumbent_agreed[1] / incumbent_seen[1])
        if incumbent_seen[1]
        else None,
        "incumbent_reward": incumbent_reward,
        "incumbent_accept_rate": float(incumbent_seen[1] / max(n_decided, 1)),
        "incumbent_segment": episode.incumbent_segment,
        **_outside_segment(
            incumbent.segment,
            n_decided,
            outside_seen,
            outside_accepted,
            outside_baseline,
            outside_reward,
        ),
        "wall_s": time.perf_counter() - started,
        "regret_curve": regret_curve,
        "reward_curve": reward_curve,
    }


def _outside_segment(
    segment: Segment | None,
    n_decided: int,
    seen: np.ndarray,
    accepted: np.ndarray,
    baseline_accepted: np.ndarray,
    reward: float,
) -> dict[str, Any]:
    """A record's fields on the applicants outside a segment incumbent's segment (counts by
    label, ``[y=0, y=1]``): its column, their share of the applicants, the policy's acceptance
    and reward there, and the full-data baseline's acceptance there (what there was to find).
    All None without a segment."""

    def rate(part: int, whole: int) -> float | None:
        return float(part / whole) if segment is not None and whole else None

    return {
        "segment_column": None if segment is None else segment.column,
        "outside_segment_share": rate(seen.sum(), n_decided),
        "outside_segment_reward": None if segment is None else reward,
        "outside_segment_accept_rate_pos": rate(accepted[1], seen[1]),
        "outside_segment_accept_rate_neg": rate(accepted[0], seen[0]),
        "outside_segment_baseline_accept_rate_pos": rate(baseline_accepted[1], seen[1]),
        "outside_segment_baseline_accept_rate_neg": rate(baseline_accepted[0], seen[0]),
    }
