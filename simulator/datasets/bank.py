"""UCI Bank Marketing (bank-additional-full): will a client subscribe a term deposit?"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .base import Dataset, encode_table, raw_table, require_file, resolve_data_dir

BANK_SOURCE = "https://archive.ics.uci.edu/dataset/222/bank+marketing"
BANK_FILE = "bank-additional-full.csv"
BANK_NUMERIC = (
    "age",
    "campaign",
    "pdays",
    "previous",
    "emp.var.rate",
    "cons.price.idx",
    "cons.conf.idx",
    "euribor3m",
    "nr.employed",
)
BANK_CATEGORICAL = (
    "job",
    "marital",
    "education",
    "default",
    "housing",
    "loan",
    "contact",
    "month",
    "day_of_week",
    "poutcome",
)
BANK_LABEL = "y"
# Known only after the call ends, so it leaks the label (UCI advises dropping it).
BANK_LEAKY = ("duration",)


def load_bank(data_dir: Path | None = None) -> Dataset:
    """Load UCI Bank Marketing, ``bank/bank-additional-full.csv``.

    41,188 rows. Positive class: ``y == "yes"`` (4,640 rows, 11.3%). ``duration`` is dropped
    (it leaks the label). Features, d = 62: the 9 numeric columns standardised (``pdays``
    keeps its 999 = "never contacted" code as a number), then the 10 categoricals one-hot in
    sorted category order, ``"unknown"`` kept as its own category. ``raw``: those 19 columns
    unencoded (``age``, ``job``, ``marital``... as in the file; not ``duration``).

    Parameters
    ----------
    data_dir
        Folder holding ``bank/``; defaults to ``$PLOT_DATA_DIR``, else ``data``.
    """
    folder = resolve_data_dir(data_dir) / "bank"
    path = require_file(folder / BANK_FILE, "UCI Bank Marketing", BANK_SOURCE)
    table = pd.read_csv(path, sep=";", na_filter=False)

    expected = {*BANK_NUMERIC, *BANK_CATEGORICAL, *BANK_LEAKY, BANK_LABEL}
    missing_columns = sorted(expected - set(table.columns))
    if missing_columns:
        raise ValueError(f"UCI Bank Marketing: {path} lacks the columns {missing_columns}")

    answer = table[BANK_LABEL].astype(str).str.strip()
    unexpected = sorted(set(answer.unique()) - {"yes", "no"})
    if unexpected:
        raise ValueError(f"UCI Bank Marketing: unexpected y values {unexpected[:5]} in {path}")
    y = (answer == "yes").to_numpy(dtype=np.int64)

    X, feature_names = encode_table(table, BANK_NUMERIC, BANK_CATEGORICAL)
    raw = raw_table(table, BANK_NUMERIC, BANK_CATEGORICAL)
    return Dataset(name="bank", X=X, y=y, feature_names=feature_names, raw=raw)
