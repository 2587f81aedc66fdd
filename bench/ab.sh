#!/bin/bash
# Two uwdt binaries side by side, alternated in one run so that both see the same machine:
#   bash bench/ab.sh OLD_BINARY NEW_BINARY [ALTERNATIONS]
# prints the training step and decision of `uwdt bench train` (1 and 2 threads) and the
# simulator's single-thread rate with the grid (`uwdt bench sim`), one line per run.
set -euo pipefail
old=${1:?old binary}; new=${2:?new binary}; n=${3:-4}
for threads in 1 2; do
  for _ in $(seq "$n"); do
    for which in old new; do
      bin=${!which}
      echo "$which train threads=$threads $("$bin" bench train --rounds 3 --threads "$threads" 2>&1 | grep -E 'training step|decision' | tr -s ' ' | tr '\n' ' ')"
    done
  done
done
for _ in $(seq "$n"); do
  for which in old new; do
    bin=${!which}
    echo "$which sim $("$bin" bench sim --runs 3 --steps 20000 2>&1 | grep grid_1thread | tr -s ' ')"
  done
done
