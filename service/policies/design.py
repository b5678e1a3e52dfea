"""The ridge design of a network's hidden features over the labelled rows.

Neural-LinUCB's bonus is the width it gives an applicant; PLOT's ``margin_count="leverage"``
turns the same width into a count of the labels like the applicant.
"""

from __future__ import annotations

import torch

from service.policies.network import MLP


class HiddenDesign:
    """``A = lam I + sum_i phi(x_i) phi(x_i)^T``, ``phi(x) = [relu(W1^T x + b1), 1]``.

    Each labelled row enters ``A`` when its label arrives, with the features of the network at
    that moment (Xu et al. 2020, "shallow exploration"), so an update costs one batch and
    ``A`` has ``(hidden + 1)^2`` numbers whatever the number of labels.

    Parameters
    ----------
    hidden
        The network's hidden units; ``A`` is ``(hidden + 1) x (hidden + 1)``.
    lam
        The ridge term.

    Examples
    --------
    >>> import numpy as np
    >>> net = MLP(n_features=2, hidden=3, rng=np.random.default_rng(0))
    >>> design = HiddenDesign(hidden=3)
    >>> X = torch.ones(50, 2)
    >>> design.add(net, X)  # 50 labels at one point: the count there is 50
    >>> round(float(design.degrees_of_freedom() / design.leverage(net, X[:1])[0]), 6)
    50.0
    >>> ridged = HiddenDesign(hidden=3, lam=2.0)
    >>> ridged.add(net, X)  # the same with a ridge of 2
    >>> round(float(ridged.degrees_of_freedom() / ridged.leverage(net, X[:1])[0]), 6)
    50.0
    """

    def __init__(self, hidden: int, lam: float = 1.0):
        self.lam = lam
        self.matrix = lam * torch.eye(hidden + 1, dtype=torch.float64)

    @staticmethod
    def features(network: MLP, X: torch.Tensor) -> torch.Tensor:
        """``phi(x)`` for each row, in float64: the hidden features and a constant."""
        hidden = network.hidden_features(X).double()
        return torch.cat([hidden, torch.ones(len(X), 1, dtype=torch.float64)], dim=1)

    def add(self, network: MLP, X: torch.Tensor) -> None:
        """Add labelled rows, at ``network``'s current weights."""
        phi = self.features(network, X)
        self.matrix += phi.T @ phi

    def leverage(self, network: MLP, X: torch.Tensor) -> torch.Tensor:
        """``phi(x)^T A^-1 phi(x)`` for each row: the squared width of LinUCB's bonus."""
        phi = self.features(network, X)
        solved: torch.Tensor = torch.linalg.solve(self.matrix, phi.T).T  # A^-1 phi, by row
        return (phi * solved).sum(1)

    def state(self) -> torch.Tensor:
        """A copy of ``A``, for a checkpoint."""
        return self.matrix.clone()

    def load(self, matrix: torch.Tensor) -> None:
        """Restore ``A`` from :meth:`state`."""
        self.matrix.copy_(matrix)

    def degrees_of_freedom(self) -> torch.Tensor:
        """``tr(A^-1 (A - lam I)) = dim - lam tr(A^-1)``: the sum of the labelled rows'
        leverages (at the weights they entered with), so ``n`` times their mean."""
        inverse: torch.Tensor = torch.linalg.inv(self.matrix)
        return len(self.matrix) - self.lam * inverse.trace()
