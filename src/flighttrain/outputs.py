"""Writing results safely: temporary names then rename, never into an input folder.

A command's result set is written into a hidden temporary sibling of its output folder
(``.NAME.tmp-PID``) and renamed into place only when complete ([`staged_out_dir`][]):
an output folder holds one complete result set or none, and never files of an earlier
run. A folder we wrote carries a marker file ([`MARKER`][]); a non-empty folder without
it is replaced only with ``overwrite=True``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import FlightTrainError, Interrupted

#: the file that marks an output folder as written by flighttrain
MARKER = ".flighttrain-output"


def check_out_dir(
    out: str | Path, *, inputs: tuple[str | Path, ...] = (), overwrite: bool = False
) -> Path:
    """Validate an output folder without creating anything; returns its absolute path.

    Raises `FlightTrainError` when ``out`` is, or lies inside, one of ``inputs``; when it
    exists and is not a folder; or when it is a non-empty folder that flighttrain did not
    write (no [`MARKER`][]) and ``overwrite`` is false.
    """
    out = Path(out).resolve()
    for src in inputs:
        src = Path(src).resolve()
        if out == src or src in out.parents or out in src.parents:
            where = "holds" if out in src.parents else "lies inside"
            raise FlightTrainError(
                f"--out {out}: {where} the input folder {src}; tools never write into (or "
                "replace) a data folder, choose another --out"
            )
    if out.exists() and not out.is_dir():
        raise FlightTrainError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and not overwrite and not (out / MARKER).exists() and any(out.iterdir()):
        raise FlightTrainError(
            f"--out {out}: a non-empty folder that flighttrain did not write; choose another "
            "--out or pass --overwrite to replace it"
        )
    return out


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


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) for the few renames of a commit; re-raised after them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda *a: caught.append(a))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def _commit(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``, replacing (then deleting) an existing ``final``."""
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    with _sigint_deferred():
        if final.exists():
            final.rename(old)
        try:
            tmp.rename(final)
        except OSError:
            if old.exists():
                old.rename(final)
            raise
    if old.exists():
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged_out_dir(
    out: str | Path,
    *,
    inputs: tuple[str | Path, ...] = (),
    overwrite: bool = False,
    command: str = "",
) -> Iterator[Path]:
    """Write a result set atomically: yields a temporary sibling folder of ``out``.

    On normal exit the temporary folder gets the [`MARKER`][] and replaces ``out`` (an
    earlier result set there is removed, never mixed with the new one). On any exception
    the temporary folder is deleted and ``out`` is left as it was; Ctrl-C becomes
    [`flighttrain.errors.Interrupted`][] whose message says so.

    **Arguments:** `out` the output folder; `inputs` folders it must not lie in;
    `overwrite` replace a non-empty folder flighttrain did not write; `command` a label
    stored in the marker.
    """
    final = check_out_dir(out, inputs=inputs, overwrite=overwrite)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        yield tmp
        (tmp / MARKER).write_text(
            json.dumps(dict(command=command, folder=str(final))) + "\n", encoding="utf-8"
        )
    except KeyboardInterrupt:
        shutil.rmtree(tmp, ignore_errors=True)
        kept = "its earlier results are unchanged" if final.exists() else "it was not created"
        raise Interrupted(f"interrupted; nothing written to {final} ({kept})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        _commit(tmp, final)
    except KeyboardInterrupt:  # held during the renames, raised once they are done
        raise Interrupted(f"interrupted; the results in {final} are complete") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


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


def jsonable(obj):
    """``obj`` as JSON writes it: numpy and jax values as Python numbers and lists, tuples
    as lists, NaN as None, infinities as ``"inf"``/``"-inf"``, paths as strings (so that
    ``jsonable(x) == json.loads(json.dumps(jsonable(x)))``)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # jax arrays
        return jsonable(np.asarray(obj))
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, Path):
        return str(obj)
    return obj


_jsonable = jsonable  # the earlier private name


def write_json(path: Path, data) -> Path:
    """JSON with numpy/jax values converted; NaN as null, infinities as strings."""
    text = json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n"
    return _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


def write_text(path: Path, text: str) -> Path:
    return _atomic(path, lambda p: p.write_text(text, encoding="utf-8"))


#: rows formatted per string operation by `write_csv`
CSV_CHUNK_ROWS = 20_000


def write_csv(path: Path, columns: dict[str, np.ndarray], fmt: str = "%.9g") -> Path:
    """A CSV with a header row from named equal-length columns: the bytes
    `numpy.savetxt` writes (``fmt`` per value, ``,`` between, ``\\n`` after each row), with
    each chunk of `CSV_CHUNK_ROWS` rows formatted by one ``%`` operation instead of one
    per row (the design's 0.93-million-row profile: 1.75 -> 0.98 s)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    row = ",".join([fmt] * data.shape[1]) + "\n"

    def write(p):
        with open(p, "w", encoding="utf-8") as fh:
            fh.write(",".join(names) + "\n")
            for i in range(0, data.shape[0], CSV_CHUNK_ROWS):
                part = data[i : i + CSV_CHUNK_ROWS]
                fh.write((row * part.shape[0]) % tuple(part.ravel().tolist()))

    return _atomic(path, write)
