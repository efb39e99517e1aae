"""Helpers of the long-recording tests: session files compared dataset by dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np


def datasets(path: Path) -> dict[str, tuple[Any, tuple[int, ...], np.ndarray, dict[str, Any]]]:
    """Every dataset of an HDF5 file: (dtype, shape, values, attributes) by name."""
    out: dict[str, tuple[Any, tuple[int, ...], np.ndarray, dict[str, Any]]] = {}

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            out[name] = (obj.dtype, obj.shape, obj[()], dict(obj.attrs))

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def group_attrs(path: Path) -> dict[str, dict[str, Any]]:
    with h5py.File(path, "r") as f:
        out = {"/": dict(f.attrs)}
        for name in f:
            out[name] = dict(f[name].attrs)
    return out


def assert_same_datasets(a: Path, b: Path, *, provenance: bool = False) -> None:
    """Same datasets (names, dtypes, shapes, bytes, attributes) and group attributes."""
    da, db = datasets(a), datasets(b)
    assert sorted(da) == sorted(db)
    for name, (dtype, shape, values, attrs) in da.items():
        dtype_b, shape_b, values_b, attrs_b = db[name]
        assert dtype == dtype_b, name
        assert shape == shape_b, name
        assert values.tobytes() == values_b.tobytes(), name
        assert attrs == attrs_b, name
    ga, gb = group_attrs(a), group_attrs(b)
    if not provenance:
        ga.pop("/"), gb.pop("/")
    assert ga.keys() == gb.keys()
    for g in ga:
        assert ga[g].keys() == gb[g].keys(), g
        for k in ga[g]:
            assert np.array_equal(np.asarray(ga[g][k]), np.asarray(gb[g][k])), (g, k)


def chunk_count(path: Path, name: str) -> int:
    """Chunks a dataset spans along its first axis."""
    with h5py.File(path, "r") as f:
        ds = f[name]
        assert ds.chunks is not None and ds.compression == "gzip" and ds.shuffle, name
        return -(-ds.shape[0] // ds.chunks[0])
