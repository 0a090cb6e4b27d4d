#!/usr/bin/env bash
# Checks that the CUDA build (`--features cuda`) compiles and passes clippy, on a machine with no
# GPU and no CUDA toolkit (scripts/cuda_env.sh fetches nvcc 13.0 and the headers from PyPI). It
# compiles candle's CUDA kernels (about 10 minutes on 2 cores) but links nothing.
#
#   scripts/check_cuda_build.sh [TARGET_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/cuda_env.sh
nvcc --version | tail -1
cargo clippy --locked -p emoface-neural -p emoface-cli --all-targets \
    --features emoface-neural/cuda,emoface-cli/cuda \
    --target-dir "${1:-${TMPDIR:-/tmp}/emoface-cuda-target}" -- -D warnings
