"""The report's worker process and the jobs it runs beside the report's own stages.

`Worker` is one spawned process (JAX does not survive a fork); `DiagnosisJob` (the
diagnosis: `flighttrain.pipeline.diagnosis_stage`) and `DesignJob` (a ``--run-design``:
`flighttrain.design.run_request`) queue their work on it, the diagnosis first, and each
waits for its own result: the diagnosis's comes back as diagnosis.json's content (a
`DiagnosisView`, or a note saying why there is none: the report goes on), a design's as
its wall time once its folder is written (a failure fails the report, naming the
request). In-process code, never the command line.
"""

from __future__ import annotations

import time
from pathlib import Path

from .errors import FlightTrainError
from .report.diagnosis_view import DiagnosisView

#: the longest the report waits for the diagnosis after its own stages are done (s)
DIAGNOSIS_TIMEOUT_S = 900.0
#: the longest the report waits for each ``--run-design`` once it asks for it, after the
#: diagnosis (s)
DESIGN_TIMEOUT_S = 900.0


def _diagnosis_worker(dataset, options, out: str) -> tuple[dict, float]:
    """The worker process's job: `flighttrain.pipeline.diagnosis_stage` with ``options``
    (a `flighttrain.pipeline.DiagnosisOptions`), its payload and wall time (s)."""
    from .pipeline import configure_process, diagnosis_stage

    t0 = time.perf_counter()
    configure_process()
    outcome = diagnosis_stage(dataset, options, Path(out))
    return outcome.payload, time.perf_counter() - t0


def _design_worker(request, out: str) -> float:
    """The worker process's job: `flighttrain.design.run_request`, its wall time (s)."""
    from .design.request import run_request
    from .pipeline import configure_process

    t0 = time.perf_counter()
    configure_process()
    run_request(request, Path(out))
    return time.perf_counter() - t0


class Worker:
    """One worker process beside the report's stages (``spawn``: JAX does not survive a
    fork); the jobs submitted to it run one after another, in the order submitted."""

    def __init__(self):
        import multiprocessing as mp

        self._pool = mp.get_context("spawn").Pool(1)

    def submit(self, fn, *args):
        """Queue ``fn(*args)``; returns its `multiprocessing.pool.AsyncResult`."""
        return self._pool.apply_async(fn, args)

    def close(self) -> None:
        """Stop the process, and any job still running in it (idempotent)."""
        self._pool.terminate()
        self._pool.join()


class DiagnosisJob:
    """The diagnosis in a worker process (`Worker`; its own unless `worker` is given),
    running beside the report's other stages; `view` waits for it."""

    def __init__(self, dataset, options, out: Path, worker: Worker | None = None):
        self.out = Path(out)
        self._t0 = time.perf_counter()
        self._own = worker is None
        self._worker = Worker() if worker is None else worker
        self._pending = self._worker.submit(_diagnosis_worker, dataset, options, str(self.out))

    def view(self, timeout_s: float = DIAGNOSIS_TIMEOUT_S) -> DiagnosisView:
        """Its result as the report sees it, or a note saying why there is none."""
        import multiprocessing as mp

        try:
            payload, wall = self._pending.get(timeout_s)
        except mp.TimeoutError:
            return DiagnosisView.missing(
                f"flighttrain diagnose timed out after {timeout_s:g} s",
                wall_s=time.perf_counter() - self._t0,
            )
        except Exception as exc:  # the worker's error, re-raised here  # noqa: BLE001
            return DiagnosisView.missing(
                f"flighttrain diagnose failed ({exc})", wall_s=time.perf_counter() - self._t0
            )
        finally:
            self.close()
        return DiagnosisView.from_payload(
            payload, wall_s=wall, path=f"{self.out.name}/diagnosis.json"
        )

    def close(self) -> None:
        """Stop its worker if it is its own (idempotent)."""
        if self._own:
            self._worker.close()


class DesignJob:
    """A requested design (`flighttrain.design.DesignRequest`) run in `worker` into the
    new folder `out`; `wait` gives its wall time (s) once the folder is written."""

    def __init__(self, request, out: Path, worker: Worker):
        self.request, self.out = request, Path(out)
        self._pending = worker.submit(_design_worker, request, str(self.out))

    def wait(self, timeout_s: float = DESIGN_TIMEOUT_S) -> float:
        """The design's wall time in the worker; raises `FlightTrainError` (naming the
        request) when it failed or did not finish within `timeout_s`."""
        import multiprocessing as mp

        try:
            return self._pending.get(timeout_s)
        except mp.TimeoutError:
            raise FlightTrainError(
                f"--run-design {self.request.text}: not done after "
                f"{timeout_s:g} s in the worker process"
            ) from None
        except Exception as exc:  # the worker's error, re-raised here  # noqa: BLE001
            raise FlightTrainError(
                f"--run-design {self.request.text} failed in the worker process ({exc})"
            ) from None
