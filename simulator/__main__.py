"""``python -m simulator experiment ...`` (in process), ``python -m simulator replay ...``
(over HTTP against the server) or ``python -m simulator summarize ...`` (tables from JSONL)."""

from __future__ import annotations

import sys
from collections.abc import Callable


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    commands = ("experiment", "replay", "summarize")
    if not argv or argv[0] not in commands:
        print(f"usage: python -m simulator {{{','.join(commands)}}} [--help | flags]")
        raise SystemExit(2)
    run: Callable[[list[str] | None], object]
    if argv[0] == "experiment":
        from simulator.experiment import main as run
    elif argv[0] == "replay":
        from simulator.replay import main as run
    else:
        from simulator.summarize import main as run
    run(argv[1:])


if __name__ == "__main__":
    main()
