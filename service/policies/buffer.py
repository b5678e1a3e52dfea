"""The accepted-and-labelled data a policy trains on, held as growable tensors."""

from __future__ import annotations

import numpy as np
import torch


class LabelledBuffer:
    """Rows ``(x, y)`` of accepted applicants whose outcome is known, in arrival order.

    Storage doubles when full, so appending is amortised O(rows appended) and training can index
    the storage directly with no copy. Rows past ``n`` are scratch space: PLOT stages its
    pseudo-labelled points there (``stage``) so the clone trains on a view of "labelled data plus
    pseudo points" without concatenating the whole buffer every batch.

    Examples
    --------
    >>> import numpy as np
    >>> buffer = LabelledBuffer(n_features=2, capacity=2)
    >>> buffer.append(np.ones((3, 2)), np.array([1, 0, 1]))  # grows past its capacity
    >>> len(buffer), buffer.n_positive
    (3, 2)
    """

    def __init__(self, n_features: int, capacity: int = 1024):
        self.n_features = n_features
        self.n = 0
        self.n_positive = 0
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
        self.weight[self.n : self.n + k] = 1.0  # the rows may have held staged pseudo points
        self.n += k
        self.n_positive += int(y.sum().item())

    def stage(self, X: torch.Tensor, y: float, weight: torch.Tensor | float) -> np.ndarray:
        """Write temporary rows just past the labelled ones; return their row indices.

        They are not part of the buffer (``n`` is unchanged) and the next ``stage`` or
        ``append`` overwrites them.
        """
        k = len(X)
        self._reserve(self.n + k)
        self.X[self.n : self.n + k] = X
        self.y[self.n : self.n + k] = y
        self.weight[self.n : self.n + k] = weight
        return np.arange(self.n, self.n + k)

    @property
    def labelled_X(self) -> torch.Tensor:
        return self.X[: self.n]

    @property
    def labelled_y(self) -> torch.Tensor:
        return self.y[: self.n]
