#!/bin/bash
# Parts of the paper experiment (or its analysis) in parallel processes on a many-core host, on the CPU:
#   bash scripts/device/run_parallel.sh SCRIPT SETTING START N PROCS [more options of SCRIPT]
# SCRIPT is paper_experiment or paper_analysis. Process i runs states START + i*N/PROCS onwards (N/PROCS of them)
# in its own out/par/<setting>/p<i>, JAX on the CPU with one thread and the active-set QP with one thread; the
# parts (<setting>_from<K>.npz/.json) are copied to $OUT/parts. States: out/states/initial_<scene>.npz (carried,
# or sampled here with every core first). Needs .whl in carry (scripts/device/setup.sh).
set -o pipefail
. scripts/device/setup.sh
script=$1 setting=$2 start=$3 n=$4 procs=$5; shift 5
scene=$(python -c "from capjax.balance.experiment import SETTINGS; print(SETTINGS['$setting'])" 2>/dev/null | tail -n 1)
mkdir -p out/states "$OUT/parts"
if [ ! -f "out/states/initial_$scene.npz" ]; then
  python -m capjax.balance.sampling --scene "$scene" --n $((start + n)) --workers "$(nproc)" \
    --out "out/states/initial_$scene.npz" 2>&1 | grep -v "warp\|libtpu" | tail -2
fi
per=$(( (n + procs - 1) / procs ))
pids=()
for i in $(seq 0 $((procs - 1))); do
  k=$((start + i * per)); m=$(( per < start + n - k ? per : start + n - k ))
  [ "$m" -gt 0 ] || break
  d=out/par/$setting/p$i; mkdir -p "$d"
  JAX_PLATFORMS=cpu XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1" \
    OMP_NUM_THREADS=1 python "scripts/$script.py" --settings "$setting" --start "$k" --n "$m" --states out/states \
    --qp-threads 1 --out "$d" "$@" > "$d/log.txt" 2>&1 &
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=1; done
# finished parts (never the checkpoints), one log, and the paused lanes' checkpoints as one split tar
for f in out/par/"$setting"/p*/"$setting"*; do
  case "$f" in *.checkpoint.npz|*.states_*) ;; *.npz|*.json) cp "$f" "$OUT/parts/";; esac
done
for i in $(seq 0 $((procs - 1))); do
  [ -f out/par/$setting/p$i/log.txt ] && { echo "== p$i"; grep -v "warp\|libtpu" out/par/$setting/p$i/log.txt | tail -n 12; }
done > "$OUT/logs.txt"
ck=$(ls out/par/"$setting"/p*/*.checkpoint.npz 2>/dev/null)
[ -n "$ck" ] && tar cf - $ck | split -b 15M - "$OUT/ckpt.tar.part"
grep -h "trial-steps\|Error" "$OUT/logs.txt" | head -5
echo "exit $rc"; ls "$OUT/parts" | wc -l
exit $rc
