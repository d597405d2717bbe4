"""The report's view of the sim-to-real diagnosis: run it, summarise its result, and
the calibration refitted with the effect it selects."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def diagnose_available() -> bool:
    """Whether the sim-to-real diagnosis module (`flighttrain.diagnose`) is installed."""
    try:
        return importlib.util.find_spec("flighttrain.diagnose") is not None
    except (ImportError, ValueError):
        return False


def start_diagnosis(data_dir: Path, out: Path, args: Sequence[str] = ()):
    """Start ``flighttrain diagnose DATA_DIR --out OUT ARGS`` in a subprocess (runs in
    parallel with the rest of the report; its log is ``OUT/../diagnose.log``, beside the
    folder the command writes atomically); ``None`` when the module is not there."""
    if not diagnose_available():
        return None
    out.parent.mkdir(parents=True, exist_ok=True)
    log = open(out.parent / "diagnose.log", "w", encoding="utf-8")
    env = dict(os.environ, FLIGHTTRAIN_PIN="0")
    proc = subprocess.Popen(
        [sys.executable, "-m", "flighttrain.cli", "diagnose", str(data_dir), "--out", str(out),
         *args],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    handle = dict(proc=proc, log=log, out=out, t0=time.perf_counter(), t_exit=None)

    def watch():  # the subprocess's own wall time, whenever the report comes to wait
        proc.wait()
        handle["t_exit"] = time.perf_counter()

    threading.Thread(target=watch, daemon=True).start()
    return handle


#: the longest the report waits for the diagnosis after its own stages are done (s)
DIAGNOSIS_TIMEOUT_S = 900.0


def finish_diagnosis(handle, timeout_s: float = DIAGNOSIS_TIMEOUT_S) -> dict:
    """Wait for the diagnosis; its ``diagnosis.json`` summarised, or a note saying why not."""
    if handle is None:
        return dict(
            available=False,
            note="flighttrain.diagnose is not installed in this "
            "version: the report goes on without the sim-to-real diagnosis",
        )
    proc = handle["proc"]
    try:
        code = proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        code = None
    handle["log"].close()
    t_exit = handle["t_exit"] if handle["t_exit"] is not None else time.perf_counter()
    wall = t_exit - handle["t0"]
    path = handle["out"] / "diagnosis.json"
    log_path = handle["out"].parent / "diagnose.log"
    tail = log_path.read_text(encoding="utf-8", errors="replace")[-600:]
    if code != 0 or not path.exists():
        why = f"timed out after {timeout_s:g} s" if code is None else f"exited with code {code}"
        return dict(
            available=False,
            wall_s=wall,
            note=f"flighttrain diagnose {why}; the report goes on without the sim-to-real "
            "diagnosis. Log tail: " + " ".join(tail.split()),
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return dict(available=False, wall_s=wall, note=f"diagnosis.json unreadable ({exc})")
    return dict(
        available=True,
        wall_s=wall,
        verdict=data.get("verdict"),
        selected=data.get("selected", []),
        ranking=data.get("ranking", []),
        path=str(path),
        raw=data,
    )


#: the columns of the diagnosis's ranking shown on the page (those present)
RANKING_KEYS = (
    "rank",
    "effect",
    "passes",
    "z_min",
    "delta_bic",
    "score",
    "shrink_fraction",
    "heldout_rms_before_deg",
    "heldout_rms_after_deg",
)


def diagnosed_calibration(diag: dict, suspension: str, fallback=None):
    """``(Calibrated, effect)``: the k and torque factor of ``suspension`` refitted with
    the effect the diagnosis selects (its ``verdict``), or ``(None, verdict)`` when it
    selects none or reports no refitted values. A missing standard error takes the
    relative error of ``fallback`` (the base calibration)."""
    from ..transfer import Calibrated

    if not diag.get("available"):
        return None, None
    verdict = diag.get("verdict")
    ranking = diag.get("ranking") or []
    if not verdict or verdict == "none" or not isinstance(ranking, list):
        return None, verdict
    entry = next((e for e in ranking if isinstance(e, dict) and e.get("effect") == verdict), None)
    params = (entry or {}).get("parameters") or {}
    if not isinstance(params, dict):
        return None, verdict

    def get(base, rel_fallback):
        for key in (f"{base}_{suspension}", base):
            p = params.get(key)
            if isinstance(p, dict) and p.get("value") is not None:
                v = float(p["value"])
                se = p.get("stderr")
                se = float(se) if se is not None and np.isfinite(se) else rel_fallback * v
                return v, se
        return None

    rel = (0.0, 0.0)
    if fallback is not None:
        rel = (fallback.stderr[0] / fallback.k, fallback.stderr[1] / fallback.f)
    k, f = get("rayleigh_k", rel[0]), get("torque_factor", rel[1])
    if k is None or f is None:
        return None, verdict
    cov = np.diag([k[1] ** 2, f[1] ** 2])
    return (
        Calibrated(
            suspension=suspension,
            k=k[0],
            f=f[0],
            cov=cov,
            source=f"diagnosis: refit with {verdict}",
        ),
        verdict,
    )

