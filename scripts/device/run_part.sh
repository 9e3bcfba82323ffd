#!/bin/bash
# One call of a part of the paper experiment on the device, JAX on the GPU and the active-set QP on the host's
# cores (capjax.balance.active_set):
#   bash scripts/device/run_part.sh SETTING START N PAUSE [more paper_experiment.py options]
# runs states START..START+N-1 of SETTING, pausing after PAUSE seconds. carry: .whl, out/states/initial_<scene>.npz
# and, to resume a run paused in an earlier call, out/ckpt (the checkpoint split in 15 MB parts, as this script
# returns it). Returns the part (or the checkpoint), the log and the report in $RESULTS (default $OUT). Exits 3
# while paused.
set -o pipefail
. scripts/device/setup.sh
setting=$1 start=$2 n=$3 pause=$4; shift 4
res=${RESULTS:-$OUT}; mkdir -p "$res"
mkdir -p out/paper
if [ "$start" = 0 ]; then part=$setting; else part=${setting}_from$start; fi
ck=out/paper/$part.checkpoint.npz
if [ ! -f "$ck" ] && ls out/ckpt/ckpt.part* >/dev/null 2>&1; then cat out/ckpt/ckpt.part* > "$ck"; echo "checkpoint from out/ckpt"; fi
python scripts/paper_experiment.py --settings "$setting" --start "$start" --n "$n" --states out/states \
  --pause-after "$pause" --out out/paper "$@" 2>&1 | grep -v "warp\|libtpu" > "$res/log_$part.txt"
rc=${PIPESTATUS[0]}
tail -n 25 "$res/log_$part.txt"
cp out/paper/report.md "$res/report_$part.md" 2>/dev/null
cp out/paper/"$part".npz out/paper/"$part".json "$res"/ 2>/dev/null
[ -f "$ck" ] && split -b 15M "$ck" "$OUT/ckpt.part"
echo "exit $rc"; ls -la "$res"
exit $rc
