"""Re-draw the table and plots from one or more results.jsonl files (e.g. a delay study run as
several replays):

    python -m simulator summarize --inputs runs/a/results.jsonl,runs/b/results.jsonl --out DIR
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from simulator.cli_args import parse_args
from simulator.experiment import command_line
from simulator.report import write_report


@dataclass
class SummarizeArgs:
    """Merge results.jsonl files into one summary.md, regret.png and pseudo_labels.png."""

    inputs: str = ""
    """comma-separated results.jsonl paths"""
    out: str = "runs/summary"
    """output folder"""
    title: str = "Summary"
    """heading of summary.md"""


def main(argv: list[str] | None = None) -> None:
    args = parse_args(SummarizeArgs, argv, prog="python -m simulator summarize")
    records = [
        json.loads(line)
        for path in args.inputs.split(",")
        if path
        for line in Path(path).read_text().splitlines()
        if line.strip()
    ]
    if not records:
        raise SystemExit("no records: give --inputs a,b,...")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_report(records, out, args.title, command_line("summarize", argv))
    print((out / "summary.md").read_text())
