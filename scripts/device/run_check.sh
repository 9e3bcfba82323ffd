#!/bin/bash
# The UNSOLVED rule's check on the device (docs/results.md): the standard controller on the
# first N states of out/states/initial_<SCENE>.npz with a cap of 10 and of 50 capped QP steps in a row,
# each run limited to LIMIT seconds:   bash scripts/device/run_check.sh SCENE N LIMIT   (carry: .whl, the states)
. scripts/device/setup.sh
scene=$1 n=$2 lim=$3
idx=$(seq -s ' ' 0 $((n-1)))
for mu in 10 50; do
  echo "== max_unsolved $mu" | tee -a "$OUT/log.txt"
  timeout "$lim" python scripts/balance_unsolved_check.py --scene "$scene" --states out/states --indices $idx \
    --max-unsolved $mu 2>&1 | grep -v "warp\|libtpu" | tee -a "$OUT/log.txt"
done
