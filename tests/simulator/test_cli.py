"""The two commands end to end at a small T: the in-process grid and the HTTP replay."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest

from simulator import experiment, replay
from simulator.cli_args import parse_args
from simulator.specs import parse_policy

REQUIRED = {
    "dataset",
    "policy",
    "seed",
    "steps",
    "batch",
    "regret",
    "regret_paper_units",
    "reward",
    "accept_rate",
    "wall_s",
    "regret_curve",
}


def test_experiment_grid_writes_records_table_and_plots(tmp_path):
    out = tmp_path / "grid"
    records = experiment.main(
        [
            "--datasets",
            "xor,synthetic",
            "--policies",
            "plot,greedy,plot:decide_with=selected",
            "--seeds",
            "2",
            "--steps",
            "12",
            "--batch",
            "8",
            "--param",
            "steps=10",
            "--baseline-steps",
            "300",
            "--workers",
            "1",
            "--out",
            str(out),
        ]
    )
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert len(lines) == len(records) == 2 * 3 * 2
    assert all(set(line) >= REQUIRED for line in lines)
    assert all(len(line["regret_curve"]) == 12 for line in lines)
    plot_runs = [line for line in lines if line["algorithm"] == "plot"]
    assert all("pseudo_accept_rate_pos" in line for line in plot_runs)
    assert all(line["params"].get("steps") == 10 for line in lines)
    summary = (out / "summary.md").read_text()
    assert "| synthetic | plot:decide_with=selected | 2 |" in summary
    for picture in ("regret.png", "reward.png", "pseudo_labels.png", "xor_boundary.png"):
        assert (out / picture).stat().st_size > 10_000


def test_replay_spawns_a_server_and_writes_the_same_files(tmp_path):
    out = tmp_path / "replay"
    records = replay.main(
        [
            "--spawn",
            "--dataset",
            "synthetic",
            "--policy",
            "plot,greedy",
            "--seeds",
            "1",
            "--steps",
            "6",
            "--batch",
            "8",
            "--param",
            "steps=5",
            "--delay",
            "fixed:1",
            "--baseline-steps",
            "200",
            "--out",
            str(out),
        ]
    )
    lines = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert (
        [line["policy"] for line in lines] == ["plot", "greedy"] == [r["policy"] for r in records]
    )
    assert all(set(line) >= REQUIRED and line["client"] == "http" for line in lines)
    assert all(line["delay"] == "fixed:1" for line in lines)
    assert (out / "regret.png").exists() and "Replay over HTTP" in (out / "summary.md").read_text()


def test_flags_docs_and_aliases():
    args = parse_args(
        replay.ReplayArgs,
        ["--policy", "plot", "--param", "epsilon=0.2", "--param", "radius=inf", "--spawn"],
    )
    assert (args.policies, args.params, args.spawn) == ("plot", ["epsilon=0.2", "radius=inf"], True)
    # a global --param reaches the policies that take it: plot takes epsilon, not alpha
    algorithm, params = parse_policy("plot:clone_steps=100", {"epsilon": 0.2, "alpha": 4})
    assert (algorithm, params) == ("plot", {"epsilon": 0.2, "clone_steps": 100})
    with pytest.raises(ValueError, match="unknown policy"):
        parse_policy("oracle", {})


def test_a_parameter_no_policy_takes_is_refused(tmp_path):
    with pytest.raises(ValueError, match="epsilonn"):
        experiment.main(
            [
                "--datasets",
                "xor",
                "--policies",
                "plot",
                "--param",
                "epsilonn=1",
                "--out",
                str(tmp_path),
            ]
        )


def test_replay_takes_an_infinite_radius_like_the_experiment(tmp_path):
    """--param radius=inf works in process; over HTTP it travels as null (JSON has no inf)."""
    for command in (experiment.main, replay.main):
        flags = [
            "--dataset",
            "synthetic",
            "--policy",
            "plot",
            "--seeds",
            "1",
            "--steps",
            "3",
            "--param",
            "radius=inf",
            "--param",
            "steps=5",
            "--baseline-steps",
            "100",
            "--out",
            str(tmp_path / command.__module__),
        ]
        if command is replay.main:
            flags.append("--spawn")
        else:
            flags += ["--workers", "1"]
        (record,) = command(flags)
        assert record["steps"] == 3


def _jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_plot_sim_replay_and_plot_sim_alone_both_run(tmp_path):
    """``plot-sim replay ...`` (the subcommand's spelling) and ``plot-sim ...`` are the same
    command; with --start incumbent the replay over HTTP equals the in-process experiment."""
    script = Path(sys.executable).with_name("plot-sim")
    if not script.exists():
        pytest.skip("plot-sim is not installed in this environment")
    flags = ["--dataset", "synthetic", "--policy", "plot", "--seeds", "1", "--steps", "6"]
    flags += ["--batch", "8", "--param", "steps=5", "--param", "clone_steps=10"]
    flags += ["--baseline-steps", "100", "--baseline-cache", "off"]
    incumbent = ["--start", "incumbent", "--history", "100"]
    run = functools.partial(subprocess.run, check=True, capture_output=True, timeout=300)
    run([script, "replay", "--spawn", *flags, *incumbent, "--out", tmp_path / "replay"])
    run([script, "--spawn", *flags, "--out", tmp_path / "bare"])
    local_flags = [*flags, *incumbent, "--workers", "1", "--out", tmp_path / "local"]
    run([sys.executable, "-m", "simulator", "experiment", *local_flags])
    http, bare, local = (
        _jsonl(tmp_path / d / "results.jsonl")[0] for d in ("replay", "bare", "local")
    )
    assert http["client"] == bare["client"] == "http" and local["client"] == "in-process"
    assert http["start"] == local["start"] == "incumbent" and bare["start"] == "cold"
    assert http["history_loans"] == local["history_loans"] == 30
    assert http["regret_curve"] == local["regret_curve"]
    assert http["accept_rate_incumbent_rejects"] == local["accept_rate_incumbent_rejects"]
    assert "plot-sim replay --spawn" in (tmp_path / "replay" / "summary.md").read_text()
    assert bare["exploratory_accepts"] >= 8  # the cold start lends to its first batch whole


def test_a_segment_without_an_incumbent_start_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--incumbent-segment builds the history of --start"):
        experiment.main(["--dataset", "xor", "--incumbent-segment", "--out", str(tmp_path)])


def test_both_commands_start_from_a_segment_incumbent_alike(tmp_path):
    """--incumbent-segment reaches the history of both runners: the replay over HTTP imports
    the same segment-only book as the in-process run, decides alike, and both summaries report
    the applicants outside the segment."""
    flags = ["--dataset", "synthetic", "--policy", "greedy", "--seeds", "1", "--steps", "8"]
    flags += ["--batch", "16", "--param", "steps=10", "--baseline-steps", "100"]
    flags += ["--start", "incumbent", "--history", "300", "--incumbent-segment"]
    local = experiment.main([*flags, "--workers", "1", "--out", str(tmp_path / "local")])
    http = replay.main([*flags, "--spawn", "--out", str(tmp_path / "http")])
    ((local_record,), (http_record,)) = local, http
    for record in (local_record, http_record):
        assert record["incumbent_segment"] is True and record["segment_column"] is not None
        assert 0 < record["outside_segment_share"] < 1
    assert http_record["regret_curve"] == local_record["regret_curve"]
    assert http_record["history_loans"] == local_record["history_loans"]
    assert http_record["outside_segment_reward"] == local_record["outside_segment_reward"]
    for folder in ("local", "http"):
        summary = (tmp_path / folder / "summary.md").read_text()
        assert "## Outside the segment incumbent's segment" in summary
        assert "greedy @ incumbent N=300 F=0.3 segment" in summary
