# Sourced by the device runners: installs the MuJoCo wheels carried in .whl (../shared/gpu/README.md says how
# to download them) into a scratch folder and puts them and the working tree on PYTHONPATH; the JAX
# compilation cache lives in out/jaxcache, which a warm device machine keeps between calls.
# Once per call: a runner sourced by another finds the wheels installed.
if [ -z "${CAPJAX_DEVICE_SITE:-}" ]; then
s=$(mktemp -d) && python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$s" .whl/*.whl || exit 9
export PYTHONPATH="$s:$PWD" PYTHONUNBUFFERED=1 JAX_COMPILATION_CACHE_DIR=$PWD/out/jaxcache CAPJAX_DEVICE_SITE=$s
fi
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$OUT/card.txt"
