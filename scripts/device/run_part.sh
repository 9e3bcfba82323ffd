#!/bin/bash
# One call of the paper experiment's 10,000-trial run on the device (docs/results.md):
#   bash scripts/device/run_part.sh SETTING N SLOTS PAUSE [more paper_experiment.py options]
# carry: .whl, out/states/initial_<scene>.npz and, to resume a run paused in an earlier session, out/ckpt
# (the checkpoint split in 15 MB parts, as this script returns it). A checkpoint committed to main for the
# next session (docs/data/paper_experiment/checkpoint/<setting>/, with its states file) travels with the
# tree and is used when out/ckpt is absent. Exits 3 while the run is paused.
set -o pipefail
. scripts/device/setup.sh
setting=$1 n=$2 slots=$3 pause=$4; shift 4
mkdir -p out/paper
ck=out/paper/$setting.checkpoint.npz
kept=docs/data/paper_experiment/checkpoint/$setting
for d in out/ckpt "$kept"; do
  if [ ! -f "$ck" ] && ls "$d"/ckpt.part* >/dev/null 2>&1; then cat "$d"/ckpt.part* > "$ck"; echo "checkpoint from $d"; fi
done
# the states the committed checkpoint was run on (a carried states file of the same name wins)
ls "$kept"/initial_*.npz >/dev/null 2>&1 && { mkdir -p out/states; cp -n "$kept"/initial_*.npz out/states/; }
python scripts/paper_experiment.py --settings "$setting" --n "$n" --slots "$slots" --states out/states \
  --qp-stages 0:1,50:0.25,450:0.03 --pause-after "$pause" --out out/paper "$@" 2>&1 | grep -v "warp\|libtpu" | tee "$OUT/log.txt"
rc=${PIPESTATUS[0]}
cp out/paper/summary.json out/paper/report.md out/paper/*.png out/paper/"$setting"*.npz "$OUT"/ 2>/dev/null
rm -f "$OUT/$setting.checkpoint.npz"
[ -f "$ck" ] && split -b 15M "$ck" "$OUT/ckpt.part"
echo "exit $rc"; ls -la "$OUT"
exit $rc
