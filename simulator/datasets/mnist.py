"""MNIST test split (IDX files): is the handwritten digit a 5, as in the PLOT paper?"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

from .base import Dataset, require_file, resolve_data_dir

MNIST_SOURCE = "http://yann.lecun.com/exdb/mnist/"
MNIST_IMAGES_FILE = "t10k-images-idx3-ubyte.gz"
MNIST_LABELS_FILE = "t10k-labels-idx1-ubyte.gz"
IDX_IMAGES_MAGIC = 2051
IDX_LABELS_MAGIC = 2049


def _read_idx(path: Path, magic: int, n_dims: int) -> np.ndarray:
    """Read a gzip IDX file of unsigned bytes: big-endian magic, dimension sizes, then data."""
    with gzip.open(path, "rb") as stream:
        raw = stream.read()
    header = np.frombuffer(raw, dtype=">u4", count=1 + n_dims)
    if int(header[0]) != magic:
        raise ValueError(f"{path}: IDX magic number {int(header[0])}, expected {magic}")
    shape = tuple(int(size) for size in header[1:])
    data = np.frombuffer(raw, dtype=np.uint8, offset=4 * (1 + n_dims))
    if data.size != int(np.prod(shape)):
        raise ValueError(f"{path}: {data.size} data bytes, header promises shape {shape}")
    return data.reshape(shape)


def load_mnist(data_dir: Path | None = None, positive_digit: int = 5) -> Dataset:
    """Load the MNIST test split, ``mnist/t10k-{images-idx3,labels-idx1}-ubyte.gz``.

    10,000 rows. Positive class: the digit ``positive_digit`` (5 by default: 892 rows, 8.9%).
    Features, d = 784: the 28 x 28 pixels in row-major order, scaled to [0, 1] by dividing by
    255 and NOT standardised per pixel (many border pixels are constant 0).

    Parameters
    ----------
    data_dir
        Folder holding ``mnist/``; defaults to ``$PLOT_DATA_DIR``, else ``data``.
    positive_digit
        The digit labelled 1.
    """
    folder = resolve_data_dir(data_dir) / "mnist"
    images_path = require_file(folder / MNIST_IMAGES_FILE, "MNIST test images", MNIST_SOURCE)
    labels_path = require_file(folder / MNIST_LABELS_FILE, "MNIST test labels", MNIST_SOURCE)
    images = _read_idx(images_path, IDX_IMAGES_MAGIC, n_dims=3)
    digits = _read_idx(labels_path, IDX_LABELS_MAGIC, n_dims=1)
    if images.shape[0] != digits.shape[0]:
        raise ValueError(f"MNIST: {images.shape[0]} images but {digits.shape[0]} labels")

    n, height, width = images.shape
    X = np.ascontiguousarray(images.reshape(n, height * width), dtype=np.float32) / np.float32(
        255.0
    )
    y = (digits == positive_digit).astype(np.int64)
    feature_names = [f"pixel_{row}_{col}" for row in range(height) for col in range(width)]
    return Dataset(name="mnist", X=X, y=y, feature_names=feature_names)
