#!/bin/bash
# The wall time of one multi-seed study three ways, on this machine (docs/cluster.md):
#   bash bench/cluster.sh tiny|quick [REPEATS] [WORK_DIR]
# `uwdt seeds` alone; `python -m uwdt.cluster seeds` on a local one-node Ray cluster (all
# the machine's CPUs); on a local two-node one (half the CPUs each). Each run starts from an
# empty folder; each Ray run's summary.json is compared with the lone run's.
# `tiny` is python/tests/test_cluster.py's configuration (python/tests/tiny_study.py); `quick` the quick preset's study.
# UWDT_BIN (default target/release/uwdt) is the binary; PYTHON (default python3) a Python
# with uwdt (built with --release: `maturin develop --release`) and Ray installed.
# MODES (default "alone ray1 ray2") picks the runs, so a long study can be measured over
# several sittings in one WORK_DIR: a Ray run is compared with the lone run of its repeat
# there, made now or earlier (without one, the two-node run with the one-node run). A run
# whose folder already has a summary.json is not redone; every run's wall time is also
# kept in WORK_DIR/RUN.secs. A run that fails stops the script with its log named (and no
# local Ray cluster left running).
set -euo pipefail
cd "$(dirname "$0")/.."  # paths below are the repository's
size=${1:?tiny or quick}; repeats=${2:-1}; work=${3:-$(mktemp -d)}
bin=${UWDT_BIN:-target/release/uwdt}; py=${PYTHON:-python3}
ray=$(dirname "$(command -v "$py")")/ray; [ -x "$ray" ] || ray=ray
cpus=$(nproc); half=$((cpus / 2)); [ "$half" -ge 1 ] || half=1
port=6391; address=127.0.0.1:$port
mkdir -p "$work"
if [ -z "${RAY_AUTH_TOKEN_PATH:-}" ]; then
  export RAY_AUTH_TOKEN_PATH=$work/auth_token
  "$py" -c "import secrets; print(secrets.token_hex(32), end='')" > "$RAY_AUTH_TOKEN_PATH"
fi
config=$work/$size.toml
if [ "$size" = tiny ]; then
  "$bin" seeds --print-config | "$py" python/tests/tiny_study.py "$config"
elif [ "$size" = quick ]; then
  "$bin" seeds --print-config > "$config"
else
  echo "bench/cluster.sh: size '$size', expected tiny or quick" >&2; exit 2
fi
# seconds LOG COMMAND...: COMMAND's wall time, its output into LOG
# (a failed COMMAND stops the script, naming its log: no time is kept for it)
seconds() {
  local log=$1 s e rc=0; shift
  s=$(date +%s.%N); "$@" > "$log" 2>&1 || rc=$?; e=$(date +%s.%N)
  if [ "$rc" -ne 0 ]; then echo "bench/cluster.sh: $1 failed (exit $rc): $log" >&2; return "$rc"; fi
  echo "$e - $s" | bc
}
modes=${MODES:-alone ray1 ray2}
for m in $modes; do
  case $m in alone|ray1|ray2) ;; *) echo "bench/cluster.sh: MODES has '$m', expected alone, ray1 or ray2" >&2; exit 2 ;; esac
done
wanted() { [[ " $modes " == *" $1 "* ]]; }
# fresh DIR: a run's folder, to be measured from empty; one left by an interrupted sitting is
# not reused (its time would be the remainder's), nor deleted: it is named
fresh() {
  [ -f "$1/summary.json" ] && return 1
  if [ -e "$1" ]; then echo "bench/cluster.sh: $1 is an interrupted run (no summary.json): remove it to measure that run again" >&2; exit 2; fi
}
same() { [ -f "$1/summary.json" ] || { echo "no run in $1 to compare"; return; }; cmp -s <(sed "s#$1#D#g" "$1/summary.json") <(sed "s#$2#D#g" "$2/summary.json") && echo yes || echo no; }
for rep in $(seq "$repeats"); do
  one=$work/one-$rep
  if wanted alone && fresh "$one"; then
    t=$(seconds "$one.log" "$bin" seeds --config "$config" --out "$one")
    echo "$t" > "$one.secs"
    echo "$size rep $rep: uwdt seeds alone ($cpus threads) $t s"
  fi
  for nodes in 1 2; do
    out=$work/ray$nodes-$rep
    { wanted ray$nodes && fresh "$out"; } || continue
    trap '"$ray" stop --force > /dev/null 2>&1 || true' EXIT  # a failed run leaves no cluster behind
    if [ "$nodes" = 1 ]; then
      "$ray" start --head --port $port --num-cpus "$cpus" --include-dashboard false --disable-usage-stats > /dev/null
    else
      "$ray" start --head --port $port --num-cpus "$half" --include-dashboard false --disable-usage-stats > /dev/null
      "$ray" start --address $address --num-cpus "$half" --disable-usage-stats > /dev/null
    fi
    t=$(seconds "$out.log" "$py" -m uwdt.cluster seeds --config "$config" --out "$out" --address $address)
    echo "$t" > "$out.secs"
    if [ -f "$one/summary.json" ] || [ "$nodes" = 1 ]; then
      echo "$size rep $rep: Ray, $nodes node(s) $t s; summary.json the lone run's: $(same "$one" "$out")"
    else  # no lone run here: the one-node Ray run's, if made
      echo "$size rep $rep: Ray, $nodes node(s) $t s; summary.json the one-node Ray run's: $(same "$work/ray1-$rep" "$out")"
    fi
    "$ray" stop --force > /dev/null 2>&1
  done
done
