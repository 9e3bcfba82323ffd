# Sourced by the device runners: installs the MuJoCo wheels carried in .whl (../shared/gpu/README.md says how
# to download them) into a scratch folder and puts them and the working tree on PYTHONPATH; the JAX
# compilation cache lives in out/jaxcache, which a warm device machine keeps between calls.
s=$(mktemp -d) && python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$s" .whl/*.whl || exit 9
export PYTHONPATH="$s:$PWD" PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=$PWD/out/jaxcache
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$OUT/card.txt"
