"""Tests of simulator.datasets: the real loaders on the shared files, the generated sets, csv."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from shared_data import SHARED, needs_shared

from simulator.datasets import (
    DATASET_NAMES,
    XOR_CENTRES,
    XOR_POSITIVE,
    Dataset,
    data_dir,
    load_dataset,
    xor_cluster_ids,
)

# Counts checked independently with grep/awk/od on the raw files.
ADULT_ROWS, ADULT_POSITIVES, ADULT_FEATURES = 48_842, 11_687, 108
BANK_ROWS, BANK_POSITIVES, BANK_FEATURES = 41_188, 4_640, 62
MNIST_ROWS, MNIST_FIVES, MNIST_FEATURES = 10_000, 892, 784


@pytest.fixture(scope="module")
def adult() -> Dataset:
    return load_dataset("adult", data_dir=SHARED)


@pytest.fixture(scope="module")
def bank() -> Dataset:
    return load_dataset("bank", data_dir=SHARED)


@pytest.fixture(scope="module")
def mnist() -> Dataset:
    return load_dataset("mnist", data_dir=SHARED)


def _assert_well_formed(dataset: Dataset, rows: int, features: int) -> None:
    assert dataset.X.shape == (rows, features)
    assert dataset.X.dtype == np.float32
    assert dataset.X.flags.c_contiguous
    assert np.isfinite(dataset.X).all()
    assert dataset.y.shape == (rows,)
    assert dataset.y.dtype == np.int64
    assert set(np.unique(dataset.y).tolist()) <= {0, 1}
    assert len(dataset.feature_names) == features
    assert len(set(dataset.feature_names)) == features


def _one_hot_groups(feature_names: list[str]) -> dict[str, list[int]]:
    groups: dict[str, list[int]] = defaultdict(list)
    for index, name in enumerate(feature_names):
        if "=" in name:
            groups[name.split("=", 1)[0]].append(index)
    return groups


def _assert_one_hot(dataset: Dataset, expected_groups: set[str]) -> None:
    groups = _one_hot_groups(dataset.feature_names)
    assert set(groups) == expected_groups
    for column, indices in groups.items():
        block = dataset.X[:, indices]
        assert set(np.unique(block).tolist()) <= {0.0, 1.0}, column
        np.testing.assert_array_equal(block.sum(axis=1), 1.0, err_msg=column)
        values = [dataset.feature_names[i].split("=", 1)[1] for i in indices]
        assert values == sorted(values), column


def _assert_standardised(dataset: Dataset, columns: list[str]) -> None:
    for column in columns:
        values = dataset.X[:, dataset.feature_names.index(column)].astype(np.float64)
        assert abs(values.mean()) < 1e-5, column
        assert abs(values.std() - 1.0) < 1e-5, column


@needs_shared
def test_adult_parses_both_splits(adult: Dataset) -> None:
    _assert_well_formed(adult, ADULT_ROWS, ADULT_FEATURES)
    assert adult.name == "adult"
    assert int(adult.y.sum()) == ADULT_POSITIVES
    assert adult.mu is None
    numerics = ["age", "fnlwgt", "education-num", "capital-gain", "capital-loss"]
    assert adult.feature_names[:6] == [*numerics, "hours-per-week"]
    _assert_standardised(adult, adult.feature_names[:6])
    _assert_one_hot(
        adult,
        {
            "workclass",
            "education",
            "marital-status",
            "occupation",
            "relationship",
            "race",
            "sex",
            "native-country",
        },
    )
    # "?" stays a category of its own, and no label leaks into the features.
    assert "workclass=?" in adult.feature_names
    assert not any(name.startswith("income") for name in adult.feature_names)
    # The first row of adult.data: Bachelors, male, <=50K.
    first = dict(zip(adult.feature_names, adult.X[0], strict=True))
    assert first["education=Bachelors"] == 1.0
    assert first["sex=Male"] == 1.0
    assert adult.y[0] == 0


@needs_shared
def test_bank_parses_and_drops_duration(bank: Dataset) -> None:
    _assert_well_formed(bank, BANK_ROWS, BANK_FEATURES)
    assert int(bank.y.sum()) == BANK_POSITIVES
    assert "duration" not in bank.feature_names
    assert not any(name.startswith("y=") or name == "y" for name in bank.feature_names)
    _assert_standardised(bank, ["age", "campaign", "euribor3m", "nr.employed"])
    _assert_one_hot(
        bank,
        {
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
        },
    )


@needs_shared
def test_mnist_parses_idx(mnist: Dataset) -> None:
    _assert_well_formed(mnist, MNIST_ROWS, MNIST_FEATURES)
    assert int(mnist.y.sum()) == MNIST_FIVES
    assert mnist.X.min() == 0.0
    assert mnist.X.max() == 1.0
    # Pixels are scaled, not standardised: the corner pixel is always 0.
    assert mnist.feature_names[0] == "pixel_0_0"
    assert not mnist.X[:, 0].any()


def test_xor_clusters_and_labels() -> None:
    xor = load_dataset("xor", seed=3)
    _assert_well_formed(xor, 4000, 2)
    clusters = xor_cluster_ids(1000)
    np.testing.assert_array_equal(clusters, np.repeat(np.arange(4), 1000))
    for cluster, centre in enumerate(XOR_CENTRES):
        rows = slice(cluster * 1000, (cluster + 1) * 1000)
        np.testing.assert_allclose(xor.X[rows].mean(axis=0), centre, atol=0.1)
        np.testing.assert_allclose(xor.X[rows].var(axis=0), 0.5, atol=0.08)
        expected = 1 if cluster in XOR_POSITIVE else 0
        assert (xor.y[rows] == expected).all()
    assert [XOR_CENTRES[i] for i in XOR_POSITIVE] == [(0.0, 0.0), (5.0, 5.0)]
    assert xor.mu is not None and xor.mu.dtype == np.float64
    np.testing.assert_array_equal(xor.mu, xor.y.astype(np.float64))


def test_xor_is_seeded() -> None:
    first, again, other = (load_dataset("xor", seed=s).X for s in (7, 7, 8))
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)


def test_synthetic_is_realizable() -> None:
    synthetic = load_dataset("synthetic", seed=0)
    _assert_well_formed(synthetic, 20_000, 10)
    mu = synthetic.mu
    assert mu is not None and mu.dtype == np.float64
    assert ((mu > 0.0) & (mu < 1.0)).all()
    assert abs(synthetic.y.mean() - mu.mean()) < 0.02
    assert abs((mu > 0.5).mean() - 0.4) < 0.02
    np.testing.assert_allclose(synthetic.X.mean(axis=0), 0.0, atol=0.05)
    np.testing.assert_allclose(synthetic.X.std(axis=0), 1.0, atol=0.05)


def test_synthetic_is_seeded() -> None:
    first, again, other = (load_dataset("synthetic", seed=s) for s in (5, 5, 6))
    np.testing.assert_array_equal(first.X, again.X)
    np.testing.assert_array_equal(first.y, again.y)
    np.testing.assert_array_equal(first.mu, again.mu)
    assert not np.array_equal(first.mu, other.mu)


@pytest.fixture
def small_csv(tmp_path: Path) -> Path:
    path = tmp_path / "loans.csv"
    path.write_text(
        "income;city;note;approved\n"
        "10;paris;a;yes\n"
        "20;lyon;b;no\n"
        ";paris;c; yes\n"
        "30;;d;no\n"
        "40;lyon;e;no\n"
    )
    return path


def test_csv_loads_encodes_and_drops(small_csv: Path) -> None:
    loaded = load_dataset(f"csv:{small_csv}", label="approved", positive="yes", drop=["note"])
    assert loaded.name == f"csv:{small_csv}"
    assert loaded.feature_names == ["income", "city=lyon", "city=missing", "city=paris"]
    _assert_well_formed(loaded, 5, 4)
    np.testing.assert_array_equal(loaded.y, [1, 0, 1, 0, 0])
    income = loaded.X[:, 0].astype(np.float64)
    assert abs(income.mean()) < 1e-6
    assert abs(income[2]) < 1e-6  # missing -> the mean, 0 after standardising
    known = np.array([10.0, 20.0, 25.0, 30.0, 40.0])
    np.testing.assert_allclose(income, (known - known.mean()) / known.std(), rtol=1e-6)
    city = [[0, 0, 1], [1, 0, 0], [0, 0, 1], [0, 1, 0], [1, 0, 0]]
    np.testing.assert_array_equal(loaded.X[:, 1:], city)


def test_csv_comma_separated_without_drop(tmp_path: Path) -> None:
    path = tmp_path / "plain.csv"
    path.write_text("a,b,label\n1,x,1\n3,y,0\n3,y,1\n1,x,0\n")
    loaded = load_dataset(f"csv:{path}", label="label", positive="1")
    assert loaded.feature_names == ["a", "b=x", "b=y"]
    np.testing.assert_array_equal(loaded.y, [1, 0, 1, 0])
    np.testing.assert_allclose(loaded.X[:, 0], [-1.0, 1.0, 1.0, -1.0])


def test_csv_errors(small_csv: Path) -> None:
    spec = f"csv:{small_csv}"
    with pytest.raises(ValueError, match=r"'target'.*approved"):
        load_dataset(spec, label="target", positive="yes")
    with pytest.raises(ValueError, match="'nope'"):
        load_dataset(spec, label="approved", positive="yes", drop=["nope"])
    with pytest.raises(ValueError, match="positive"):
        load_dataset(spec, label="approved")
    with pytest.raises(ValueError, match="label"):
        load_dataset(spec, positive="yes")
    with pytest.raises(FileNotFoundError, match=r"absent\.csv"):
        load_dataset(f"csv:{small_csv.parent / 'absent.csv'}", label="approved", positive="yes")


def test_csv_leaves_out_rows_without_a_label_and_refuses_a_positive_that_matches_none(
    tmp_path: Path,
) -> None:
    path = tmp_path / "book.csv"
    path.write_text("income,status\n1,good\n9,\n2,bad\n3,good\n")
    with pytest.warns(UserWarning, match="1 of 4 rows have no 'status' value"):
        loaded = load_dataset(f"csv:{path}", label="status", positive="good")
    np.testing.assert_array_equal(loaded.y, [1, 0, 1])
    # Standardised over the labelled rows only: the unlabelled 9 is in no statistic.
    kept = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(loaded.X[:, 0], (kept - kept.mean()) / kept.std(), rtol=1e-6)
    with (
        pytest.warns(UserWarning),
        pytest.raises(ValueError, match=r"'Good' matches no row.*'bad', 'good'"),
    ):
        load_dataset(f"csv:{path}", label="status", positive="Good")
    one_class = tmp_path / "one_class.csv"
    one_class.write_text("income,status\n1,good\n2,good\n")
    with pytest.raises(ValueError, match="matches every row"):
        load_dataset(f"csv:{one_class}", label="status", positive="good")


def test_csv_reads_tabs_and_latin1_and_takes_infinity_as_missing(tmp_path: Path) -> None:
    path = tmp_path / "export.csv"
    rows = ["ville\trevenu\tok", "Béziers\t10\toui", "Lyon\tinf\tnon", "Lyon\t30\toui"]
    path.write_bytes("\n".join([*rows, "Béziers\t20\tnon", ""]).encode("latin-1"))
    loaded = load_dataset(f"csv:{path}", label="ok", positive="oui")
    assert loaded.feature_names == ["revenu", "ville=Béziers", "ville=Lyon"]
    np.testing.assert_array_equal(loaded.y, [1, 0, 1, 0])
    # The infinity is missing: the mean of 10, 30 and 20, so 0 once standardised.
    np.testing.assert_allclose(loaded.X[:, 0], [-np.sqrt(2), 0.0, np.sqrt(2), 0.0], rtol=1e-6)


def test_csv_caps_the_categories_of_an_identifier_or_free_text_column(tmp_path: Path) -> None:
    # 40 loan ids seen once, 34 purposes seen twice each and one seen four times: the ids
    # all share "(other)", the purposes keep the 32 most frequent (ties in sorted order).
    purposes = ["car"] * 4 + [f"p{k:02d}" for k in range(34) for _ in range(2)]
    rows = [f"id{k},{purpose},{k % 2}" for k, purpose in enumerate(purposes[:40])]
    rows += [f"id{k},{purpose},{k % 2}" for k, purpose in enumerate(purposes[40:], start=40)]
    path = tmp_path / "ids.csv"
    path.write_text("loan_id,purpose,paid\n" + "\n".join(rows) + "\n")
    loaded = load_dataset(f"csv:{path}", label="paid", positive="1")
    assert [name for name in loaded.feature_names if name.startswith("loan_id")] == [
        "loan_id=(other)"
    ]
    kept = [name for name in loaded.feature_names if name.startswith("purpose=")]
    assert kept == ["purpose=(other)", "purpose=car"] + [f"purpose=p{k:02d}" for k in range(31)]
    other = loaded.feature_names.index("purpose=(other)")
    assert loaded.X[:, other].sum() == 6  # p31, p32 and p33, twice each


def test_unknown_spec_lists_names() -> None:
    with pytest.raises(ValueError, match="adult, bank, mnist, xor, synthetic, csv:PATH"):
        load_dataset("iris")
    with pytest.raises(ValueError, match="csv:PATH only"):
        load_dataset("xor", label="y")
    assert DATASET_NAMES == ("adult", "bank", "mnist", "xor", "synthetic")


@pytest.mark.parametrize(
    ("spec", "file", "source"),
    [
        ("adult", "adult.data", "archive.ics.uci.edu/dataset/2/adult"),
        ("bank", "bank-additional-full.csv", "archive.ics.uci.edu/dataset/222/bank+marketing"),
        ("mnist", "t10k-images-idx3-ubyte.gz", "yann.lecun.com/exdb/mnist"),
    ],
)
def test_missing_file_says_where_to_get_it(
    tmp_path: Path, spec: str, file: str, source: str
) -> None:
    with pytest.raises(FileNotFoundError) as caught:
        load_dataset(spec, data_dir=tmp_path)
    message = str(caught.value)
    assert str(tmp_path / spec / file) in message
    assert source in message
    assert "PLOT_DATA_DIR" in message


def test_data_dir_reads_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PLOT_DATA_DIR", str(tmp_path))
    assert data_dir() == tmp_path
    with pytest.raises(FileNotFoundError, match=r"adult\.data"):
        load_dataset("adult")
    monkeypatch.delenv("PLOT_DATA_DIR")
    assert data_dir() == Path("data")


def test_csv_reads_numbers_as_exports_decorate_them(tmp_path: Path) -> None:
    """A rate written "13.5%", an amount "$1,200" (quoted where "," separates), "?" or "-" for
    missing: numbers, standardised; a decimal comma in a ";" file; "36 months" stays text."""
    path = tmp_path / "lending.csv"
    path.write_text(
        "int_rate,amount,term,paid\n"
        '10%," $1,000 ",36 months,1\n'
        '20%,"$3,000",60 months,0\n'
        "?,-,36 months,1\n"
        '30%,"2,000.0",60 months,0\n'
    )
    loaded = load_dataset(f"csv:{path}", label="paid", positive="1")
    assert loaded.feature_names == ["int_rate", "amount", "term=36 months", "term=60 months"]
    rate, amount = loaded.X[:, 0], loaded.X[:, 1]
    known = np.array([10.0, 20.0, 20.0, 30.0])  # the missing rate is the mean, 20
    np.testing.assert_allclose(rate, (known - known.mean()) / known.std(), rtol=1e-6)
    np.testing.assert_allclose(amount, [-np.sqrt(2), np.sqrt(2), 0.0, 0.0], rtol=1e-6)

    european = tmp_path / "export.csv"
    european.write_text("revenu;taux;ok\n1.000,5;2,5;oui\n3.000,5;7,5;non\n2.000,5;5;oui\n")
    loaded = load_dataset(f"csv:{european}", label="ok", positive="oui")
    assert loaded.feature_names == ["revenu", "taux"]
    np.testing.assert_allclose(loaded.X[:, 0], loaded.X[:, 1], rtol=1e-6)  # both 1, 3, 2 apart
    np.testing.assert_allclose(loaded.X[:, 0], [-np.sqrt(1.5), np.sqrt(1.5), 0.0], rtol=1e-6)

    signs = tmp_path / "signs.csv"  # each row's two columns are the same number, written two ways
    signs.write_text(
        "a,b,paid\n"
        '"-$1,200","(1,200)",1\n'
        "€3,£3,0\n"
        '12 %," 12 ",1\n'
        '"-1,000,000.5",-1000000.5,0\n'
        '"  ",?,1\n'
        '"1,200 %",1200,0\n'
        "€3,£3,1\n"
    )
    loaded = load_dataset(f"csv:{signs}", label="paid", positive="1")
    assert loaded.feature_names == ["a", "b"]
    np.testing.assert_array_equal(loaded.X[:, 0], loaded.X[:, 1])
    assert loaded.X[4, 0] == 0.0 and len(np.unique(loaded.X[:, 0])) == 6  # blank: the mean
    assert loaded.X[1, 0] == loaded.X[6, 0]  # a value seen twice

    mixed = tmp_path / "mixed.csv"
    mixed.write_text("grade,paid\n10%,1\nA,0\n10%,1\nA,0\n")  # "A" is no number: text
    assert load_dataset(f"csv:{mixed}", label="paid", positive="1").feature_names == [
        "grade=10%",
        "grade=A",
    ]


def test_csv_reads_dates_as_days_where_their_order_is_known_and_warns_of_the_others(
    tmp_path: Path,
) -> None:
    """An application date written year first is a number, days (a time of day a fraction of
    one), standardised, its order kept, years 1-9999 alike; so is one written day first or
    month first where a part above 12 tells which; a day that does not exist, two separators
    in one date, or no date at all leave a column text; so do dates no part tells apart, or
    with a two-digit year, with a warning quoting one of their dates."""
    path = tmp_path / "book.csv"
    path.write_text(
        "applied,ends,opened,odd,blank,signed,day_first,month_first,either,paid\n"
        "2021-01-01,9999-12-31,2021-02-28,2021-01/05,?,?,01.02.2021,02-01-2021,01/02/2021,1\n"
        "2021/01/03,2030-01-01,2021-02-30,2021-01/05,?,04/03/2021,25.12.2020,12-25-2020,"
        "2/1/2021,0\n"
        "2021-01-02T12:00:00.000,9999-12-31,2021-02-28,2021-01/06,-,03/04/21,?,?,?,1\n"
        "?,2030-01-01,2021-03-01,2021-01/06,?,25.12.2021,1.1.2021 12:00,1-1-2021,1/1/2021,0\n"
    )
    with pytest.warns(UserWarning, match="looks like dates") as warned:
        loaded = load_dataset(f"csv:{path}", label="paid", positive="1")
    warned_of = sorted(str(w.message).split("'")[1] for w in warned if "dates" in str(w.message))
    assert warned_of == ["either", "signed"]
    assert "'04/03/2021'" in next(str(w.message) for w in warned if "'signed'" in str(w.message))
    assert loaded.feature_names[:4] == ["applied", "ends", "day_first", "month_first"]
    for text in ("opened", "odd", "blank", "signed", "either"):
        assert any(name.startswith(f"{text}=") for name in loaded.feature_names), text
    known = np.array([0.0, 2.0, 1.5, 7 / 6])  # days after the first; missing: the mean
    np.testing.assert_allclose(loaded.X[:, 0], (known - known.mean()) / known.std(), rtol=1e-5)
    np.testing.assert_allclose(loaded.X[:, 1], [1, -1, 1, -1], rtol=1e-6)  # two dates, standardised
    # 2021-02-01, 2020-12-25, missing (the mean), 2021-01-01 (at noon, day first): days after
    # 2020-12-25, both orders read alike
    for column, noon in ((2, 0.5), (3, 0.0)):
        known = np.array([38.0, 0.0, 0.0, 7.0 + noon])
        known[2] = known[[0, 1, 3]].mean()
        np.testing.assert_allclose(
            loaded.X[:, column], (known - known.mean()) / known.std(), rtol=1e-5
        )
