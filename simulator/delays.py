"""When the outcome of a granted loan reaches the lender: now, K batches later, or at random."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class DelayQueue:
    """Outcomes waiting to be reported, released at the batch they fall due.

    ``spec`` is ``"0"`` (every outcome is known before the next batch: the paper's setting),
    ``"fixed:K"`` (K batches later than that) or ``"geometric:MEAN"`` (each outcome waits
    ``G - 1`` extra batches, ``G ~ Geometric(1 / (MEAN + 1))``, so the mean wait is MEAN).
    Outcomes due at the same batch are released together in a shuffled order: feedback arrives
    in batches and out of order, as a loan book's does.
    """

    spec: str
    rng: np.random.Generator
    _due: dict[int, list[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        kind, _, value = self.spec.partition(":")
        if self.spec == "0":
            self._kind, self._value = "fixed", 0.0
        elif kind in ("fixed", "geometric") and value:
            self._kind, self._value = kind, float(value)
            if self._value < 0 or (kind == "fixed" and not self._value.is_integer()):
                raise ValueError(f"bad delay {self.spec!r}")
        else:
            raise ValueError(f"delay must be 0, fixed:K or geometric:MEAN, got {self.spec!r}")

    def push(self, batch: int, items: list[Any]) -> None:
        """Outcomes of decisions taken at ``batch``."""
        if self._kind == "fixed":
            waits = np.full(len(items), int(self._value))
        else:
            waits = self.rng.geometric(1 / (self._value + 1), size=len(items)) - 1
        for item, wait in zip(items, waits, strict=True):
            self._due.setdefault(batch + 1 + int(wait), []).append(item)

    def pop_due(self, batch: int) -> list[Any]:
        """Outcomes that reach the lender before it decides ``batch``, shuffled."""
        items = self._due.pop(batch, [])
        return [items[i] for i in self.rng.permutation(len(items))]

    def __len__(self) -> int:
        return sum(map(len, self._due.values()))
