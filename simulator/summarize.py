"""Re-draw the table and plots from one or more results.jsonl files (e.g. a delay study run as
several replays):

    python -m simulator summarize --inputs runs/a/results.jsonl,runs/b/results.jsonl --out DIR
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simulator.cli_args import parse_args
from simulator.experiment import command_line
from simulator.report import write_report


@dataclass
class SummarizeArgs:
    """Merge results.jsonl files into one summary.md, regret.png and pseudo_labels.png."""

    inputs: str = ""
    """comma-separated results.jsonl paths; PATH:old=new reads that file's algorithm old as new"""
    out: str = "runs/summary"
    """output folder"""
    title: str = "Summary"
    """heading of summary.md"""
    same_as: str = ""
    """a results.jsonl to compare with: for each run found in both (same data set, policy, seed,
    T, B, delay, order, start), print whether the two made identical regret curves"""


def read_records(paths: str) -> list[dict[str, Any]]:
    """The records of comma-separated results.jsonl files. ``PATH:old=new`` reads that file's
    algorithm ``old`` as ``new`` (in the algorithm and the policy label it starts), e.g.
    ``grid/results.jsonl:plot=plot_paper`` for records written when ``plot`` had the authors'
    settings."""
    records = []
    for spec in (p for p in paths.split(",") if p):
        path, _, rename = spec.partition(":")
        old, _, new = rename.partition("=")
        for line in Path(path).read_text().splitlines():
            if not line.strip():
                continue
            record = json.loads(line)
            if old and record["algorithm"] == old:
                record["algorithm"] = new
                record["policy"] = new + record["policy"][len(old) :]
            records.append(record)
    return records


def compare(records: list[dict[str, Any]], others: list[dict[str, Any]]) -> str:
    """Markdown: per run present in both sets, are the regret curves identical?"""
    fields = ("dataset", "policy", "seed", "steps", "batch", "delay", "order")

    def key(record: dict[str, Any]) -> tuple[Any, ...]:
        # a record written before --start existed is a cold start
        return (*(record[f] for f in fields), record.get("start", "cold"))

    by_key = {key(r): r for r in others}
    lines = [
        "| data set | policy | seed | regret | other regret | identical curve |",
        "|---|---|---|---|---|---|",
    ]
    for record in records:
        other = by_key.get(key(record))
        if other is not None:
            same = record["regret_curve"] == other["regret_curve"]
            lines.append(
                f"| {record['dataset']} | {record['policy']} | {record['seed']} "
                f"| {record['regret']:.0f} | {other['regret']:.0f} | {same} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    args = parse_args(SummarizeArgs, argv, prog="python -m simulator summarize")
    records = read_records(args.inputs)
    if not records:
        raise SystemExit("no records: give --inputs a,b,...")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_report(records, out, args.title, command_line("summarize", argv))
    print((out / "summary.md").read_text())
    if args.same_as:
        print(compare(records, read_records(args.same_as)))
