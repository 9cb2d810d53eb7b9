#!/usr/bin/env bash
# The match computation in Rust (criterion) and in straightforward numpy, same inputs, back
# to back; prints both and the ratio.
set -euo pipefail
cd "$(dirname "$0")/../.."
py=${CURATE_PYTHON:-.venv/bin/python}
out=$(cargo bench -q -p curate --bench matching -- --warm-up-time 1 --measurement-time 5 2>&1)
rust=$(echo "$out" | grep -E "^match_|time:" | paste - - | awk '{print $1, $5, $6}')
echo "curate: $rust; $(echo "$out" | grep -m1 'labelled masks')"
numpy=$("$py" curate/benches/match_numpy.py target/bench-match)
echo "$numpy"
r_ms=$(echo "$rust" | awk '{v=$2; if ($3=="µs"||$3=="us") v=v/1000; if ($3=="s") v=v*1000; print v}')
n_ms=$(echo "$numpy" | sed -E 's/.* ([0-9.]+) ms.*/\1/')
awk -v r="$r_ms" -v n="$n_ms" 'BEGIN{printf "numpy / curate = %.1f\n", n/r}'
