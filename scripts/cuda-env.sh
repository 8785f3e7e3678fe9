#!/usr/bin/env bash
# Sets up a CUDA build environment for `cargo build --features cuda` from PyPI packages
# (Debian has no CUDA toolkit here): nvcc, the CUDA headers and the libraries candle links
# (cudart, cublas, cublasLt, curand, nvrtc), gathered into one CUDA_HOME-style directory.
#
#   source scripts/cuda-env.sh          # installs once into ~/.cache/pbrl/cuda, then exports
#   cargo build --release -p pbrl --features cuda
#
# The GPU driver (libcuda.so.1) comes from the machine that runs the binary. This machine
# may have none, so the build links against a stub libcuda.so generated from the driver API
# names cudarc binds (the role of the CUDA toolkit's own lib64/stubs/libcuda.so); at run time
# the real driver is loaded by its soname. CUDA 13.0 is the oldest release whose nvcc ships on
# PyPI (the -cu12 wheels carry ptxas only); it needs a driver >= 580 on the GPU machine.
# CUDA_COMPUTE_CAP (default 90: H100/H200) picks the PTX target, as no GPU is asked here.
# Sourced: no `set -e` here (it would stay on in the caller's shell); the install runs in a
# subshell that stops at its first error.

ROOT="${PBRL_CUDA_HOME:-$HOME/.cache/pbrl/cuda}"
VENV="$ROOT/venv"
PKGS=(
  nvidia-cuda-nvcc==13.0.88
  nvidia-cuda-crt==13.0.88
  nvidia-nvvm==13.0.88
  nvidia-cuda-runtime==13.0.96
  nvidia-cuda-cccl==13.0.85
  nvidia-cuda-nvrtc==13.0.88
  nvidia-cublas==13.0.2.14
  nvidia-curand==10.4.0.35
)

install_cuda() (
  set -euo pipefail
  mkdir -p "$ROOT"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q "${PKGS[@]}"
  CU="$("$VENV/bin/python" -c 'import nvidia, os; print(os.path.join(list(nvidia.__path__)[0], "cu13"))')"
  mkdir -p "$ROOT/bin" "$ROOT/lib64" "$ROOT/include"
  # bin/ and nvvm/ as nvcc expects them beside each other.
  for f in "$CU"/bin/*; do ln -sf "$f" "$ROOT/bin/"; done
  ln -sfn "$CU/nvvm" "$ROOT/nvvm"
  for f in "$CU"/include/*; do ln -sf "$f" "$ROOT/include/"; done
  # Unversioned names for the linker (the wheels ship only libX.so.N).
  for f in "$CU"/lib/*.so.*; do
    base="$(basename "$f")"
    ln -sf "$f" "$ROOT/lib64/$base"
    ln -sf "$f" "$ROOT/lib64/${base%%.so.*}.so"
  done
  for f in "$CU"/lib/*.a; do ln -sf "$f" "$ROOT/lib64/"; done
  # The link stub of the driver: every cu* entry point cudarc's driver bindings declare.
  find_cudarc() { ls -d "${CARGO_HOME:-$HOME/.cargo}"/registry/src/*/cudarc-0.19.* 2>/dev/null | head -1; }
  REG="$(find_cudarc)"
  if [ -z "$REG" ]; then
    # The lock file holds the cuda feature's crates: fetching them gives cudarc's sources.
    cargo fetch --manifest-path "$(dirname "${BASH_SOURCE[0]}")/../Cargo.toml"
    REG="$(find_cudarc)"
  fi
  if [ -z "$REG" ]; then
    echo "cuda-env: cudarc's sources (which name the driver API) are not in the cargo registry" >&2
    exit 1
  fi
  grep -rhoE '\bfn cu[A-Za-z0-9_]+' "$REG/src/driver/sys" | sed 's/fn //' | sort -u \
    | awk '{print "void " $1 "(void) {}"}' > "$ROOT/libcuda-stub.c"
  cc -shared -fPIC -Wl,-soname,libcuda.so.1 -o "$ROOT/lib64/stubs-libcuda.so" "$ROOT/libcuda-stub.c"
  mkdir -p "$ROOT/lib64/stubs"
  mv "$ROOT/lib64/stubs-libcuda.so" "$ROOT/lib64/stubs/libcuda.so"
)

if [ ! -x "$ROOT/bin/nvcc" ]; then
  install_cuda || { echo "cuda-env: setting up $ROOT failed" >&2; return 1 2>/dev/null || exit 1; }
fi

export CUDA_HOME="$ROOT" CUDA_PATH="$ROOT" CUDA_ROOT="$ROOT"
export PATH="$ROOT/bin:$PATH"
export CUDA_COMPUTE_CAP="${CUDA_COMPUTE_CAP:-90}"
export LIBRARY_PATH="$ROOT/lib64:$ROOT/lib64/stubs${LIBRARY_PATH:+:$LIBRARY_PATH}"
export RUSTFLAGS="${RUSTFLAGS:-} -L native=$ROOT/lib64 -L native=$ROOT/lib64/stubs"
# At run time: the real driver first, then the wheels' libraries (never the stub).
export LD_LIBRARY_PATH="$ROOT/lib64${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
echo "cuda-env: CUDA_HOME=$ROOT, nvcc $("$ROOT/bin/nvcc" --version | tail -2 | head -1), compute cap $CUDA_COMPUTE_CAP"
