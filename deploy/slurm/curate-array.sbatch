#!/usr/bin/env bash
# curate as a Slurm job array: one task per shard, one GPU per task, all tasks writing into
# one --out on a shared filesystem. Each task takes its shard from SLURM_ARRAY_TASK_ID /
# SLURM_ARRAY_TASK_COUNT (a stable hash of dataset/scene/image, so adding images never moves
# the others); a task that dies can simply be resubmitted: finished items are skipped.
#
#   sbatch --array=0-31 deploy/slurm/curate-array.sbatch
#
# Settings come from the environment (sbatch --export=ALL,CURATE_INPUT=…):
#   CURATE_BIN        curate binary                  (default: curate on PATH)
#   CURATE_INPUT      input dataset root             (required)
#   CURATE_OUT        shared work directory          (required)
#   CURATE_CONFIG     config file                    (default: configs/paper.toml)
#   CURATE_PROVIDERS  ONNX Runtime providers, TOML   (default: ["cuda", "cpu"])
#   CURATE_VLM_URLS   VLM endpoints, TOML list       (default: the config's verify.base_url)
#   ORT_DYLIB_PATH    libonnxruntime from onnxruntime-gpu (see docs/models.md)
#   CURATE_VLM_API_KEY  API key of the VLM servers, if they need one
#SBATCH --job-name=curate
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem=32G
#SBATCH --gpus-per-task=1
#SBATCH --time=24:00:00
#SBATCH --output=curate-%A_%a.log
set -euo pipefail
: "${CURATE_INPUT:?set CURATE_INPUT to the dataset root}"
: "${CURATE_OUT:?set CURATE_OUT to the shared work directory}"
bin=${CURATE_BIN:-curate}
args=(run --input "$CURATE_INPUT" --out "$CURATE_OUT" --config "${CURATE_CONFIG:-configs/paper.toml}" --log
      --set "runtime.providers=${CURATE_PROVIDERS:-[\"cuda\", \"cpu\"]}")
if [ -n "${CURATE_VLM_URLS:-}" ]; then
  args+=(--set "verify.base_url=$CURATE_VLM_URLS")
fi
echo "task ${SLURM_ARRAY_TASK_ID:-?} of ${SLURM_ARRAY_TASK_COUNT:-?} on $(hostname -s)"
set +e
"$bin" "${args[@]}"
code=$?
set -e
# 3 = some items failed (they are listed in the run record and by `curate status`); the
# others are done. Report it without failing the whole array.
if [ "$code" = 3 ]; then
  echo "some items failed; see curate status --out $CURATE_OUT"
  exit 0
fi
exit "$code"
