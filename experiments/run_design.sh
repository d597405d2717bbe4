#!/usr/bin/env bash
# The runs of experiments/results/design.md: each `flighttrain design` command, its wall time
# (this machine, shared: see the load in command.txt), then the table.
# Usage: bash experiments/run_design.sh OUT_ROOT
set -euo pipefail
root=${1:-out/design_runs}
mkdir -p "$root"
run() {
  local name=$1; shift
  local t0 t1
  if [[ -n "${SKIP_EXISTING:-}" && -f "$root/$name/command.txt" ]]; then return; fi
  t0=$(date +%s.%N)
  nice -n 5 .venv/bin/flighttrain design "$@" --out "$root/$name"
  t1=$(date +%s.%N)
  printf 'flighttrain design %s  (wall %.0f s, load %s)\n' "$*" "$(echo "$t1 - $t0" | bc)" \
    "$(cut -d' ' -f1-3 /proc/loadavg)" > "$root/$name/command.txt"
}
run spb2_pm6_robust spb2 --scenario pm6 --robust 8
run quad_20rpm_robust quad --rpm 20 --robust 16
run spb2_pm6 spb2 --scenario pm6
run spb2_p6m90 spb2 --scenario p6m90
run quad_20rpm quad --rpm 20
run spb2_p6m90_robust spb2 --scenario p6m90 --robust 8
# equal time with EI: one dominant period of extra time (1.232 s), robust, Pareto front
run spb2_pm6_robust_1period spb2 --scenario pm6 --robust 8 --max-extra-s 1.2321
.venv/bin/python experiments/design_table.py "$root"/spb2_pm6 "$root"/spb2_pm6_robust \
  "$root"/spb2_p6m90 "$root"/spb2_p6m90_robust "$root"/spb2_pm6_robust_1period "$root"/quad_20rpm "$root"/quad_20rpm_robust \
  --out experiments/results
