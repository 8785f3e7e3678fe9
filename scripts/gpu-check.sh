#!/usr/bin/env bash
# The GPU checks of the `cuda` path, run once on a machine with an NVIDIA GPU.
#
# Prepare on the build machine (no GPU needed):
#   source scripts/cuda-env.sh
#   scripts/gpu-check.sh pack            # builds with --features cuda, strips into dist/cuda/
# Run on the GPU machine, from the repository root (dist/cuda/ travels with the tree):
#   OUT=/some/dir scripts/gpu-check.sh run
#
# `run` writes everything under $OUT (default dist/cuda/out): the driver and GPU, which CUDA
# libraries the binaries resolve, the CUDA tests (a reward fit and 1 000 IQL steps against
# the fused CPU kernels, with the bounds derived in their sources), the timings (IQL update
# at batch 256 and 2x256, PT steps up to 64 pairs x 100, CPU beside GPU in one invocation),
# and a maze cell at the paper's IQL and reward sizes (IQL steps capped so it fits the
# machine's time, and 200 reward steps per label; the per-stage times scale to the full run). Each step is independent:
# one that fails is recorded and the next one runs.
set -u

DIST="${DIST:-dist/cuda}"
MODE="${1:-run}"

pack() {
  set -e
  : "${CUDA_HOME:?source scripts/cuda-env.sh first}"
  local target="${CARGO_TARGET_DIR:-target/cuda}"
  CARGO_TARGET_DIR="$target" cargo build --release -p pbrl --features cuda
  mkdir -p "$DIST"
  # Stripped and gzipped: what travels to the GPU machine is limited in size (the stripped
  # pbrl alone is 65 MB, 17 MB gzipped).
  strip -o "$DIST/pbrl" "$target/release/pbrl"
  gzip -f "$DIST/pbrl"
  # The two crates' unit-test binaries, with the CUDA-only tests compiled in.
  local json
  json="$(CARGO_TARGET_DIR="$target" cargo test --release -p offline-rl -p pref-model \
    --features offline-rl/cuda,pref-model/cuda --lib --no-run --message-format=json)"
  for crate in offline_rl pref_model; do
    local exe
    exe="$(printf '%s\n' "$json" | grep -o "\"executable\":\"[^\"]*/deps/${crate}-[^\"]*\"" \
      | head -1 | sed 's/"executable":"//; s/"$//')"
    strip -o "$DIST/${crate}-tests" "$exe"
    gzip -f "$DIST/${crate}-tests"
  done
  ls -la "$DIST"
}

run() {
  OUT="${OUT:-$DIST/out}"
  mkdir -p "$OUT"
  local bin
  bin="$(mktemp -d)"
  for f in pbrl offline_rl-tests pref_model-tests; do
    gunzip -c "$DIST/$f.gz" > "$bin/$f" && chmod +x "$bin/$f"
  done
  local summary="$OUT/summary.txt"
  : > "$summary"
  step() {
    local name="$1"
    shift
    echo "== $name: $*" | tee -a "$summary"
    local t0=$SECONDS
    "$@" > "$OUT/$name.log" 2>&1
    local rc=$?
    echo "   rc=$rc, $((SECONDS - t0)) s; last lines:" | tee -a "$summary"
    tail -n 15 "$OUT/$name.log" | sed 's/^/   | /' | tee -a "$summary"
  }
  step gpu nvidia-smi
  # CUDA libraries the binaries need: from LD_LIBRARY_PATH, the loader's cache, or Python
  # wheels (PyTorch's nvidia-* packages) found on this machine.
  local extra=""
  for d in $(python3 -c 'import site, glob; [print(p) for s in site.getsitepackages() for p in glob.glob(s + "/nvidia/*/lib")]' 2>/dev/null); do
    extra="$extra:$d"
  done
  export LD_LIBRARY_PATH="${LD_LIBRARY_PATH:-}$extra"
  step libraries ldd "$bin/pbrl"
  if grep -q "not found" "$OUT/libraries.log"; then
    echo "   missing libraries above: the steps below cannot load the binary" | tee -a "$summary"
  fi
  step iql-test "$bin/offline_rl-tests" --exact \
    tests_iql::iql_on_cuda_stays_within_the_bound_of_the_fused_cpu_kernels_over_1000_steps --nocapture
  step reward-test "$bin/pref_model-tests" --exact \
    tests_cuda::reward_models_on_cuda_match_the_fused_cpu_kernels --nocapture
  step bench-iql "$bin/pbrl" bench iql --steps 300 --agents 5 --device cuda
  step bench-reward "$bin/pbrl" bench reward-model --steps 3 --rounds 2 --only pt --device cuda \
    --out "$OUT/bench-reward.md"
  step maze-cell "$bin/pbrl" run --method pt --task maze-medium --scale paper --device cuda \
    --iql-steps 20000 --steps-per-label 200 --eval-episodes 20 --out "$OUT/cells"
  echo "done; $summary" | tee -a "$summary"
}

case "$MODE" in
  pack) pack ;;
  run) run ;;
  *) echo "usage: scripts/gpu-check.sh pack|run" >&2; exit 2 ;;
esac
