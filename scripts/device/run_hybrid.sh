#!/bin/bash
# Parts of the paper experiment in one device call, JAX on the GPU and the active-set QP on the host's cores:
#   bash scripts/device/run_hybrid.sh LIMIT SETTING:START:N [SETTING:START:N ...]
# 1. balance_throughput.py, active set, 4096 wall_hand trials on the GPU (the rate decides step 2's placement);
# 2. each part in turn with scripts/device/run_part.sh (or, where the GPU rate is under 15,000 trial-steps/s,
#    scripts/device/run_parallel.sh: one CPU process per core), pausing so that the call ends by LIMIT seconds;
# 3. with time left, ADMM's rate on the same trials, for the side-by-side figure.
# carry: .whl and out/states/initial_<scene>.npz of the parts' scenes. $OUT gets results.tar (parts, logs,
# reports) and, for a part that paused, its checkpoint split in 15 MB pieces (ckpt.part*).
. scripts/device/setup.sh
limit=$1; shift
export RESULTS=$PWD/out/results; mkdir -p "$RESULTS"
bench() { timeout "$1" python scripts/balance_throughput.py --scene wall_hand --states out/states --batches "${HYBRID_BATCH:-4096}" \
  --steps 10 --chunks 2 --qp-solvers "$2" 2>&1 | grep -v "warp\|libtpu" | tee -a "$RESULTS/throughput.txt"; }
bench 200 active_set
rate=$(grep -o "active_set: [0-9.e+]*" "$RESULTS/throughput.txt" | awk '{print int($2)}')
for spec in "$@"; do
  IFS=: read -r setting start n <<< "$spec"
  left=$((limit - SECONDS - 150))
  [ "$left" -gt 60 ] || { echo "no time left for $spec"; break; }
  if [ "${rate:-0}" -gt "${HYBRID_MIN_RATE:-15000}" ]; then
    bash scripts/device/run_part.sh "$setting" "$start" "$n" "$left" || break
  else
    bash scripts/device/run_parallel.sh paper_experiment "$setting" "$start" "$n" "$(nproc)" --pause-after "$left"
    mkdir -p "$RESULTS/parts"; cp "$OUT"/parts/* "$RESULTS/parts/" 2>/dev/null; cp "$OUT/logs.txt" "$RESULTS/" 2>/dev/null
    rm -rf "$OUT/parts" "$OUT/logs.txt"; break
  fi
done
left=$((limit - SECONDS - 20))
[ "$left" -gt 100 ] && bench "$left" admm
tar cf "$OUT/results.tar" -C "$RESULTS" .
ls -la "$OUT"
