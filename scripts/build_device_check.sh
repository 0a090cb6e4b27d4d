#!/usr/bin/env bash
# Builds, on a machine without a GPU or a CUDA toolkit, the two CUDA binaries that
# scripts/device_check.sh runs on a GPU machine: the `compare` example and the `neural` bench,
# release, stripped, into .devbin/ (which git ignores here). About 20 minutes on 2 cores.
#
#   scripts/build_device_check.sh [TARGET_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/cuda_env.sh
cuda_link_libs
target=${1:-${TMPDIR:-/tmp}/emoface-cuda-target}
cargo build --locked --release -p emoface-neural --features cuda --example compare --bench neural \
    --target-dir "$target" --message-format=json-render-diagnostics >"$target.json"
mkdir -p .devbin
python3 - "$target.json" <<'PY'
import json, shutil, sys
for line in open(sys.argv[1]):
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m.get("executable"):
        if m["target"]["name"] in ("compare", "neural"):
            shutil.copy(m["executable"], ".devbin/" + m["target"]["name"])
PY
strip .devbin/compare .devbin/neural
exclude=$(git rev-parse --git-path info/exclude)
grep -qsx '/.devbin/' "$exclude" || echo '/.devbin/' >>"$exclude"
ls -la .devbin
