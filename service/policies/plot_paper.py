"""PLOT at the authors' published settings, kept as a named preset beside the default."""

from __future__ import annotations

from service.policies.plot import PLOT


class PaperPLOT(PLOT):
    """:class:`~service.policies.plot.PLOT` with the paper's and the authors' code's settings.

    ``epsilon = 0.1``, ``W = 1``, ``R = inf``, a clone of 8x the base steps (800, the authors'
    ``pseudo_steps_multiplier``; ``clone_steps=None``), no margin, no weight decay, and the clone
    deciding the whole batch (Algorithm 1). Every parameter can still be set; only the defaults
    differ from ``plot``. It is the policy that ``plot`` was before the study of docs/RESULTS.md
    changed its defaults, and
    decides bit for bit as that one did.

    Examples
    --------
    >>> policy = PaperPLOT(n_features=3)
    >>> policy.clone_steps, policy.margin, policy.weight_decay  # None: 8x steps, as the authors
    (None, None, 0.0)
    """

    def __init__(
        self,
        n_features: int,
        epsilon: float = 0.1,
        weight: float = 1.0,
        radius: float | None = None,
        clone_steps: int | None = None,
        decide_with: str = "clone",
        margin: float | None = None,
        clone_weight_decay: float | None = None,
        weight_schedule: str = "constant",
        tau: float = 0.5,
        delta: float = 0.1,
        hidden: int = 40,
        lr: float = 0.01,
        steps: int = 100,
        batch_size: int = 32,
        seed: int = 0,
        weight_decay: float = 0.0,
    ):
        super().__init__(
            n_features,
            epsilon=epsilon,
            weight=weight,
            radius=radius,
            clone_steps=clone_steps,
            decide_with=decide_with,
            margin=margin,
            screen_weight_decay=None,
            clone_weight_decay=clone_weight_decay,
            weight_schedule=weight_schedule,
            tau=tau,
            delta=delta,
            hidden=hidden,
            lr=lr,
            steps=steps,
            batch_size=batch_size,
            seed=seed,
            weight_decay=weight_decay,
            optimizer="adam",
        )
