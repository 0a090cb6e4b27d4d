# Sourced by check_cuda_build.sh and build_device_check.sh: a CUDA 13.0 toolkit for building the
# `cuda` feature on a machine without one, from PyPI's wheels, in "$CUDA_TOOLKIT_DIR" (default
# $TMPDIR/emoface-cuda-toolkit): nvcc and the headers, to compile candle's kernels; with
# `cuda_link_libs`, also cuBLAS, cuRAND and NVRTC and a stub libcuda (the driver's library, which
# no wheel holds) to link against. The stub's functions all answer CUDA_ERROR_NO_DEVICE; at run
# time the real driver's libcuda.so.1 takes its place.
toolkit=${CUDA_TOOLKIT_DIR:-${TMPDIR:-/tmp}/emoface-cuda-toolkit}
if [ ! -x "$toolkit/nvidia/cu13/bin/nvcc" ]; then
    python3 -m pip install --quiet --target "$toolkit" \
        nvidia-cuda-nvcc==13.0.88 'nvidia-cuda-runtime==13.0.*' 'nvidia-cuda-cccl==13.0.*' \
        'nvidia-cuda-crt==13.0.*' 'nvidia-nvvm==13.0.*'
fi
export CUDA_HOME="$toolkit/nvidia/cu13"
export PATH="$CUDA_HOME/bin:$PATH"
# No GPU to ask, so the kernels are built for Hopper (sm_90a: the H100 and H200) only; on a machine
# with its own GPU, leave CUDA_COMPUTE_CAP unset and candle's build script asks nvidia-smi.
export CUDA_COMPUTE_CAP=${CUDA_COMPUTE_CAP:-90}

# The libraries cudarc links (`dynamic-linking`), in $CUDA_HOME/lib, where its build script looks,
# each also under its unversioned name (the runtime wheel's libcudart is there already).
cuda_link_libs() {
    local lib="$CUDA_HOME/lib" wheels="$toolkit/link-wheels" so
    if [ ! -e "$lib/libcublas.so" ]; then
        python3 -m pip install --quiet --no-deps --target "$wheels" \
            'nvidia-cublas==13.0.*' 'nvidia-curand==10.4.*' 'nvidia-cuda-nvrtc==13.0.*'
        ln -sf "$wheels"/nvidia/cu13/lib/lib{cublas,cublasLt,curand,nvrtc}.so.* "$lib/"
        for so in "$lib"/lib{cublas,cublasLt,curand,nvrtc,cudart}.so.*; do
            ln -sf "$(basename "$so")" "${so%%.so.*}.so"
        done
    fi
    if [ ! -e "$lib/libcuda.so" ]; then
        # Every driver function cudarc declares, read from its source as cargo fetched it.
        local version sys names
        version=$(grep -A1 '^name = "cudarc"' Cargo.lock | sed -n 's/^version = "\(.*\)"/\1/p')
        cargo fetch --locked >/dev/null
        sys=$(ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/cudarc-"$version"/src/driver/sys | head -1)
        names=$(grep -oE '^pub unsafe fn cu[A-Za-z0-9_]+' "$sys/mod.rs" | awk '{print $4}' | sort -u)
        printf 'int %s(void) { return 100; }\n' $names >"$toolkit/libcuda_stub.c"
        gcc -shared -fPIC -Wl,-soname,libcuda.so.1 "$toolkit/libcuda_stub.c" -o "$lib/libcuda.so.1"
        ln -sf libcuda.so.1 "$lib/libcuda.so"
    fi
}
