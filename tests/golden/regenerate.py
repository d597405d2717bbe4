"""Write the goldens of tests/test_golden.py anew from the code as it is now.

Run from the repository root:

    .venv/bin/python tests/golden/regenerate.py [FOLDER [RAW]]

(FOLDER: write there instead, e.g. to compare two versions of the code. RAW: also copy
the report's own output folder there, with the report's content as the process held it
in ``in_memory_report.json``: tests/test_report.py checks these.) It builds the golden
case (tests/golden/case.py: a reduced report of six runs of
tests/data/imu_folder_example and a diagnosis of a CI blind set; a few minutes) and writes
``calibration.json``, ``diagnosis.json`` and ``report.json`` here, normalised as the
test compares them (tests/golden/compare.py: temporary folders as placeholders, the
run-dependent fields dropped). Regenerate only when a change is meant to move the
numbers (a new optimiser, another P-P definition; a speed change that only reorders sums
stays within the comparison's tolerance, tests/golden/compare.py),
and say in the commit message which numbers moved, by how much and why: the golden test
is what tells a pure refactor from a change of results.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests import determinism  # noqa: E402

determinism.apply()  # the tests' XLA setting (tests/conftest.py), before jax is imported

from flighttrain.runtime import fast_compile  # noqa: E402

fast_compile()  # the commands' compiler setting (a no-op when the suite's env has it)

from tests.golden import case, compare  # noqa: E402


def main(argv: list[str]) -> int:
    dest = Path(argv[0]) if argv else case.GOLDEN
    dest.mkdir(parents=True, exist_ok=True)
    rep, out, data = case.build()
    if len(argv) > 1:
        keep_raw(rep, out, Path(argv[1]))
    outputs = compare.load_outputs(out, substitutions(out, data), case.diagnosis())
    for name, obj in outputs.items():
        path = dest / name
        path.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote {path}")
    return 0


def keep_raw(rep: dict, out: Path, raw: Path) -> None:
    """The report's output folder copied to ``raw``, and its content as this process
    held it (JSON-ready) in ``raw/in_memory_report.json``."""
    from flighttrain.outputs import jsonable

    shutil.copytree(out, raw)
    (raw / "in_memory_report.json").write_text(json.dumps(jsonable(rep)), encoding="utf-8")


def substitutions(out: Path, data: Path) -> dict[str, str]:
    """The run's folders and the repository root, as placeholders (longest first)."""
    subs = {str(out.resolve()): "<OUT>", str(out): "<OUT>", str(data.resolve()): "<DATA>",
            str(data): "<DATA>", str(case.BLIND_SET): "<BLIND_SET>", str(case.ROOT): "<ROOT>"}
    return dict(sorted(subs.items(), key=lambda kv: -len(kv[0])))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
