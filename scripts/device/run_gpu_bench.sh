#!/bin/bash
# Issue 7's GPU measurements in one device call (carry: .whl):
#   bash scripts/device/run_gpu_bench.sh LIMIT_ENGINE LIMIT_F32 [LIMIT_MEM]
# 1. gpu_quick.py: the engine on 1e6 tiled 2-contact states, default compaction (LIMIT_ENGINE seconds);
# 2. check_float32.py: float32 against float64 labels on 1e6 distinct states per setting (LIMIT_F32 seconds);
# 3. memory.py --run: XLA's buffer assignment and the device's peak memory at 2**20 states (LIMIT_MEM seconds,
#    skipped when not given).
# Logs go to $OUT.
. scripts/device/setup.sh
run() { lim=$1 log=$2; shift 2; timeout "$lim" python "$@" 2>&1 | grep -v "warp\|libtpu" | tee "$OUT/$log"; }
run "$1" gpu_quick.txt scripts/gpu_quick.py 1000000
run "$2" check_float32.txt scripts/check_float32.py --n 1000000
[ -n "$3" ] && run "$3" memory.txt scripts/memory.py --sizes 1048576 --dtypes float32 float64 --run
exit 0
