"""Results into a table and plots: summary.md, regret.png, pseudo_labels.png."""

from __future__ import annotations

import math
import textwrap
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from simulator.datasets import CSV_PREFIX


def _mean_std(values: list[float | None]) -> str:
    present = [v for v in values if v is not None]
    if not present:
        return "-"
    return f"{np.mean(present):.2f} ± {np.std(present):.2f}"


def run_label(record: dict[str, Any]) -> str:
    """The policy label, with the start, delay and order when they are not the paper's.

    An incumbent start names its history size and the incumbent's acceptance share (and
    "segment" for a segment incumbent), so runs of one policy from a cold and from an incumbent
    start (or from two books) are never merged.
    Records written before the start existed are cold starts.

    Examples
    --------
    >>> run_label({"policy": "plot"})
    'plot'
    >>> run_label({"policy": "plot", "start": "incumbent", "history": 2000,
    ...            "incumbent_accept": 0.3, "delay": "fixed:5"})
    'plot @ incumbent N=2000 F=0.3 @ delay fixed:5'
    >>> run_label({"policy": "plot", "start": "incumbent", "history": 2000,
    ...            "incumbent_accept": 0.3, "incumbent_segment": True})
    'plot @ incumbent N=2000 F=0.3 segment'
    """
    label = record["policy"]
    if record.get("start", "cold") != "cold":
        label += f" @ {record['start']}"
        if "history" in record:
            label += f" N={record['history']}"
        if "incumbent_accept" in record:
            label += f" F={record['incumbent_accept']:g}"
        if record.get("incumbent_segment"):
            label += " segment"
    if record.get("delay", "0") != "0":
        label += f" @ delay {record['delay']}"
    if record.get("order", "iid") != "iid":
        label += f" @ order {record['order']}"
    return label


def scenario(record: dict[str, Any]) -> str:
    """The start, delay and order of a run: its label less the policy's name ("" if cold)."""
    return run_label({**record, "policy": ""})


