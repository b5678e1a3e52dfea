"""UCI Adult (Census Income): will a person earn more than $50K a year?"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .base import Dataset, encode_table, raw_table, require_file, resolve_data_dir

ADULT_SOURCE = "https://archive.ics.uci.edu/dataset/2/adult"
ADULT_FILES = ("adult.data", "adult.test")

# Column order from adult.names; the last one is the label.
ADULT_COLUMNS = (
    "age",
    "workclass",
    "fnlwgt",
    "education",
    "education-num",
    "marital-status",
    "occupation",
    "relationship",
    "race",
    "sex",
    "capital-gain",
    "capital-loss",
    "hours-per-week",
    "native-country",
    "income",
)
ADULT_NUMERIC = (
    "age",
    "fnlwgt",
    "education-num",
    "capital-gain",
    "capital-loss",
    "hours-per-week",
)
ADULT_CATEGORICAL = (
    "workclass",
    "education",
    "marital-status",
    "occupation",
    "relationship",
    "race",
    "sex",
    "native-country",
)
ADULT_LABEL = "income"


def _read_adult_file(path: Path) -> pd.DataFrame:
    return pd.read_csv(
        path,
        header=None,
        names=list(ADULT_COLUMNS),
        sep=",",
        skipinitialspace=True,  # values are separated by ", "
        comment="|",  # adult.test opens with the junk line "|1x3 Cross validator"
        na_filter=False,  # "?" is a category of its own; nothing else should become NaN
        skip_blank_lines=True,
    )


def load_adult(data_dir: Path | None = None) -> Dataset:
    """Load UCI Adult, ``adult.data`` followed by ``adult.test``.

    48,842 rows (32,561 + 16,281). Positive class: income ``>50K`` (11,687 rows, 23.9%; the
    test split's trailing dot in ``>50K.`` is ignored). Features, d = 108: the 6 numeric
    columns standardised, then the 8 categoricals one-hot in sorted category order, missing
    ``?`` kept as its own category ``"?"``. ``raw``: those 14 columns unencoded (``age``,
    ``sex``, ``race``... as in the file).

    Parameters
    ----------
    data_dir
        Folder holding ``adult/``; defaults to ``$PLOT_DATA_DIR``, else ``data``.
    """
    folder = resolve_data_dir(data_dir) / "adult"
    paths = [require_file(folder / file, "UCI Adult", ADULT_SOURCE) for file in ADULT_FILES]
    table = pd.concat([_read_adult_file(path) for path in paths], ignore_index=True)

    income = table[ADULT_LABEL].astype(str).str.strip().str.rstrip(".")
    unexpected = sorted(set(income.unique()) - {">50K", "<=50K"})
    if unexpected:
        raise ValueError(f"UCI Adult: unexpected income values {unexpected[:5]} in {folder}")
    y = (income == ">50K").to_numpy(dtype=np.int64)

    X, feature_names = encode_table(table, ADULT_NUMERIC, ADULT_CATEGORICAL)
    raw = raw_table(table, ADULT_NUMERIC, ADULT_CATEGORICAL)
    return Dataset(name="adult", X=X, y=y, feature_names=feature_names, raw=raw)
