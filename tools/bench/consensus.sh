#!/usr/bin/env bash
# Scene consensus on synthetic multi-view scenes: the table of docs/consensus.md. Per seed,
# `curate synth --layout realsee3d` (SCENES scenes of PANOS viewpoints at 1024x512), one run
# with the test VLM server and consensus on, then `curate eval --json` of each map: 2D mIoU,
# 3D mIoU and cross-view consistency, and the consensus decisions from the run record; then
# the same with verify.share_across_views (one verdict per 3D object): the requests saved.
# Usage: tools/bench/consensus.sh [OUT] [SEED...] (release build first; default seeds 7 11 23).
# Prints a Markdown table.
set -euo pipefail
out=${1:-out/bench-consensus}
shift || true
seeds=("$@")
[ ${#seeds[@]} -gt 0 ] || seeds=(7 11 23)
bin=${CURATE_BENCH_BIN:-./target/release/curate}
port=${CURATE_BENCH_PORT:-18093}
scenes=${SCENES:-4}
panos=${PANOS:-4}
url="http://127.0.0.1:$port/v1"
rm -rf "$out"
mkdir -p "$out"
./target/release/curate-test-vlm --port "$port" 2>/dev/null &
server=$!
trap 'kill $server 2>/dev/null || true' EXIT
for _ in $(seq 50); do curl -sf "$url/models" >/dev/null 2>&1 && break; sleep 0.1; done

for seed in "${seeds[@]}"; do
  in="$out/in-$seed"
  w="$out/w-$seed"
  "$bin" synth --layout realsee3d --out "$in" --scenes "$scenes" --panos "$panos" \
    --width 1024 --seed "$seed" >/dev/null
  "$bin" run --input "$in" --out "$w" --config configs/fixtures.toml \
    --set verify.base_url="$url" --set consensus.enabled=true --quiet
  for stage in raw matched verified consensus; do
    "$bin" eval --out "$w" --gt "$in" --dataset synth --stage "$stage" --json \
      > "$out/$seed-$stage.json"
  done
  cp "$(ls -d "$w"/runs/*.json | tail -1)" "$out/$seed-run.json"
  "$bin" run --input "$in" --out "$w-share" --config configs/fixtures.toml \
    --set verify.base_url="$url" --set consensus.enabled=true \
    --set verify.share_across_views=true --quiet
  "$bin" eval --out "$w-share" --gt "$in" --dataset synth --stage consensus --json \
    > "$out/$seed-shared.json"
  cp "$(ls -d "$w-share"/runs/*.json | tail -1)" "$out/$seed-shared-run.json"
done

python3 - "$out" "$scenes" "$panos" "${seeds[@]}" <<'PY'
import json, sys
out, scenes, panos, seeds = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
print("| seed | map | 2D mIoU | 3D mIoU | cross-view consistency |")
print("|---|---|---|---|---|")
for seed in seeds:
    for stage in ["raw", "matched", "verified", "consensus"]:
        r = json.load(open(f"{out}/{seed}-{stage}.json"))
        mv = r["multi_view"]
        print(f"| {seed} ({scenes}×{panos}) | {stage} | {100 * r['miou']:.2f} | "
              f"{100 * mv['miou_3d']:.2f} | {100 * mv['consistency']:.2f}% |")
print()
print("| seed | confirmed | flagged | unseen | filled masks | filled pixels | consensus busy (ms) | pairs |")
print("|---|---|---|---|---|---|---|---|")
for seed in seeds:
    t = json.load(open(f"{out}/{seed}-run.json"))["totals"]["consensus"]
    s = t["stats"]
    print(f"| {seed} | {s['confirmed']:.0f} | {s['flagged']:.0f} | {s['unseen']:.0f} | "
          f"{s['filled']:.0f} | {s['filled_pixels']:.0f} | {t['busy_ms']} | {s['neighbours']:.0f} |")
print()
print("| seed | verdict requests, every mask asked | with share_across_views | saved | "
      "shared masks removed | consensus 2D mIoU | 3D mIoU | consistency |")
print("|---|---|---|---|---|---|---|---|")
for seed in seeds:
    a = json.load(open(f"{out}/{seed}-run.json"))["totals"]
    b = json.load(open(f"{out}/{seed}-shared-run.json"))["totals"]
    need = a["verify"]["stats"]["asked"] + a["verify"]["stats"]["cached"]
    got = b["verify"]["stats"]["asked"] + b["verify"]["stats"]["cached"]
    shared = b["verify"]["stats"].get("shared", 0)
    removed = b["consensus"]["stats"].get("shared_removed", 0)
    c = json.load(open(f"{out}/{seed}-consensus.json"))
    r = json.load(open(f"{out}/{seed}-shared.json"))
    def figs(x):
        return (f"{100 * x['miou']:.2f}", f"{100 * x['multi_view']['miou_3d']:.2f}",
                f"{100 * x['multi_view']['consistency']:.2f}%")
    (m0, d0, c0), (m1, d1, c1) = figs(c), figs(r)
    print(f"| {seed} | {need:.0f} | {got:.0f} | {shared:.0f} ({100 * shared / need:.1f}%) | "
          f"{removed:.0f} | {m0} → {m1} | {d0} → {d1} | {c0} → {c1} |")
PY
