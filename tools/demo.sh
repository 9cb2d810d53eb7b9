#!/usr/bin/env bash
# End-to-end demo on the shipped fixtures: the whole pipeline with the fixture models and
# the loopback test VLM server (test equipment, started here and stopped on exit), then
# status, evaluation, the audit report and the example loader.
set -euo pipefail
out=${1:-out/demo}
bin=./target/release/curate
py=${CURATE_PYTHON:-.venv/bin/python}
port=${CURATE_DEMO_PORT:-18080}
rm -rf "$out"
./target/release/curate-test-vlm --port "$port" &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 50); do curl -sf "http://127.0.0.1:$port/v1/models" >/dev/null 2>&1 && break; sleep 0.1; done
"$bin" datasets --input fixtures/synth
"$bin" project --explain
"$bin" run --input fixtures/synth --out "$out" --config configs/fixtures.toml --set "verify.base_url=http://127.0.0.1:$port/v1"
"$bin" status --out "$out"
for stage in raw matched verified; do
  "$bin" eval --out "$out" --gt fixtures/synth --dataset synth --stage "$stage" | head -3
done
"$bin" audit --out "$out"
"$py" examples/load_labels.py "$out/labels"
echo "demo: labels in $out/labels, audit report in $out/audit/index.html"
