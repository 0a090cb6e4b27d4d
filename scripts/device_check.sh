#!/usr/bin/env bash
# The CUDA build on a GPU: parity with PyTorch at base size, then both engines' times on 1-60 s.
# For the workplace's GPU machines (nvcc, PyTorch and transformers installed; no Rust there):
# build the two binaries here with scripts/build_device_check.sh, which puts them in .devbin/
# (ignored), then run, from the repository root, with .devbin carried:
#
#   scripts/device_check.sh [BIN_DIR]
#
# Prints one line per check; with $OUT set, also writes device_check.log there.
set -uo pipefail
bin=${1:-.devbin}
log=${OUT:-/tmp}/device_check.log
exec > >(tee "$log") 2>&1
nvidia-smi -L || exit 1
# The CUDA libraries the binaries link (cuBLAS, cuRAND, NVRTC): the toolkit's, or PyTorch's wheels'.
libs=$(python3 - <<'PY'
import glob, os, site
roots = ["/usr/local/cuda/lib64", "/usr/local/cuda/targets/x86_64-linux/lib"]
for s in site.getsitepackages():
    roots += glob.glob(os.path.join(s, "nvidia", "*", "lib")) + glob.glob(os.path.join(s, "nvidia", "*", "*", "lib"))
print(":".join(r for r in roots if os.path.isdir(r)))
PY
)
export LD_LIBRARY_PATH="$libs:${LD_LIBRARY_PATH:-}"
ldd "$bin/neural" | grep -E 'cuda|cublas|curand|nvrtc'
base=/tmp/emoface_base
[ -f "$base/base.pth" ] || (cd scripts && python3 make_neural_fixtures.py --base "$base") || exit 1
echo "== parity, base size, 3 s, CUDA against PyTorch (CPU)"
"$bin/compare" "$base/base.pth" "$base/base_cases.safetensors" cuda
echo "== the same on the CPU"
"$bin/compare" "$base/base.pth" "$base/base_cases.safetensors" cpu
echo "== times: this engine on CUDA, then PyTorch eager on CUDA (f32, no TF32)"
for s in 1 4 10 30 60; do
    echo "$s s rust $("$bin/neural" --one "$base/base.pth" "$s" f32 cuda)"
    echo "$s s torch $(python3 scripts/bench_neural_torch.py "$base/base.pth" "$s" --device cuda)"
done
