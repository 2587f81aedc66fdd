#!/usr/bin/env bash
# Runs every fuzz target (or those named) for SECONDS each (default 60), starting from the committed seeds
# (real files of each format, fuzz/seeds/<target>/); new inputs go to fuzz/corpus/<target>/
# (not committed). Any crash, panic, leak of time (-timeout) or memory (-rss_limit_mb)
# fails the run; libFuzzer leaves the input in fuzz/artifacts/<target>/.
#
#   bash fuzz/run.sh [SECONDS [TARGET...]]
#   UWDT_FUZZ_RUNS=N bash fuzz/run.sh     # N inputs per target instead of a time, seed 1,
#                                         # from the seeds alone: the same run every time (CI)
#
# Needs cargo-fuzz (`cargo install cargo-fuzz`). Works on the stable toolchain:
# RUSTC_BOOTSTRAP=1 lets it pass libFuzzer's instrumentation flags; `-s none` builds without
# AddressSanitizer (uwdt is safe Rust: the targets look for panics, hangs and unbounded
# allocations, which need no sanitizer).
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-60}"
shift || true
export RUSTC_BOOTSTRAP=1
targets=(scenario_toml train_toml state_json trace_json npy shard meta_json checkpoint progress_json)
if [ "$#" -gt 0 ]; then targets=("$@"); fi
cargo fuzz build -s none --release
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t"
  # grep hides libFuzzer's progress lines; the fuzzer's exit status is what counts
  set +e
  if [ -n "${UWDT_FUZZ_RUNS:-}" ]; then
    # a fresh corpus each time, so the run depends only on the seeds and libFuzzer's seed
    corpus="$(mktemp -d)"
    bound=(-runs="$UWDT_FUZZ_RUNS" -seed=1)
    echo "== $t ($UWDT_FUZZ_RUNS inputs)"
  else
    corpus="corpus/$t"
    bound=(-max_total_time="$secs")
    echo "== $t ($secs s)"
  fi
  cargo fuzz run -s none --release "$t" "$corpus" "seeds/$t" -- \
    "${bound[@]}" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 2>&1 \
    | grep -E "^(stat::number_of_executed_units|stat::new_units_added|#[0-9]+ +DONE|==|SUMMARY|thread .* panicked|ERROR)"
  status="${PIPESTATUS[0]}"
  set -e
  if [ -n "${UWDT_FUZZ_RUNS:-}" ]; then rm -rf "$corpus"; fi
  if [ "$status" != 0 ]; then
    echo "fuzz target $t failed (exit $status): see fuzz/artifacts/$t/" >&2
    exit 1
  fi
done
echo "all ${#targets[@]} targets ran without a failure"
