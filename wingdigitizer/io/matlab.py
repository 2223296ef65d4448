"""Read MATLAB .mat files into plain Python values (for DLTdv8 and easyWand files).

MATLAB 7.3 files are HDF5 (read with h5py); older ones (v5-v7) are read with
``scipy.io.loadmat``. Either way a variable becomes:

- a struct: ``dict`` of its fields;
- a numeric or logical array: ``ndarray`` in MATLAB's shape (HDF5 stores the
  dimensions reversed; they are put back);
- a char array: ``str``;
- a cell array: ``list`` of its elements in MATLAB's (column-major) order;
- a sparse matrix: ``scipy.sparse.csc_matrix``;
- an empty array: an empty ``ndarray``;
- a MATLAB object (class instances, function handles): ``None``.

It reads only; it does not write .mat files.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["load_mat"]

_NUMERIC = {
    "double",
    "single",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "logical",
}


def _cls(obj) -> str:
    c = obj.attrs.get("MATLAB_class", b"")
    return c.decode() if isinstance(c, bytes) else str(c)


def _h5_value(f, obj) -> Any:
    import h5py
    import scipy.sparse

    cls = _cls(obj)
    if isinstance(obj, h5py.Group):
        if "MATLAB_sparse" in obj.attrs:
            nrows = int(obj.attrs["MATLAB_sparse"])
            jc = np.asarray(obj["jc"][()]).ravel().astype(np.int64)
            ncols = len(jc) - 1
            if "data" in obj and "ir" in obj:
                data = np.asarray(obj["data"][()]).ravel().astype(float)
                ir = np.asarray(obj["ir"][()]).ravel().astype(np.int64)
            else:
                data, ir = np.zeros(0), np.zeros(0, np.int64)
            return scipy.sparse.csc_matrix((data, ir, jc), shape=(nrows, ncols))
        if cls and cls != "struct":
            return None  # an object
        return {k: _h5_value(f, obj[k]) for k in obj.keys() if not k.startswith("#")}
    # a dataset
    if obj.attrs.get("MATLAB_empty", 0):
        return "" if cls == "char" else np.zeros((0, 0))
    data = obj[()]
    if obj.dtype == h5py.ref_dtype or (obj.dtype.kind == "O"):
        arr = np.asarray(data)
        out = [_h5_value(f, f[ref]) for ref in arr.T.ravel(order="F")]
        return out if cls in ("cell", "") else None
    if cls == "char":
        codes = np.asarray(data).T  # MATLAB shape
        codes = np.atleast_2d(codes)
        rows = ["".join(chr(int(c)) for c in row) for row in codes]
        return rows[0] if len(rows) == 1 else rows
    if cls in _NUMERIC or not cls:
        arr = np.asarray(data)
        if arr.dtype.names and {"real", "imag"} <= set(arr.dtype.names):
            arr = arr["real"] + 1j * arr["imag"]
        return arr.T if arr.ndim >= 2 else arr
    return None  # objects (function handles, class instances)


def _scipy_value(v) -> Any:
    import scipy.sparse

    if isinstance(v, dict):
        return {k: _scipy_value(x) for k, x in v.items() if not k.startswith("__")}
    if scipy.sparse.issparse(v):
        return scipy.sparse.csc_matrix(v)
    if isinstance(v, str):
        return v
    if isinstance(v, np.ndarray):
        if v.dtype.kind == "O":
            return [_scipy_value(x) for x in v.ravel(order="F")]
        if v.dtype.kind in "US":
            return "".join(v.ravel().tolist()) if v.size else ""
        return v
    if isinstance(v, list):
        return [_scipy_value(x) for x in v]
    if isinstance(v, int | float | bool | np.generic):
        return np.asarray(v)
    return None


def load_mat(path: str | os.PathLike) -> dict[str, Any]:
    """The variables of a .mat file (any version) as plain values (see the module docstring).

    Raises
    ------
    InputError
        The file is missing or is not a MATLAB file.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=path)
    import h5py

    if h5py.is_hdf5(path):  # MATLAB 7.3: HDF5 behind a 512-byte text header
        try:
            with h5py.File(path, "r") as f:
                return {k: _h5_value(f, f[k]) for k in f.keys() if not k.startswith("#")}
        except (OSError, KeyError, ValueError) as e:
            raise InputError(f"cannot read this MATLAB 7.3 (HDF5) file: {e}", path=path) from None
    import scipy.io

    try:
        raw = scipy.io.loadmat(path, simplify_cells=True)
    except (ValueError, TypeError, NotImplementedError, OSError) as e:
        raise InputError(f"not a MATLAB .mat file ({e})", path=path) from None
    return {k: _scipy_value(v) for k, v in raw.items() if not k.startswith("__")}
