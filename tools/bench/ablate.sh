#!/usr/bin/env bash
# The eight-grid ablation on the fixtures, in one measurement: `curate ablate` (settings
# share SAM3 by fingerprint) against eight independent `curate run`s + `curate eval`s, with
# the loopback test VLM server. Usage: tools/bench/ablate.sh [OUT] (release build first).
set -euo pipefail
out=${1:-out/bench-ablate}
bin=${CURATE_BENCH_BIN:-./target/release/curate}
port=${CURATE_BENCH_PORT:-18091}
url="http://127.0.0.1:$port/v1"
rm -rf "$out"
mkdir -p "$out"
./target/release/curate-test-vlm --port "$port" &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 50); do curl -sf "$url/models" >/dev/null 2>&1 && break; sleep 0.1; done
common=(--config configs/fixtures.toml --set "verify.base_url=$url")
now() { date +%s.%N; }

t0=$(now)
"$bin" ablate --input fixtures/synth --gt fixtures/synth --dataset synth --out "$out/ablate" \
  "${common[@]}" --quiet > "$out/ablate.md"
t1=$(now)
for grid in 4x2 4x3 4x4 4x5 5x2 5x3 5x4 5x5; do
  sets=()
  while IFS= read -r kv; do sets+=(--set "projection.$kv"); done < <(
    sed -n '/^\[projection\]/,$p' "configs/ablation/grid_$grid.toml" | grep '=' | sed 's/ *= */=/; s/ *#.*//')
  "$bin" run --input fixtures/synth --out "$out/runs/$grid" "${common[@]}" "${sets[@]}" --quiet
  for stage in raw matched verified; do
    "$bin" eval --out "$out/runs/$grid" --gt fixtures/synth --dataset synth --stage "$stage" \
      "${common[@]}" --json > "$out/runs/$grid/eval-$stage.json"
  done
done
t2=$(now)
cat "$out/ablate.md"
python3 - "$t0" "$t1" "$t2" "$out" <<'PY'
import json, sys
t0, t1, t2 = map(float, sys.argv[1:4])
out = sys.argv[4]
a = json.load(open(f"{out}/ablate/ablate/ablation.json"))
for s in a["scores"]:
    grid = s["setting"].removeprefix("grid_")
    e = json.load(open(f"{out}/runs/{grid}/eval-{s['stage']}.json"))
    assert (s["miou"], s["macc"]) == (e["miou"], e["macc"]), (s, e["miou"], e["macc"])
print(f"\nthe {len(a['scores'])} figures of the ablation equal the independent runs' evals")
print(f"\ncurate ablate (8 grids, shared SAM3): {t1 - t0:.1f} s")
print(f"8 independent runs + 24 evals:        {t2 - t1:.1f} s")
PY
