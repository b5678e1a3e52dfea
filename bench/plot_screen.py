"""Screen policy variants fast: cumulative reward and pseudo-label acceptance, no regret baseline.

    python bench/plot_screen.py --datasets adult,bank,mnist --seeds 100,101 --steps 2000 \
        --policies greedy,plot,plot:margin=None --out runs/screen.jsonl
    python bench/plot_screen.py --table runs/screen.jsonl
    python bench/plot_screen.py --trap --policies plot,plot:margin=2
    python bench/plot_screen.py --no-repayer-start --policies plot,plot:margin=2
    python bench/plot_screen.py --datasets csv:runs/heldout/germancredit.csv \
        --label creditability --positive good --seeds 100 --policies plot --out runs/g.jsonl

The PLOT study of docs/RESULTS.md chose PLOT's defaults with this on seeds 100-101, which no
reported table uses; its second round (docs/results/study/round2.md) screened on seeds 102-103
and its third (docs/results/study/round3.md) on 104-105, one process at a time
(``--workers 1``). A run here is the experiment runner's own run
(``simulator.runs.run_in_process``, step for step) without the full-data baseline, whose regret
the screen does not need, so its reward equals that of ``python -m simulator experiment
--first-seed 100`` for the same cell. For PLOT with ``l2_candidates > 1`` a record also has the
L2 ladder, the share of batches each candidate decided, the selected L2 at a few batches and
the final scores (``l2_*``). ``--trap`` instead runs the XOR trap that
``tests/simulator/test_protocol.py`` asks PLOT's default to escape (seeds 0-4, 45 batches), for
any policy spec, and ``--no-repayer-start`` the start whose first batch holds no repayer,
after which the same file asks the default to go on lending. A ``csv:PATH`` book takes
``--label``, ``--positive`` and ``--drop`` as the experiment runner does. ``NAME@ROWS``
(``adult@3000``) replays a fixed ``ROWS``-row subset of a book, a lender's small book
(:func:`small_book`).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from simulator.datasets import Dataset
from simulator.report import scenario as report_scenario

# data set, policy spec, seed, T, start, and a csv book's (label, positive, drop)
Job = tuple[str, str, int, int, str, tuple[str | None, str | None, str]]


def run(job: Job) -> dict[str, Any]:
    """One cell: the experiment runner's run (``simulator.runs.run_in_process``) with a baseline
    that accepts no one, since the screen does not read regret. One torch thread, as there."""
    from service.policies import make_policy
    from simulator.baseline import Baseline
    from simulator.clients import LocalClient
    from simulator.protocol import run_episode
    from simulator.runs import Args, Run, episode_of, load, run_record, seed_everything
    from simulator.specs import parse_policy

    torch.set_num_threads(1)
    dataset_name, spec, seed, steps, start, (label, positive, drop) = job
    book, _, rows = dataset_name.partition("@")
    algorithm, params = parse_policy(spec, {})
    args = Args(
        datasets=book,
        steps=steps,
        batch=32,
        start=start,
        label=label,
        positive=positive,
        drop=drop,
    )
    dataset = small_book(load(args, book), int(rows)) if rows else load(args, book)
    no_baseline = Baseline(np.zeros(len(dataset.y), bool), 0.0)
    # simulator.runs.run_in_process, step for step, holding on to the policy to trace PLOT's
    # selected L2 candidate (l2_candidates > 1) after each decide
    run_ = Run(dataset_name, no_baseline, spec, algorithm, params, seed)
    seed_everything(run_.seed)
    policy = make_policy(algorithm, dataset.n_features, **{"seed": seed, **params})
    selected: list[int] = []
    if getattr(policy, "l2_candidates", 1) > 1:
        decide = policy.decide

        def traced(X: Any) -> Any:
            decisions = decide(X)
            selected.append(policy._selected)  # type: ignore[attr-defined]
            return decisions

        policy.decide = traced  # type: ignore[method-assign]
    episode = episode_of(args, run_.seed)
    client = LocalClient(policy, max_exploratory=args.max_exploratory)
    record = run_record(run_, "in-process", run_episode(client, dataset, no_baseline, episode))
    keep = (
        "reward",
        "accept_rate",
        "pseudo_labelled_pos",
        "pseudo_labelled_neg",
        "pseudo_accept_rate_pos",
        "pseudo_accept_rate_neg",
        "accept_rate_incumbent_rejects",
        "wall_s",
    )
    trace = {}
    if selected:  # the candidates' L2, the share of batches each decided, the selection's path
        # the key predates the l2_ladder hyper-parameter; it holds the strengths, as before
        strengths = policy.l2_strengths()  # type: ignore[attr-defined]
        counts = np.bincount(selected, minlength=len(strengths))
        trace = {
            "l2_ladder": strengths,
            "l2_share": (counts / len(selected)).round(4).tolist(),
            "l2_path": {
                t: strengths[selected[t - 1]]
                for t in (10, 100, 250, 500, 1000, 1500, 2000)
                if t <= len(selected)
            },
            "l2_loss": policy._l2_loss.tolist(),  # type: ignore[attr-defined]
        }
    return {"dataset": dataset_name, "policy": spec, "seed": seed, "steps": steps,
            "start": start, **{k: record.get(k) for k in keep}, **trace}  # fmt: skip


def small_book(dataset: Dataset, rows: int) -> Dataset:
    """A lender's small book: ``rows`` rows of ``dataset`` drawn without replacement, the same
    ones for every seed and policy (``default_rng(rows)``). Replayed with replacement, each
    applicant then comes back about ``T B / rows`` times, as on the small books of ``make
    heldout``, which no study round may use.

    >>> from simulator.datasets import load_dataset
    >>> book = small_book(load_dataset("xor"), 50)
    >>> book.name, book.X.shape
    ('xor@50', (50, 2))
    """
    if not 0 < rows <= len(dataset.y):
        raise ValueError(f"{dataset.name} has {len(dataset.y)} rows, cannot keep {rows}")
    keep = np.sort(np.random.default_rng(rows).choice(len(dataset.y), rows, replace=False))
    return Dataset(
        name=f"{dataset.name}@{rows}",
        X=np.ascontiguousarray(dataset.X[keep]),
        y=dataset.y[keep],
        feature_names=dataset.feature_names,
        mu=None if dataset.mu is None else dataset.mu[keep],
    )


def _scenario_table(
    specs: list[str],
    seeds: list[int],
    verdict: str,
    play: Callable[[str, int, dict[str, Any]], tuple[str, bool]],
) -> str:
    """Markdown: one row per spec, a cell per seed and the verdict (``yes`` if every seed
    passed); ``play(algorithm, seed, params)`` runs one seed and returns its cell and whether
    it passed. The policies that train a network get the scenarios' short fits (50 steps),
    unless the spec sets its own."""
    from service.policies import hyper_parameter_names
    from simulator.specs import parse_policy

    torch.set_num_threads(1)
    lines = [
        "| policy | " + " | ".join(f"seed {seed}" for seed in seeds) + f" | {verdict} |",
        "|---" * (len(seeds) + 2) + "|",
    ]
    for spec in specs:
        algorithm, params = parse_policy(spec, {})
        budget = {"steps": 50} if "steps" in hyper_parameter_names(algorithm) else {}
        cells, passed = [], True
        for seed in seeds:
            cell, ok = play(algorithm, seed, {**budget, **params})
            cells.append(cell)
            passed &= ok
        lines.append(f"| {spec} | " + " | ".join(cells) + f" | {'yes' if passed else 'no'} |")
    return "\n".join(lines)


def trap(specs: list[str], seeds: list[int]) -> str:
    """The XOR trap of ``tests/simulator/test_protocol.py`` for each spec and seed: per seed the
    share of late-cluster repayers lent to over the last third and the pseudo-labelled repayers;
    it escapes if every seed has a share above 0.8 and, for a PLOT policy, at least one
    pseudo-labelled repayer (the optimism got it out; another policy pseudo-labels none).

    >>> table = trap(["greedy", "egreedy", "vw_squarecb", "plot"], [3])  # SquareCB: 0.44
    >>> [row.rsplit("|", 2)[1].strip() for row in table.splitlines()[2:]]
    ['no', 'yes', 'no', 'yes']
    """
    from service.policies.plot import PLOT
    from simulator.xor_figure import run_trap

    def play(algorithm: str, seed: int, params: dict[str, Any]) -> tuple[str, bool]:
        record, policy, _, rate = run_trap(algorithm, seed, batches=45, **params)
        positives = record["pseudo_labelled_pos"] or 0
        escapes = rate > 0.8 and (positives > 0 or not isinstance(policy, PLOT))
        return f"{rate:.2f} / {positives}", escapes

    return _scenario_table(specs, seeds, "escapes on all", play)


def no_repayer_start(specs: list[str], seeds: list[int]) -> str:
    """The first-batch-of-defaulters start of ``tests/simulator/test_protocol.py`` for each
    spec and seed: per seed the loans granted after batch 1 and the share of repayers lent to
    over the last third; it keeps lending if every seed passes the test's bar for the default
    (:func:`~simulator.no_repayer_start.keeps_lending`).

    >>> no_repayer_start(["plot:margin_laplace=false"], [0]).splitlines()[-1]
    '| plot:margin_laplace=false | 0 / 0.00 | no |'
    """
    from simulator.no_repayer_start import keeps_lending, run_no_repayer_start

    def play(algorithm: str, seed: int, params: dict[str, Any]) -> tuple[str, bool]:
        loans, rate = run_no_repayer_start(algorithm, seed, **params)
        return f"{loans} / {rate:.2f}", keeps_lending(loans, rate)

    return _scenario_table(specs, seeds, "keeps lending on all", play)


def scenario(record: dict[str, Any]) -> str:
    """The run's start, delay and order as the experiment's report labels them; "cold" when
    they are the paper's.

    >>> scenario({"start": "cold", "delay": "fixed:10", "order": "iid"})
    'delay fixed:10'
    >>> scenario({})
    'cold'
    """
    return report_scenario(record).removeprefix(" @ ").replace(" @ ", ", ") or "cold"


def table(
    records: list[dict[str, Any]], stall: float | None = None, tail: float | None = None
) -> str:
    """Markdown: mean ± std of reward over seeds, the pooled pseudo-label acceptance, and the
    reward the pseudo-labelled loans earned themselves (repayers lent to minus defaulters lent
    to, per seed: the optimism's direct cost, before what its labels teach); with ``stall``,
    also how many seeds ended below it and the lowest seed's reward; with ``tail`` (a fraction
    ``q``), also the mean of the lowest ``ceil(q n)`` of the ``n`` seeds' rewards.

    >>> runs = [{"dataset": "d", "policy": "p", "seed": s, "reward": r, "accept_rate": 0.5,
    ...          "pseudo_labelled_pos": 0, "pseudo_labelled_neg": 0,
    ...          "pseudo_accept_rate_pos": None, "pseudo_accept_rate_neg": None}
    ...         for s, r in enumerate([10, -4, 7, 1])]
    >>> table(runs, stall=0, tail=0.5).splitlines()[-1].split("|")[-5:-1]
    [' - ', ' 1 ', ' -4 (1) ', ' -2 ']
    >>> runs[0].update(pseudo_labelled_pos=10, pseudo_accept_rate_pos=0.5,
    ...                pseudo_labelled_neg=40, pseudo_accept_rate_neg=0.25)
    >>> table(runs).splitlines()[-1].split("|")[-5:-1]  # (5 - 10) / 4 seeds
    [' 0.50 ', ' 0.25 ', ' 2.00 ', ' -1.2 ']
    """
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in records:
        cells[(record["dataset"], scenario(record), record["policy"])].append(record)
    lines = [
        "| data set | scenario | policy | seeds | reward | accept rate | pseudo-labelled y=1 / y=0 "
        "| P(acc \\| pseudo, y=1) | P(acc \\| pseudo, y=0) | ratio | pseudo-labelled loans' "
        "reward per seed |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    if stall is not None:
        lines = [lines[0] + f" below {stall:g} | lowest (seed) |", lines[1] + "---|---|"]
    if tail is not None:
        lines = [lines[0] + f" lowest {tail:.0%} mean |", lines[1] + "---|"]
    for (dataset, start, policy), runs in sorted(cells.items()):
        reward = np.array([r["reward"] for r in runs])
        accepted = np.zeros(2)
        seen = np.zeros(2)
        for r in runs:
            for i, label in enumerate(("pos", "neg")):
                n = r[f"pseudo_labelled_{label}"] or 0
                seen[i] += n
                accepted[i] += n * (r[f"pseudo_accept_rate_{label}"] or 0)
        rates = np.divide(accepted, seen, out=np.full(2, np.nan), where=seen > 0)
        ratio = rates[0] / rates[1] if seen.all() and rates[1] > 0 else np.nan
        fmt = [("-" if np.isnan(v) else f"{v:.2f}") for v in (*rates, ratio)]
        direct = f"{(accepted[0] - accepted[1]) / len(runs):.1f}" if seen.any() else "-"
        lines.append(
            f"| {dataset} | {start} | {policy} | {len(runs)} | {reward.mean():.0f} ± "
            f"{reward.std():.0f} | {np.mean([r['accept_rate'] for r in runs]):.3f} | "
            f"{seen[0]:.0f} / {seen[1]:.0f} | " + " | ".join(fmt) + f" | {direct} |"
        )
        if stall is not None:
            lowest = min(runs, key=lambda r: r["reward"])
            lines[-1] += (
                f" {int((reward < stall).sum())} | {lowest['reward']:.0f} ({lowest['seed']}) |"
            )
        if tail is not None:
            worst = np.sort(reward)[: math.ceil(tail * len(reward))]
            lines[-1] += f" {worst.mean():.0f} |"
    return "\n".join(lines)


def paired(records: list[dict[str, Any]], base: str) -> str:
    """Markdown: each policy's reward minus ``base``'s on the same data set, scenario (start,
    delay, order) and seed, mean over the seeds both ran and its standard error (sample std /
    sqrt(n)).

    >>> runs = [{"dataset": "d", "policy": p, "seed": s, "reward": r}
    ...         for p, s, r in [("b", 0, 10), ("b", 1, 20), ("v", 0, 13), ("v", 1, 21)]]
    >>> paired(runs, "b").splitlines()[-1]
    '| d | cold | v | 2 | 2.0 | 1.0 |'
    """
    reward = {(r["dataset"], scenario(r), r["policy"], r["seed"]): r["reward"] for r in records}
    cells: dict[tuple[str, str, str], list[float]] = defaultdict(list)
    for (dataset, start, policy, seed), value in sorted(reward.items()):
        other = reward.get((dataset, start, base, seed))
        if policy != base and other is not None:
            cells[(dataset, start, policy)].append(value - other)
    lines = [
        f"| data set | scenario | policy | seeds | mean of (policy - {base}) | standard error |",
        "|---|---|---|---|---|---|",
    ]
    for (dataset, start, policy), diffs in cells.items():
        error = np.std(diffs, ddof=1) / math.sqrt(len(diffs)) if len(diffs) > 1 else math.nan
        lines.append(
            f"| {dataset} | {start} | {policy} | {len(diffs)} | {np.mean(diffs):.1f} "
            f"| {error:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datasets", default="adult,bank,mnist")
    parser.add_argument("--policies", default="greedy,plot")
    parser.add_argument(
        "--seeds",
        help="comma-separated seeds (default 100,101; with --trap 0-4); with --table: only these",
    )
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--start", default="cold", choices=["cold", "incumbent"])
    parser.add_argument("--label", help="csv books: the label column")
    parser.add_argument("--positive", help="csv books: the label value that means repaid")
    parser.add_argument("--drop", default="", help="csv books: columns to leave out")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="runs/screen.jsonl")
    parser.add_argument("--table", help="only print the table of these comma-separated JSONL")
    parser.add_argument(
        "--trap", action="store_true", help="only run the XOR trap (--seeds, default 0-4)"
    )
    parser.add_argument(
        "--no-repayer-start",
        action="store_true",
        help="only run the start whose first batch has no repayer (--seeds, default 0-4)",
    )
    parser.add_argument(
        "--stall", type=float, help="also count the seeds whose reward ended below this"
    )
    parser.add_argument(
        "--tail", type=float, help="also the mean of each cell's lowest fraction of seeds"
    )
    parser.add_argument(
        "--paired", metavar="POLICY", help="with --table: also each policy minus this, by seed"
    )
    args = parser.parse_args()
    seeds = [int(seed) for seed in args.seeds.split(",")] if args.seeds else None
    if args.trap:
        print(trap(args.policies.split(","), seeds or list(range(5))))
        return
    if args.no_repayer_start:
        print(no_repayer_start(args.policies.split(","), seeds or list(range(5))))
        return
    if args.table:
        records = [
            json.loads(line)
            for path in args.table.split(",")
            for line in Path(path).read_text().splitlines()
            if line.strip()
        ]
        if seeds:
            records = [record for record in records if record["seed"] in seeds]
        print(table(records, args.stall, args.tail))
        if args.paired:
            print("\n" + paired(records, args.paired))
        return
    jobs: list[Job] = [
        (dataset, spec, seed, args.steps, args.start, (args.label, args.positive, args.drop))
        for dataset in args.datasets.split(",")
        for spec in args.policies.split(",")
        for seed in seeds or [100, 101]
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    records = []
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool, out.open("w") as sink:
        for record in tqdm(pool.imap_unordered(run, jobs), total=len(jobs), desc="runs"):
            records.append(record)
            sink.write(json.dumps(record) + "\n")
            sink.flush()
    print(table(records, args.stall, args.tail))


if __name__ == "__main__":
    main()
