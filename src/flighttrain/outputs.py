"""Writing results safely: temporary name then rename, never into an input folder."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .errors import FlightTrainError


def prepare_out_dir(out: str | Path, *, inputs: tuple[str | Path, ...] = ()) -> Path:
    """Create ``out`` (and parents) unless it is, or lies inside, one of ``inputs``."""
    out = Path(out).resolve()
    for src in inputs:
        src = Path(src).resolve()
        if out == src or src in out.parents:
            raise FlightTrainError(
                f"--out {out}: lies inside the input folder {src}; tools never write into "
                "a data folder, choose another --out"
            )
    if out.exists() and not out.is_dir():
        raise FlightTrainError(f"--out {out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _atomic(path: Path, write) -> Path:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # jax arrays
        return _jsonable(np.asarray(obj))
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, data) -> Path:
    """JSON with numpy/jax values converted; NaN as null, infinities as strings."""
    text = json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n"
    return _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_text(path: Path, text: str) -> Path:
    return _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_csv(path: Path, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> Path:
    """A CSV with a header row from named equal-length columns."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    header = ",".join(names)

    def write(p):
        np.savetxt(p, data, delimiter=",", header=header, comments="", fmt=fmt)

    return _atomic(path, write)
