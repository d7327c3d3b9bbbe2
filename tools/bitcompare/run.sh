#!/usr/bin/env bash
# Run the same small train / sweep / reproduce --quick jobs with the hpcjax checkout in the
# current folder, into OUT; compare two OUTs with compare.py. Used to show that a refactor
# leaves every record bit-identical:  (cd OLD && bash run.sh /tmp/a); (cd NEW && bash run.sh /tmp/b)
set -euo pipefail
OUT=${1:?usage: run.sh OUT}
PY=${PYTHON:-python3}
HERE=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$OUT"
for algo in cmarl coma maddpg; do
  $PY -m hpcjax train --algo $algo --impedances experiments/quick_impedances.csv --rows 0:2 --seeds 2 \
      --steps 20 --chunk 10 --eval-steps 10 --quiet --out "$OUT/train_$algo"
done
$PY -m hpcjax train --algo single --task fast --protocol engine-v1 --impedances experiments/quick_impedances.csv \
    --rows 1:3 --seeds 1 --seed0 3 --steps 12 --chunk 4 --eval-steps 10 --quiet --out "$OUT/train_single_fast_v1"
$PY -m hpcjax sweep --config "$HERE/sweep.toml" --quiet --out "$OUT/sweep"
$PY -m hpcjax reproduce --quick --quiet --out "$OUT/reproduce_quick"
