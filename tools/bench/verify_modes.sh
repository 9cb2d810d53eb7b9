#!/usr/bin/env bash
# The verifier's modes with an erring judge, on the fixtures: the table of docs/curation.md
# ("Removing or relabelling with an erring judge"). For each judge (the test server's error
# model), one work directory; the modes in turn, so only `verify` and `export` rerun between
# them; `curate eval --json` of the matched and the verified maps after each.
# Usage: tools/bench/verify_modes.sh [OUT] (release build first). Prints a Markdown table.
set -euo pipefail
out=${1:-out/bench-verify-modes}
bin=${CURATE_BENCH_BIN:-./target/release/curate}
port=${CURATE_BENCH_PORT:-18092}
url="http://127.0.0.1:$port/v1"
rm -rf "$out"
mkdir -p "$out"
server=
trap '[ -z "$server" ] || kill $server 2>/dev/null || true' EXIT

# judge name, then the server's error-model flags.
judges=(
  "error-free|--error-rate 0"
  "symmetric 20%|--error-rate 0.2 --error-seed 0"
  "paper-like (5.2% / 80.3%)|--error-rate 0.2 --error-rate-right 0.052 --error-rate-wrong 0.803 --error-seed 0"
)
# mode name, then its --set flags.
modes=(
  "remove (the paper's)|"
  "relabel|--set verify.on_incorrect=\"relabel\""
  "relabel + label_unlabelled|--set verify.on_incorrect=\"relabel\" --set verify.label_unlabelled=true"
  "schema answers|--set verify.answer=\"schema\""
  "schema + relabel + label_unlabelled|--set verify.answer=\"schema\" --set verify.on_incorrect=\"relabel\" --set verify.label_unlabelled=true"
)

for j in "${!judges[@]}"; do
  IFS='|' read -r jname jflags <<<"${judges[$j]}"
  # shellcheck disable=SC2086
  ./target/release/curate-test-vlm --port "$port" $jflags 2>/dev/null &
  server=$!
  for _ in $(seq 50); do curl -sf "$url/models" >/dev/null 2>&1 && break; sleep 0.1; done
  w="$out/judge$j"
  for m in "${!modes[@]}"; do
    IFS='|' read -r mname mflags <<<"${modes[$m]}"
    # shellcheck disable=SC2086
    eval "\"$bin\" run --input fixtures/synth --out \"$w\" --config configs/fixtures.toml \
      --set verify.base_url=$url $mflags --quiet"
    for stage in matched verified; do
      "$bin" eval --out "$w" --gt fixtures/synth --dataset synth --stage "$stage" \
        --config configs/fixtures.toml --json > "$out/j$j-m$m-$stage.json"
    done
    printf '%s\t%s\t%s\n' "$jname" "$mname" "$out/j$j-m$m" >> "$out/index.tsv"
  done
  kill "$server"
  wait "$server" 2>/dev/null || true
  server=
done

python3 - "$out/index.tsv" <<'PY'
import json, sys
rows = [l.rstrip("\n").split("\t") for l in open(sys.argv[1])]
print("| judge | mode | mIoU matched | mIoU verified | wrong removed | correct removed | relabelled right / wrong | kept by class question (right) | recovered |")
print("|---|---|---|---|---|---|---|---|---|")
frac = lambda a, b: f"{a}/{b} ({100 * a / b:.1f}%)" if b else "-"
for judge, mode, prefix in rows:
    m = json.load(open(f"{prefix}-matched.json"))
    v = json.load(open(f"{prefix}-verified.json"))
    s = v["verifier"]
    print(f"| {judge} | {mode} | {100 * m['miou']:.2f} | {100 * v['miou']:.2f} | "
          f"{frac(s['wrong_removed'], s['mislabeled'])} | {frac(s['correct_removed'], s['correct'])} | "
          f"{s['relabelled_right']} / {s['relabelled_wrong']} | {s['reconfirmed']} ({s['reconfirmed_right']}) | {s['recovered']} |")
PY