def group_runs(records: list[dict[str, Any]]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Runs by (data set, label), in first-seen order, seeds sorted."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in records:
        groups[(record["dataset"], run_label(record))].append(record)
    return {key: sorted(runs, key=lambda r: r["seed"]) for key, runs in groups.items()}


def _ratio(runs: list[dict[str, Any]]) -> str:
    """P(accept | pseudo-labelled, y=1) / P(accept | pseudo-labelled, y=0), pooled over seeds.

    "-" where it is undefined: no pseudo-labelled point of one label, or none with y=0 accepted.

    Examples
    --------
    >>> runs = [{"pseudo_labelled_pos": 10, "pseudo_accept_rate_pos": 0.6,
    ...          "pseudo_labelled_neg": 10, "pseudo_accept_rate_neg": 0.2},
    ...         {"pseudo_labelled_pos": 0, "pseudo_accept_rate_pos": None,
    ...          "pseudo_labelled_neg": 10, "pseudo_accept_rate_neg": 0.4}]
    >>> _ratio(runs)
    '2.00'
    >>> _ratio([{"pseudo_labelled_pos": 0, "pseudo_labelled_neg": 0}])
    '-'
    """
    pos = sum(
        r.get("pseudo_labelled_pos", 0) * (r.get("pseudo_accept_rate_pos") or 0) for r in runs
    )
    neg = sum(
        r.get("pseudo_labelled_neg", 0) * (r.get("pseudo_accept_rate_neg") or 0) for r in runs
    )
    n_pos = sum(r.get("pseudo_labelled_pos", 0) for r in runs)
    n_neg = sum(r.get("pseudo_labelled_neg", 0) for r in runs)
    if not (n_pos and n_neg and neg):
        return "-"
    return f"{(pos / n_pos) / (neg / n_neg):.2f}"


def _mean_rate(values: list[float | None]) -> str:
    """Mean ± std over the seeds where the rate is defined, as shares; "-" where none is."""
    present = [v for v in values if v is not None]
    if not present:
        return "-"
    return f"{np.mean(present):.3f} ± {np.std(present):.3f}"


def summary_table(records: list[dict[str, Any]]) -> str:
    """Markdown table, mean ± std over seeds."""
    header = (
        "| data set | policy | seeds | regret R(T) | paper units | reward | accept rate "
        "| accept rate, incumbent rejects | pseudo-regret | pseudo acc. y=1 | pseudo acc. y=0 "
        "| ratio | wall s/run |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for (dataset, policy), runs in group_runs(records).items():
        # records of older versions lack later fields: a missing field reads as undefined
        col: dict[str, list[Any]] = {
            key: [r.get(key) for r in runs] for key in {k for r in runs for k in r}
        }
        col.setdefault("accept_rate_incumbent_rejects", [None])
        rows.append(
            f"| {dataset} | {policy} | {len(runs)} | {_mean_std(col['regret'])} "
            f"| {_mean_std(col['regret_paper_units'])} | {_mean_std(col['reward'])} "
            f"| {np.mean(col['accept_rate']):.3f} "
            f"| {_mean_rate(col['accept_rate_incumbent_rejects'])} "
            f"| {_mean_std(col['pseudo_regret'])} "
            f"| {_mean_std(col['pseudo_accept_rate_pos'])} "
            f"| {_mean_std(col['pseudo_accept_rate_neg'])} | {_ratio(runs)} "
            f"| {np.mean(col['wall_s']):.1f} |"
        )
    return header + "\n".join(rows) + "\n"


def best_of_grid(records: list[dict[str, Any]]) -> str:
    """Per data set and algorithm, the variant (e.g. NeuralUCB's nu) of lowest mean regret."""
    best: dict[tuple[str, ...], tuple[float, str]] = {}
    for (dataset, label), runs in group_runs(records).items():
        first = runs[0]
        key = (dataset, first["algorithm"], scenario(first))
        mean = float(np.mean([r["regret"] for r in runs]))
        if key not in best or mean < best[key][0]:
            best[key] = (mean, label)
    lines = ["| data set | algorithm | best variant | mean regret |", "|---|---|---|---|"]
    lines += [f"| {k[0]} | {k[1]} | {label} | {mean:.1f} |" for k, (mean, label) in best.items()]
    return "\n".join(lines) + "\n"


def rank_table(records: list[dict[str, Any]]) -> str:
    """Each policy's rank by mean reward (1 = the most) in every column, and its mean rank.

    A column is a data set in one start, delay and order. Only the policies run in every
    column are ranked, so that every rank is out of the same field; "" with fewer than two
    columns. A ``csv:`` book is named by its file's stem.

    Examples
    --------
    >>> runs = [{"dataset": d, "policy": p, "seed": 0, "reward": r}
    ...         for d, p, r in [("a", "x", 5), ("a", "y", 7), ("csv:/b/book.csv", "x", 3),
    ...                         ("csv:/b/book.csv", "y", 1), ("a", "z", 9)]]
    >>> print(rank_table(runs))
    | policy | a | book | mean rank |
    |---|---|---|---|
    | x | 2 | 1 | 1.5 |
    | y | 1 | 2 | 1.5 |
    <BLANKLINE>
    """
    means: dict[str, dict[str, float]] = defaultdict(dict)
    for (dataset, _), runs in group_runs(records).items():
        first = runs[0]
        book = Path(dataset[len(CSV_PREFIX) :]).stem if dataset.startswith(CSV_PREFIX) else dataset
        column = book + scenario(first)
        means[column][first["policy"]] = float(np.mean([r["reward"] for r in runs]))
    if len(means) < 2:
        return ""
    common = set.intersection(*(set(rewards) for rewards in means.values()))
    ranks: dict[str, list[int]] = {policy: [] for policy in common}
    for rewards in means.values():
        for rank, policy in enumerate(sorted(common, key=lambda p: -rewards[p]), start=1):
            ranks[policy].append(rank)
    lines = ["| policy | " + " | ".join(means) + " | mean rank |", "|---" * (len(means) + 2) + "|"]
    for policy in sorted(common, key=lambda p: (np.mean(ranks[p]), p)):
        cells = " | ".join(str(rank) for rank in ranks[policy])
        lines.append(f"| {policy} | {cells} | {np.mean(ranks[policy]):.1f} |")
    return "\n".join(lines) + "\n"


def segment_table(records: list[dict[str, Any]]) -> str:
    """Runs from a segment incumbent's book: how each policy fared with the applicants outside
    the segment, of whom its starting data hold no outcome, beside the full-data baseline's
    acceptance there (what there was to find). "" when no record has a segment.

    Examples
    --------
    >>> record = {"dataset": "adult", "policy": "greedy", "seed": 0, "reward": 10.0,
    ...           "start": "incumbent", "history": 2000, "incumbent_accept": 0.3,
    ...           "incumbent_segment": True, "segment_column": 4, "outside_segment_share": 0.5,
    ...           "outside_segment_accept_rate_pos": 0.75, "outside_segment_accept_rate_neg": 0.25,
    ...           "outside_segment_reward": 3.0, "outside_segment_baseline_accept_rate_pos": 0.5,
    ...           "outside_segment_baseline_accept_rate_neg": 0.0}
    >>> segment_table([record]).splitlines()[-1].split(" | ")[2:]  # doctest: +NORMALIZE_WHITESPACE
    ['1', '4', '0.500', '10.00 ± 0.00', '3.00 ± 0.00', '0.750 ± 0.000', '0.250 ± 0.000',
     '0.500 ± 0.000', '0.000 ± 0.000 |']
    """
    lines = [
        "| data set | policy | seeds | segment columns | share outside | reward "
        "| reward outside | accept rate outside, y=1 | accept rate outside, y=0 "
        "| the baseline's, y=1 | the baseline's, y=0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (dataset, policy), runs in group_runs(records).items():
        if any(r.get("segment_column") is None for r in runs):  # not a segment incumbent's
            continue
        columns = ",".join(str(c) for c in sorted({r["segment_column"] for r in runs}))
        lines.append(
            f"| {dataset} | {policy} | {len(runs)} | {columns} "
            f"| {np.mean([r['outside_segment_share'] for r in runs]):.3f} "
            f"| {_mean_std([r['reward'] for r in runs])} "
            f"| {_mean_std([r['outside_segment_reward'] for r in runs])} "
            f"| {_mean_rate([r['outside_segment_accept_rate_pos'] for r in runs])} "
            f"| {_mean_rate([r['outside_segment_accept_rate_neg'] for r in runs])} "
            f"| {_mean_rate([r.get('outside_segment_baseline_accept_rate_pos') for r in runs])} "
            f"| {_mean_rate([r.get('outside_segment_baseline_accept_rate_neg') for r in runs])} |"
        )
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def _number(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def controls_tables(records: list[dict[str, Any]]) -> str:
    """The replay's lending controls, run by run (simulator/controls.py): rule rejections and
    the exploration budget's most spent window, outcomes by group of each monitored field, and
    a shadow policy against the incumbent. "" when no record has any.

    Examples
    --------
    >>> record = {"dataset": "adult", "policy": "plot", "seed": 0, "rule_rejects": 3,
    ...           "controls": {"exploration_budget": None}}
    >>> print(controls_tables([record]).splitlines()[-1])
    | adult | plot | 0 | 3 | - | - |
    """
    text: list[str] = []
    controlled = [r for r in records if "rule_rejects" in r or "exploration" in r]
    if controlled:
        text += [
            "Lending controls: applicants rejected by a hard rule; the exploration budget and "
            "the most any window of its batches spent (exploratory accepts, expected loss = "
            "sum of 1 - p_base).",
            "",
            "| data set | policy | seed | rule rejects | budget | most spent in a window |",
            "|---|---|---|---|---|---|",
        ]
        for r in controlled:
            budget = r["controls"].get("exploration_budget")
            spent = r.get("exploration")
            text.append(
                f"| {r['dataset']} | {run_label(r)} | {r['seed']} | {r.get('rule_rejects', '-')} "
                f"| {'-' if budget is None else ', '.join(f'{k}={v}' for k, v in budget.items())} "
                + (
                    "| - |"
                    if spent is None
                    else f"| {spent['max_window_accepts']} accepts, "
                    f"{spent['max_window_expected_loss']:.3f} expected loss |"
                )
            )
        text.append("")
    grouped = [r for r in records if r.get("groups")]
    if grouped:
        text += [
            "Outcomes by group (GET /v1/policies/{name}/groups): ratio = accept rate over the "
            "most accepted group's; < 4/5 flags a ratio below 0.8.",
            "",
            "| data set | policy | seed | field | value | decisions | accepted | accept rate "
            "| exploratory | outcomes | repay rate | ratio | < 4/5 |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in grouped:
            for field, table in r["groups"].items():
                for g in table:
                    text.append(
                        f"| {r['dataset']} | {run_label(r)} | {r['seed']} | {field} "
                        f"| {g['value']} | {g['decisions']} | {g['accepted']} "
                        f"| {_number(g['accept_rate'])} | {g['exploratory_accepts']} "
                        f"| {g['outcomes']} | {_number(g['repay_rate'])} "
                        f"| {_number(g['accept_rate_ratio'], 2)} "
                        f"| {'yes' if g['below_four_fifths'] else ''} |"
                    )
        text.append("")
    shadowed = [r for r in records if "shadow" in r]
    if shadowed:
        text += [
            "Shadow mode: the incumbent made the loans (the record's reward is theirs); the "
            "policy's agreement with it, the repay rate of the incumbent's loans it would have "
            "accepted and rejected, and its own decisions' reward counted with the data set's "
            "labels (known only in simulation).",
            "",
            "| data set | policy | seed | decisions | agreement | would accept: outcomes, repay "
            "rate | would reject: outcomes, repay rate | incumbent reward | policy reward |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in shadowed:
            stats = r["shadow"] or {}  # None: no shadow decision was stored
            would = [
                f"{stats.get(f'would_{w}_outcomes', 0)}, "
                f"{_number(stats.get(f'would_{w}_repay_rate'))}"
                for w in ("accept", "reject")
            ]
            text.append(
                f"| {r['dataset']} | {run_label(r)} | {r['seed']} | {stats.get('decisions', 0)} "
                f"| {_number(stats.get('agreement'))} | {would[0]} | {would[1]} "
                f"| {r['incumbent_reward']:.0f} | {r['shadow_policy_reward']:.0f} |"
            )
        text.append("")
    return "\n".join(text)


def write_report(records: list[dict[str, Any]], out: Path, title: str, command: str) -> None:
    """summary.md and the plots for ``records`` into ``out``."""
    accuracy = {r["dataset"]: r["baseline_accuracy"] for r in records}
    settings = {(r["steps"], r["batch"], r["delay"], r["order"]) for r in records}
    text = [f"# {title}", "", f"Command: `{command}`", ""]
    text += [f"Settings (T, B, delay, order): {sorted(settings)}", ""]
    text += [
        "Full-data baseline accuracy: " + ", ".join(f"{d} {a:.4f}" for d, a in accuracy.items()),
        "",
    ]
    text += [
        "Regret is counted decision by decision against the full-data baseline; paper "
        "units = R(T) / (10 B). Mean ± std over seeds. Pseudo acc.: the share of PLOT's "
        "pseudo-labelled applicants that were lent to, by true label; ratio: y=1 over y=0, "
        "pooled over seeds. Accept rate, incumbent rejects: the share of the applicants the "
        "incumbent scorecard would have rejected that the policy lent to. '-': undefined.",
        "",
    ]
    text += [summary_table(records), "Best variant per algorithm:", "", best_of_grid(records)]
    ranks = rank_table(records)
    if ranks:
        text += ["Rank by mean reward (1 = the most), among the policies run in every column:"]
        text += ["", ranks]
    segments = segment_table(records)
    if segments:
        text += ["## Outside the segment incumbent's segment", "", segments]
    controls = controls_tables(records)
    if controls:
        text += ["## Lending controls", "", controls]
    (out / "summary.md").write_text("\n".join(text))
    plot_regret(records, out / "regret.png")
    plot_reward(records, out / "reward.png")
    plot_pseudo_labels(records, out / "pseudo_labels.png")


def plot_regret(records: list[dict[str, Any]], path: Path) -> None:
    """Cumulative regret against batches, mean with ±1 std shaded (paper Fig. 1, top)."""
    plot_curves(records, path, "regret_curve", "cumulative regret")


def plot_reward(records: list[dict[str, Any]], path: Path) -> None:
    """Cumulative reward (+1 repaid, -1 default, 0 reject) against batches, mean ± 1 std."""
    plot_curves(records, path, "reward_curve", "cumulative reward")


def plot_curves(records: list[dict[str, Any]], path: Path, key: str, ylabel: str) -> None:
    """One panel per data set: the records' ``key`` curves by policy, mean with ±1 std shaded;
    PLOT's policies drawn thicker. One legend below the panels, one colour per policy in all of
    them (a grid's policy specs are long, and inside a panel they hid the curves)."""
    groups = group_runs(records)
    datasets = list(dict.fromkeys(d for d, _ in groups))
    policies = list(dict.fromkeys(p for _, p in groups))
    # tab20: the grid has more variants than the default ten colours
    palette = plt.cm.tab20.colors  # type: ignore[attr-defined]  # a ListedColormap
    colour = {policy: palette[i % len(palette)] for i, policy in enumerate(policies)}
    legend_rows = math.ceil(len(policies) / 2)
    height = 3.8 + 0.2 * legend_rows
    fig, axes = plt.subplots(1, len(datasets), figsize=(5 * len(datasets), height), squeeze=False)
    handles: dict[str, Any] = {}
    for ax, dataset in zip(axes[0], datasets, strict=True):
        for (d, policy), runs in groups.items():
            runs = [r for r in runs if key in r]  # records of older versions may lack a curve
            if d != dataset or not runs:
                continue
            width = 2 if runs[0]["algorithm"].startswith("plot") else 1
            handles[policy] = _mean_band(
                ax, runs, key, label=policy, lw=width, color=colour[policy]
            )
        ax.set(title=dataset, xlabel="batch", ylabel=ylabel)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=2, fontsize=7)
    fig.tight_layout(rect=(0, (0.2 * legend_rows + 0.1) / height, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pseudo_label_groups(
    records: list[dict[str, Any]],
) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """The runs of :func:`group_runs` whose policy pseudo-labelled anything (PLOT's; the other
    policies' records carry all-zero curves, which are no figure).

    Examples
    --------
    >>> base = {"seed": 0, "start": "cold", "pseudo_labelled_neg": 0}
    >>> records = [{**base, "dataset": "a", "policy": "greedy", "pseudo_labelled_pos": 0},
    ...            {**base, "dataset": "a", "policy": "plot", "pseudo_labelled_pos": 3}]
    >>> list(pseudo_label_groups(records))
    [('a', 'plot')]
    """
    return {
        key: runs
        for key, runs in group_runs(records).items()
        if any(r.get("pseudo_labelled_pos", 0) + r.get("pseudo_labelled_neg", 0) for r in runs)
    }


def _mean_band(ax: Any, runs: list[dict[str, Any]], key: str, every: int = 1, **line: Any) -> Any:
    """Draw the runs' ``key`` curves (a point every ``every`` batches, cut to the shortest) as
    their mean, with ±1 std shaded; returns the mean's line."""
    length = min(len(r[key]) for r in runs)
    curves = np.array([r[key][:length] for r in runs])
    mean, std = curves.mean(0), curves.std(0)
    t = every * np.arange(1, length + 1)
    (mean_line,) = ax.plot(t, mean, **line)
    # without a colour, matplotlib gives the band the next fill colour, which matches the line's
    shade = {"color": line["color"]} if "color" in line else {}
    ax.fill_between(t, mean - std, mean + std, alpha=0.2, **shade)
    return mean_line


def plot_pseudo_labels(records: list[dict[str, Any]], path: Path) -> None:
    """For PLOT runs: cumulative acceptance of pseudo-labelled points with y=1 and y=0 (Fig. 1,
    bottom), a row per data set and a column per policy. Nothing is drawn when no run
    pseudo-labelled anything."""
    groups = pseudo_label_groups(records)
    if not groups:
        return
    datasets = list(dict.fromkeys(d for d, _ in groups))
    policies = list(dict.fromkeys(p for _, p in groups))
    fig, axes = plt.subplots(
        len(datasets),
        len(policies),
        figsize=(4 * len(policies), 3.2 * len(datasets)),
        squeeze=False,
    )
    for row, dataset in enumerate(datasets):
        for col, policy in enumerate(policies):
            ax = axes[row][col]
            runs = groups.get((dataset, policy))
            if runs is None:  # this policy did not run (or pseudo-label) on this data set
                ax.set_axis_off()
                continue
            for key, name in (
                ("pseudo_accept_curve_pos", "y=1"),
                ("pseudo_accept_curve_neg", "y=0"),
            ):
                # these curves have a point every 10 batches
                _mean_band(ax, runs, key, every=10, label=f"pseudo-labelled, {name}")
            # a grid's policy specs are long: wrapped, small
            title = "\n".join(textwrap.wrap(f"{dataset}: {policy}", 44))
            ax.set_title(title, fontsize=7)
            ax.set(xlabel="batch", ylabel="P(accept), cumulative", ylim=(0, 1.02))
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
