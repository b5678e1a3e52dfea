"""Data sets for the replay simulator: UCI Adult and Bank Marketing, MNIST, XOR, synthetic, CSV.

Real files are looked up under :func:`data_dir` (``$PLOT_DATA_DIR``, else ``data`` relative to
the current working directory), which holds ``adult/``, ``bank/`` and ``mnist/``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from .adult import load_adult
from .bank import load_bank
from .base import DATA_DIR_ENV, Dataset, data_dir, encode_table, resolve_data_dir
from .csv import load_csv
from .mnist import load_mnist
from .synthetic import load_synthetic
from .xor import XOR_CENTRES, XOR_POSITIVE, load_xor, xor_cluster_ids

DATASET_NAMES: tuple[str, ...] = ("adult", "bank", "mnist", "xor", "synthetic")
CSV_PREFIX = "csv:"

__all__ = [
    "CSV_PREFIX",
    "DATASET_NAMES",
    "DATA_DIR_ENV",
    "XOR_CENTRES",
    "XOR_POSITIVE",
    "Dataset",
    "data_dir",
    "encode_table",
    "load_adult",
    "load_bank",
    "load_csv",
    "load_dataset",
    "load_mnist",
    "load_synthetic",
    "load_xor",
    "xor_cluster_ids",
]


def load_dataset(
    spec: str,
    *,
    data_dir: Path | None = None,
    label: str | None = None,
    positive: str | None = None,
    drop: Sequence[str] = (),
    seed: int = 0,
) -> Dataset:
    """Load a data set by name, or any CSV file as ``csv:PATH``.

    Parameters
    ----------
    spec
        One of ``DATASET_NAMES`` or ``"csv:PATH"`` (PATH absolute or relative to the current
        working directory, not to the data folder).
    data_dir
        Folder holding ``adult/``, ``bank/``, ``mnist/``; defaults to ``$PLOT_DATA_DIR``, else
        ``data``. Unused by the generated sets and by csv.
    label, positive
        csv only, required there: the label column and its positive value.
    drop
        csv only: columns to leave out of the features.
    seed
        Seed of the generated sets (xor, synthetic); the real files are deterministic.

    Raises
    ------
    ValueError
        Unknown spec, csv options missing, or csv options given for a named set.
    FileNotFoundError
        A data file is missing (the message says where to get it).
    """
    if spec.startswith(CSV_PREFIX):
        path = spec[len(CSV_PREFIX) :].strip()
        if not path:
            raise ValueError(f"{spec!r}: give the file after the prefix, as csv:PATH")
        if label is None:
            raise ValueError(f"{spec!r}: the csv option 'label' (the label column) is required")
        if positive is None:
            raise ValueError(
                f"{spec!r}: the csv option 'positive' (the label value of class 1) is required"
            )
        return load_csv(path, label=label, positive=positive, drop=drop)

    if spec not in DATASET_NAMES:
        valid = ", ".join([*DATASET_NAMES, "csv:PATH"])
        raise ValueError(f"unknown data set {spec!r}; valid: {valid}")
    if label is not None or positive is not None or drop:
        raise ValueError(f"label, positive and drop apply to csv:PATH only, not to {spec!r}")

    if spec == "xor":
        return load_xor(seed=seed)
    if spec == "synthetic":
        return load_synthetic(seed=seed)
    folder = resolve_data_dir(data_dir)
    if spec == "adult":
        return load_adult(folder)
    if spec == "bank":
        return load_bank(folder)
    return load_mnist(folder)
