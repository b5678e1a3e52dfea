"""summarize reads several results files, one of them with an algorithm read under a new name."""

from __future__ import annotations

import json

from simulator.summarize import read_records


def test_a_file_can_read_an_algorithm_under_another_name(tmp_path):
    old, new = tmp_path / "old.jsonl", tmp_path / "new.jsonl"
    old.write_text(
        "\n".join(
            json.dumps({"algorithm": a, "policy": p})
            for a, p in [("plot", "plot"), ("plot", "plot:clone_steps=100"), ("greedy", "greedy")]
        )
    )
    new.write_text(json.dumps({"algorithm": "plot", "policy": "plot"}) + "\n")
    records = read_records(f"{old}:plot=plot_paper,{new}")
    assert [(r["algorithm"], r["policy"]) for r in records] == [
        ("plot_paper", "plot_paper"),
        ("plot_paper", "plot_paper:clone_steps=100"),
        ("greedy", "greedy"),
        ("plot", "plot"),  # the other file is read as it is
    ]
