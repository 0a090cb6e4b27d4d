#!/usr/bin/env bash
# Checks that the CUDA build (`--features cuda`) compiles and passes clippy, on a machine with no
# GPU and no CUDA toolkit: nvcc 13.0 and the CUDA headers come from PyPI's wheels into a folder of
# their own. It compiles candle's CUDA kernels to PTX (about 10 minutes on 2 cores) but links
# nothing: running the result needs the CUDA libraries and a GPU.
#
#   scripts/check_cuda_build.sh [TOOLKIT_DIR] [TARGET_DIR]
set -euo pipefail
toolkit=${1:-${TMPDIR:-/tmp}/emoface-cuda-toolkit}
target=${2:-${TMPDIR:-/tmp}/emoface-cuda-target}
if [ ! -x "$toolkit/nvidia/cu13/bin/nvcc" ]; then
    python3 -m pip install --quiet --target "$toolkit" \
        nvidia-cuda-nvcc==13.0.88 'nvidia-cuda-runtime==13.0.*' 'nvidia-cuda-cccl==13.0.*' \
        'nvidia-cuda-crt==13.0.*' 'nvidia-nvvm==13.0.*'
fi
export CUDA_HOME="$toolkit/nvidia/cu13"
export PATH="$CUDA_HOME/bin:$PATH"
# No GPU to ask: build the kernels for Hopper (any compute capability nvcc knows will do).
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-90}
nvcc --version | tail -1
cd "$(dirname "$0")/.."
cargo clippy --locked -p emoface-neural -p emoface-cli --all-targets \
    --features emoface-neural/cuda,emoface-cli/cuda --target-dir "$target" -- -D warnings
