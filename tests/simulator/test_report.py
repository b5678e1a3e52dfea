"""The summary table: runs grouped by start as well as policy, old records still summarised."""

from __future__ import annotations

from pathlib import Path

from simulator.report import group_runs, run_label, summary_table, write_report


def _record(seed: int, **fields: object) -> dict[str, object]:
    record: dict[str, object] = {
        "dataset": "synthetic",
        "policy": "plot",
        "algorithm": "plot",
        "seed": seed,
        "steps": 3,
        "batch": 4,
        "delay": "0",
        "order": "iid",
        "regret": 1.0 + seed,
        "regret_paper_units": 0.1,
        "pseudo_regret": None,
        "reward": 2.0,
        "accept_rate": 0.5,
        "baseline_accuracy": 0.9,
        "pseudo_labelled_pos": 4,
        "pseudo_labelled_neg": 2,
        "pseudo_accept_rate_pos": 0.5,
        "pseudo_accept_rate_neg": 0.5,
        "pseudo_accept_curve_pos": [],
        "pseudo_accept_curve_neg": [],
        "wall_s": 1.0,
        "regret_curve": [0.0, 0.5, 1.0],
    }
    return {**record, **fields}


def _rows(table: str) -> list[list[str]]:
    return [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines()[2:]]


def test_cold_and_incumbent_runs_of_one_policy_are_not_merged():
    new = dict(history=2000, incumbent_accept=0.3, accept_rate_incumbent_rejects=0.25)
    records = [
        _record(0, start="cold", **new),
        _record(1, start="cold", **new),
        _record(0, start="incumbent", **new),
        _record(1, start="incumbent", **{**new, "accept_rate_incumbent_rejects": 0.75}),
    ]
    groups = group_runs(records)
    assert [label for _, label in groups] == ["plot", "plot @ incumbent N=2000 F=0.3"]
    assert all(len(runs) == 2 for runs in groups.values())
    rows = _rows(summary_table(records))
    header = [c.strip() for c in summary_table(records).splitlines()[0].split("|")[1:-1]]
    column = {name: i for i, name in enumerate(header)}
    assert rows[0][column["accept rate, incumbent rejects"]] == "0.250 ± 0.000"
    assert rows[1][column["accept rate, incumbent rejects"]] == "0.500 ± 0.250"
    # pooled: (4 * 0.5 + 4 * 0.5) / 8 over (2 * 0.5 + 2 * 0.5) / 4
    assert rows[0][column["ratio"]] == "1.00"


def test_old_records_without_the_new_fields_summarise_as_cold_starts(tmp_path: Path):
    old = [_record(0), _record(1)]
    assert run_label(old[0]) == "plot"
    rows = _rows(summary_table(old))
    assert len(rows) == 1 and rows[0][2] == "2"
    assert "-" in rows[0]  # the incumbent column is undefined for them
    write_report(old, tmp_path, "old", "cmd")
    assert (tmp_path / "summary.md").exists()


def test_the_ratio_is_undefined_without_both_labels():
    records = [_record(0, pseudo_labelled_neg=0, pseudo_accept_rate_neg=None)]
    header = [c.strip() for c in summary_table(records).splitlines()[0].split("|")[1:-1]]
    assert _rows(summary_table(records))[0][header.index("ratio")] == "-"


def test_the_pseudo_label_figure_has_a_panel_per_plot_run_only(tmp_path: Path):
    """A row per data set and a column per policy that pseudo-labelled anything: greedy's
    all-zero curves get no panel (they once took most of a grid's very wide figure)."""
    from PIL import Image

    curve = {"pseudo_accept_curve_pos": [1.0, 0.5], "pseudo_accept_curve_neg": [1.0, 0.2]}
    nothing = {"pseudo_labelled_pos": 0, "pseudo_labelled_neg": 0}
    records = [
        _record(seed, dataset=dataset, **curve) for dataset in ("adult", "bank") for seed in (0, 1)
    ] + [
        _record(0, dataset=dataset, policy="greedy", algorithm="greedy", **{**curve, **nothing})
        for dataset in ("adult", "bank")
    ]
    write_report(records, tmp_path, "t", "cmd")
    # 4 x 3.2 inches per panel at 110 dpi: one column (plot), two rows (adult, bank)
    assert Image.open(tmp_path / "pseudo_labels.png").size == (440, 704)


def test_the_rank_table_ranks_each_start_of_each_book_apart_and_only_common_policies(
    tmp_path: Path,
):
    # greedy leads cold on both books, plot from the incumbent's book; egreedy ran on one book
    # only, so it is in no column (else the ranks would be out of different fields)
    rewards = {
        ("synthetic", "cold", "greedy"): 9.0,
        ("synthetic", "cold", "plot"): 5.0,
        ("synthetic", "cold", "egreedy"): 7.0,
        ("synthetic", "incumbent", "greedy"): 1.0,
        ("synthetic", "incumbent", "plot"): 3.0,
        ("csv:/books/german.csv", "cold", "greedy"): 4.0,
        ("csv:/books/german.csv", "cold", "plot"): 2.0,
    }
    records = [
        _record(seed, dataset=dataset, start=start, policy=policy, reward=reward + seed,
                history=2000, incumbent_accept=0.3)
        for (dataset, start, policy), reward in rewards.items()
        for seed in (0, 1)
    ]  # fmt: skip
    write_report(records, tmp_path, "t", "cmd")
    text = (tmp_path / "summary.md").read_text()
    table = text[text.index("| policy | synthetic |") :]
    assert table.splitlines()[0] == (
        "| policy | synthetic | synthetic @ incumbent N=2000 F=0.3 | german | mean rank |"
    )
    assert _rows(table)[:2] == [["greedy", "1", "2", "1", "1.3"], ["plot", "2", "1", "2", "1.7"]]
