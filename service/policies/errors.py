"""The one error a policy raises for hyper-parameters it refuses, naming them."""

from __future__ import annotations


class ParameterError(ValueError):
    """Hyper-parameter values a policy refuses; ``fields`` are the parameters the broken rule
    involves (several for a rule across them, such as AdamW's ``lr x weight_decay <= 1``), so
    that a caller can point at the ones it set.

    Examples
    --------
    >>> error = ParameterError("l2_candidates > 1 needs weight_decay > 0", "l2_candidates",
    ...                        "weight_decay")
    >>> error.fields
    ('l2_candidates', 'weight_decay')
    >>> isinstance(error, ValueError)
    True
    """

    def __init__(self, message: str, *fields: str):
        super().__init__(message)
        self.fields = fields
