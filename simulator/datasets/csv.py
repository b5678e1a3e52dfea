"""Any CSV file with a binary label column."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from pandas.api.types import is_numeric_dtype

from .base import Dataset, encode_table

CSV_MISSING_CATEGORY = "missing"


def load_csv(
    path: Path | str,
    *,
    label: str,
    positive: str,
    drop: Sequence[str] = (),
) -> Dataset:
    """Load a CSV file (``,`` or ``;`` separated, sniffed) with a header row.

    Rows: all of the file's. Positive class: rows whose ``label`` value, as text and stripped,
    equals ``positive``. Features: every other column not in ``drop``; columns of a numeric
    dtype are standardised (missing -> the column mean, i.e. 0), all others are categorical,
    one-hot in sorted category order (missing -> category ``"missing"``). Numerics come first.

    Parameters
    ----------
    path
        The file, absolute or relative to the current working directory.
    label
        The label column.
    positive
        The label value of the positive class (compared as stripped text).
    drop
        Columns to leave out of the features.

    Returns
    -------
    dataset
        Named ``"csv:<path>"``.

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    ValueError
        If ``label`` or a ``drop`` column is not in the file, or no feature column remains.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"CSV file not found: {path} (resolved: {path.resolve()})")
    # The label is read as text so "1" stays "1" (not 1.0 in a column with missing values).
    table = pd.read_csv(path, sep=None, engine="python", dtype={label: str})
    columns = [str(column) for column in table.columns]
    table.columns = columns

    if label not in columns:
        raise ValueError(f"label column {label!r} is not in {path}; columns: {columns}")
    unknown = [column for column in drop if column not in columns]
    if unknown:
        raise ValueError(f"drop column(s) {unknown} not in {path}; columns: {columns}")

    left_out = {label, *drop}
    features = [column for column in columns if column not in left_out]
    if not features:
        raise ValueError(f"{path}: no feature columns left after removing {sorted(left_out)}")
    numeric = [column for column in features if is_numeric_dtype(table[column])]
    categorical = [column for column in features if column not in numeric]

    label_text = table[label].astype(str).str.strip()
    y = (label_text == str(positive).strip()).to_numpy(dtype=np.int64)
    X, feature_names = encode_table(
        table, numeric, categorical, missing_category=CSV_MISSING_CATEGORY
    )
    return Dataset(name=f"csv:{path}", X=X, y=y, feature_names=feature_names)
