#!/usr/bin/env bash
# The cost of stage `consensus` in a scene of N panoramas (default 50) at 1024x512: the
# pipeline once (test VLM server), then `--from consensus --force` timed, with its busy time
# per panorama pair and the process's peak memory from the run record.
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
python3 - "$out/w" "$n" "$start" "$end" <<'PY'
import glob, json, sys
w, n, start, end = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
r = json.load(open(sorted(glob.glob(f"{w}/runs/*.json"))[-1]))
t = r["totals"]["consensus"]
pairs = int(t["stats"]["neighbours"])
print(f"{n} panoramas, {pairs} pairs, {t['workers']} workers: consensus busy {t['busy_ms']} ms "
      f"= {t['busy_ms'] / pairs:.1f} ms per pair, {t['busy_ms'] / n:.0f} ms per panorama; "
      f"wall {end - start:.1f} s for the rerun (export included); "
      f"peak RSS {r['peak_rss_kib'] / 1024:.0f} MiB")
PY
