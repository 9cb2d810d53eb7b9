#!/usr/bin/env bash
# The cost of stage `consensus` in a scene of N panoramas (default 50) at 1024x512: the
# pipeline once (test VLM server), then `--from consensus --force` timed, with its busy time
# per panorama pair and the process's peak memory from the run record, then a no-op rerun
# timed (the triage reads every other panorama's records for each scene stage's inputs).
# `--from consensus` reruns consensus and export only.
# Usage: tools/bench/consensus_cost.sh [OUT] [N] (release build first). Prints one line.
set -euo pipefail
out=${1:-out/bench-consensus-cost}
n=${2:-50}
bin=${CURATE_BENCH_BIN:-./target/release/curate}
port=${CURATE_BENCH_PORT:-18094}
url="http://127.0.0.1:$port/v1"
rm -rf "$out"
mkdir -p "$out"
./target/release/curate-test-vlm --port "$port" 2>/dev/null &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 50); do curl -sf "$url/models" >/dev/null 2>&1 && break; sleep 0.1; done
"$bin" synth --layout realsee3d --out "$out/in" --scenes 1 --panos "$n" --width 1024 >/dev/null
run() {
  "$bin" run --input "$out/in" --out "$out/w" --config configs/fixtures.toml \
    --set verify.base_url="$url" --set consensus.enabled=true --quiet "$@"
}
run
start=$(date +%s.%N)
run --from consensus
end=$(date +%s.%N)
cp "$(ls -d "$out"/w/runs/*.json | tail -1)" "$out/consensus-run.json"
noop_start=$(date +%s.%N)
run
noop_end=$(date +%s.%N)
python3 - "$out/w" "$n" "$start" "$end" "$noop_start" "$noop_end" "$out/consensus-run.json" <<'PY'
import glob, json, sys
w, n, start, end, n0, n1 = sys.argv[1], int(sys.argv[2]), *map(float, sys.argv[3:7])
r = json.load(open(sys.argv[7]))
t = r["totals"]["consensus"]
pairs = int(t["stats"]["neighbours"])
print(f"{n} panoramas, {pairs} pairs, {t['workers']} workers: consensus busy {t['busy_ms']} ms "
      f"= {t['busy_ms'] / pairs:.1f} ms per pair, {t['busy_ms'] / n:.0f} ms per panorama; "
      f"wall {end - start:.1f} s for the rerun (export included); "
      f"peak RSS {r['peak_rss_kib'] / 1024:.0f} MiB; no-op rerun {n1 - n0:.1f} s wall")
PY
