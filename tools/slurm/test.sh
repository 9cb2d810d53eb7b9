#!/usr/bin/env bash
# Brings up a single-node Slurm (Debian's slurm-wlm and munge) as root, runs a 3-task
# job array of deploy/slurm/curate-array.sbatch over the synthetic fixtures (fixture models,
# the test VLM server on loopback), checks the labels are byte-identical to a single-process
# run, and stops the daemons (by their pid files) however it ends.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$(pwd)
bin=$root/target/release/curate
tmp=$(mktemp -d /tmp/curate-slurm.XXXXXX)
port=${CURATE_SLURM_VLM_PORT:-$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$root/.venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1.31.1}

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  SUDO=$( [ "$(id -u)" = 0 ] || echo sudo )
  $SUDO apt-get update -qq && $SUDO apt-get install -y -qq slurm-wlm munge >/dev/null
fi
[ "$(id -u)" = 0 ] || { echo "the Slurm test runs the daemons as root"; exit 1; }

cleanup() {
  for p in "$tmp/slurmd.pid" "$tmp/slurmctld.pid" "$tmp/vlm.pid"; do
    [ -f "$p" ] && kill "$(cat "$p")" 2>/dev/null || true
  done
  [ -f /run/munge/munged.pid ] && [ -n "${started_munge:-}" ] && kill "$(cat /run/munge/munged.pid)" 2>/dev/null || true
  sleep 1
  rm -rf "$tmp"
}
trap cleanup EXIT

# munge: a key owned by munge, mode 0400, and munged running as munge.
if [ ! -f /etc/munge/munge.key ]; then
  mkdir -p /etc/munge
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key
mkdir -p /run/munge /var/log/munge /var/lib/munge && chown munge:munge /run/munge /var/log/munge /var/lib/munge
if ! pgrep -x munged >/dev/null; then
  runuser -u munge -- /usr/sbin/munged
  started_munge=1
fi

host=$(hostname -s)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
mkdir -p "$tmp/state" "$tmp/spool"
cat > "$tmp/slurm.conf" <<CONF
ClusterName=curate-test
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
ReturnToService=2
MpiDefault=none
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/slurmctld.log
SlurmdLogFile=$tmp/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$tmp/slurm.conf
/usr/sbin/slurmctld -f "$SLURM_CONF"
/usr/sbin/slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
  sinfo -h -o %t 2>/dev/null | grep -qE '^(idle|mix|alloc)' && break
  sleep 1
done
sinfo

# The test VLM server (test equipment) on loopback.
"$root/target/release/curate-test-vlm" --port "$port" > "$tmp/vlm.log" 2>&1 &
echo $! > "$tmp/vlm.pid"
for _ in $(seq 50); do curl -sf "http://127.0.0.1:$port/v1/models" >/dev/null && break; sleep 0.1; done

common=(--config "$root/configs/fixtures.toml" --set "verify.base_url=http://127.0.0.1:$port/v1" --quiet)
# Reference: one process over everything.
"$bin" run --input "$root/fixtures/synth" --out "$tmp/single" "${common[@]}"

# The job array: the template with its GPU request removed (this node has none) and CPU
# execution, 3 tasks, waiting for all of them.
sed 's/^#SBATCH --gpus-per-task=1$//' deploy/slurm/curate-array.sbatch > "$tmp/array.sbatch"
CURATE_BIN=$bin CURATE_INPUT=$root/fixtures/synth CURATE_OUT=$tmp/sharded \
CURATE_CONFIG=$root/configs/fixtures.toml CURATE_PROVIDERS='["cpu"]' \
CURATE_VLM_URLS="[\"http://127.0.0.1:$port/v1\"]" \
  sbatch --export=ALL --array=0-2 --wait --cpus-per-task=1 --mem=2G --chdir="$tmp" -o "$tmp/task-%a.log" "$tmp/array.sbatch"
for f in "$tmp"/task-*.log; do echo "== $f"; tail -n 3 "$f"; done
"$bin" status --out "$tmp/sharded"
runs=$(ls "$tmp/sharded/runs" | grep -c 'shard-.-of-3')
[ "$runs" = 3 ] || { echo "expected one run record per shard, found $runs"; exit 1; }
if diff -r "$tmp/single/labels" "$tmp/sharded/labels"; then
  echo "slurm test: the 3-task array's labels are byte-identical to a single-process run"
else
  echo "slurm test: labels differ"; exit 1
fi
