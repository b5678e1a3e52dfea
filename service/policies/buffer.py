"""The accepted-and-labelled data a policy trains on, held as growable tensors."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch


class LabelledBuffer:
    """Rows ``(x, y)`` of accepted applicants whose outcome is known, in arrival order.

    Storage doubles when full, so appending is amortised O(rows appended) and training can index
    the storage directly with no copy. Rows past ``n`` are scratch space: PLOT stages its
    pseudo-labelled points there (``staged``) so the clone trains on a view of "labelled data plus
    pseudo points" without concatenating the whole buffer every batch.

    Examples
    --------
    >>> import numpy as np
    >>> buffer = LabelledBuffer(n_features=2, capacity=2)
    >>> buffer.append(np.ones((3, 2)), np.array([1, 0, 1]))  # grows past its capacity
    >>> len(buffer), buffer.n_positive
    (3, 2)
    >>> LabelledBuffer(n_features=2).mean().tolist()  # no rows yet
    [0.0, 0.0]
    >>> buffer.append(np.zeros((1, 2)), np.array([0]))
    >>> with buffer.staged(torch.full((2, 2), 9.0), 1.0, 1.0):  # staged rows are not labelled
    ...     buffer.mean().tolist()  # over both appends
    [0.75, 0.75]
    """

    def __init__(self, n_features: int, capacity: int = 1024):
        self.n_features = n_features
        self.n = 0
        self.n_positive = 0
        # The labelled rows' column sums, kept as rows arrive (float64, so rounding does not
        # build up): the mean is then O(columns), where recomputing it was O(rows) every decide
        # (about 4.5 ms at 60,000 rows, bench/bench_decide_split.py --rows)
        self._column_sum = np.zeros(n_features)
        self.X = torch.empty(capacity, n_features)
        self.y = torch.empty(capacity)
        self.weight = torch.ones(capacity)

    def __len__(self) -> int:
        return self.n

    def _reserve(self, rows: int) -> None:
        capacity = len(self.X)
        if rows <= capacity:
            return
        while capacity < rows:
            capacity *= 2
        for name in ("X", "y", "weight"):
            old = getattr(self, name)
            new = torch.ones(capacity, *old.shape[1:])
            new[: self.n] = old[: self.n]
            setattr(self, name, new)

    def append(self, X: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor) -> None:
        """Add labelled rows (``y`` in {0, 1})."""
        X = torch.as_tensor(X, dtype=torch.float32).reshape(-1, self.n_features)
        y = torch.as_tensor(y, dtype=torch.float32).reshape(-1)
        k = len(X)
        self._reserve(self.n + k)
        self.X[self.n : self.n + k] = X
        self.y[self.n : self.n + k] = y
        self.n += k
        self.n_positive += int(y.sum().item())
        self._column_sum += X.double().sum(dim=0).numpy()

    def mean(self) -> np.ndarray:
        """The mean of the labelled rows, float32 (zeros while there are none)."""
        if self.n == 0:
            return np.zeros(self.n_features, np.float32)
        return (self._column_sum / self.n).astype(np.float32)

    def rows(self) -> np.ndarray:
        """The indices of the labelled rows, ``0..n-1``, as the trainer takes them."""
        return np.arange(self.n)

    @contextmanager
    def staged(
        self, X: torch.Tensor, y: float, weight: torch.Tensor | float
    ) -> Iterator[np.ndarray]:
        """Write temporary rows just past the labelled ones for the duration of a ``with``.

        Yields their row indices. They are never part of the buffer (``n`` is unchanged), and on
        exit their weights are reset to 1, so nothing staged can leak into rows appended later.

        Examples
        --------
        >>> import torch
        >>> buffer = LabelledBuffer(n_features=1)
        >>> with buffer.staged(torch.zeros(2, 1), 1.0, 5.0) as rows:
        ...     rows.tolist(), buffer.weight[rows].tolist()
        ([0, 1], [5.0, 5.0])
        >>> len(buffer), buffer.weight[:2].tolist()
        (0, [1.0, 1.0])
        """
        k = len(X)
        self._reserve(self.n + k)
        rows = np.arange(self.n, self.n + k)
        self.X[rows] = X
        self.y[rows] = y
        self.weight[rows] = weight
        try:
            yield rows
        finally:
            self.weight[rows] = 1.0

    @property
    def labelled_X(self) -> torch.Tensor:
        return self.X[: self.n]

    @property
    def labelled_y(self) -> torch.Tensor:
        return self.y[: self.n]
