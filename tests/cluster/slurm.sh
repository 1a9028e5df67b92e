#!/usr/bin/env bash
# The shipped Slurm job array (assets/cluster/sweep.sbatch) on a real,
# single-node Slurm: starts munged, slurmctld and slurmd with a configuration
# of its own in a temporary directory (cgroup-free: proctrack/linuxproc,
# task/none), submits the sbatch file as a 3-task array, waits for the array
# and the merge job it submits, and compares the merged table with an
# unsharded run of the same sweep (measured-time columns left out). Stops
# the daemons it started, whatever happens.
#
#   bash tests/cluster/slurm.sh                 # uses target/release/mpclab
#   MPCLAB=path/to/mpclab bash tests/cluster/slurm.sh
#
# Needs root and Debian's slurmctld, slurmd and munge packages; installs
# them with apt-get when they are missing. Also checks that the Kubernetes
# Job file parses as YAML when python3 has the yaml module.
set -euo pipefail
cd "$(dirname "$0")/../.."
repo=$PWD

mpclab=${MPCLAB:-${CARGO_TARGET_DIR:-target}/release/mpclab}
case "$mpclab" in /*) ;; *) mpclab=$repo/$mpclab ;; esac
if [ ! -x "$mpclab" ]; then
    echo "slurm.sh: no mpclab binary at $mpclab (cargo build --release first)" >&2
    exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "slurm.sh: needs root (it starts munged, slurmctld and slurmd)" >&2
    exit 1
fi
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null ||
    ! command -v munged >/dev/null || ! command -v sbatch >/dev/null; then
    echo "== installing slurmctld slurmd munge (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends slurmctld slurmd slurm-client munge >/dev/null
fi
# Packages may start their own daemons with the system's configuration
# (on machines with an init system); this test runs its own beside them on
# other ports and sockets, and stops only those.

work=$(mktemp -d /tmp/mpclab-slurm.XXXXXX)
chmod 755 "$work"
pids=()
cleanup() {
    local status=$?
    for pid in "${pids[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        for _ in $(seq 50); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -9 "$pid" 2>/dev/null || true
    done
    if [ "$status" -ne 0 ]; then
        echo "== slurm.sh failed (exit $status); logs in $work" >&2
    else
        rm -rf "$work"
    fi
}
trap cleanup EXIT

show_state() {
    echo "== squeue" >&2
    squeue -a 2>&1 | head -40 >&2 || true
    echo "== scontrol show jobs" >&2
    scontrol show jobs 2>&1 | grep -E 'JobId=|JobState=|Reason=' | head -60 >&2 || true
    for f in "$work"/*.log "$work"/out/*.log; do
        [ -f "$f" ] || continue
        echo "== $f" >&2
        tail -30 "$f" >&2
    done
}

# --- munge ------------------------------------------------------------------
mkdir -p "$work/munge" "$work/state" "$work/spool" "$work/out"
chmod 755 "$work/munge"
mungekey -c -f -k "$work/munge/munge.key" >/dev/null 2>&1 ||
    dd if=/dev/urandom of="$work/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$work/munge/munge.key"
socket=$work/munge/munge.socket
munged --foreground --force --key-file="$work/munge/munge.key" --socket="$socket" \
    --pid-file="$work/munge/munged.pid" --log-file="$work/munge/munged.log" \
    --seed-file="$work/munge/munged.seed" >"$work/munge/munged.out" 2>&1 &
pids+=($!)
for _ in $(seq 50); do
    [ -S "$socket" ] && break
    sleep 0.1
done
[ -S "$socket" ] || { echo "munged did not start" >&2; cat "$work/munge/munged.log" >&2; exit 1; }

# --- slurm.conf for this host ---------------------------------------------
host=$(hostname -s)
cpus=$(nproc)
# Ports of our own, so a system Slurm (if any) is left alone.
ctld_port=$((17000 + RANDOM % 2000))
export SLURM_CONF=$work/slurm.conf
cat >"$SLURM_CONF" <<CONF
ClusterName=mpclabci
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$((ctld_port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
ReturnToService=2
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=1000 State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
# An empty cgroup.conf keeps slurmd from looking for cgroup settings.
: >"$work/cgroup.conf"

slurmctld -D -i -f "$SLURM_CONF" >"$work/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -f "$SLURM_CONF" -N "$host" >"$work/slurmd.out" 2>&1 &
pids+=($!)

t0=$(date +%s)
until sinfo -h -o '%T' 2>/dev/null | grep -qE '^(idle|mixed)'; do
    if [ $(($(date +%s) - t0)) -gt 60 ]; then
        echo "slurm did not come up within 60 s" >&2
        sinfo 2>&1 >&2 || true
        tail -20 "$work/slurmctld.log" "$work/slurmd.log" "$work"/*.out >&2 || true
        exit 1
    fi
    sleep 0.5
done
echo "== slurm up on $host ($cpus CPUs) after $(($(date +%s) - t0)) s"

# --- the sweep ----------------------------------------------------------------
# The 24-cell grid of tests/sweep.rs.
args="--plant sine,hump --sigma 0.1:0.3:0.1 --a 1,2 --horizon 3,5 --controllers init,static,opt --runs 6 --steps 4 --x0=-1,0.5 --seed 3"
strip_env() { env -u SLURM_ARRAY_TASK_ID -u SLURM_ARRAY_TASK_MIN -u SLURM_ARRAY_TASK_MAX \
    -u SLURM_ARRAY_TASK_COUNT -u SLURM_ARRAY_TASK_STEP -u JOB_COMPLETION_INDEX "$@"; }

cd "$work/out"
array_id=$(MPCLAB=$mpclab SWEEP_DIR=$work/sweep SWEEP_OUT=$work/merged SWEEP_ARGS=$args \
    sbatch --parsable --array=1-3 --cpus-per-task=1 "$repo/assets/cluster/sweep.sbatch")
array_id=${array_id%%;*}
echo "== submitted array job $array_id"

# Meanwhile, the same sweep in one process.
strip_env "$mpclab" sweep $args --quiet --out "$work/ref"
strip_env "$mpclab" merge "$work/ref" --out "$work/ref-merged" --quiet

t0=$(date +%s)
jobfile=$work/sweep/merge-$array_id.jobid
merge_id=
while :; do
    if [ -z "$merge_id" ] && [ -s "$jobfile" ]; then
        merge_id=$(cat "$jobfile")
        echo "== merge job $merge_id"
    fi
    if [ -n "$merge_id" ] && [ -z "$(squeue -h -j "$array_id,$merge_id" 2>/dev/null)" ]; then
        break
    fi
    if [ $(($(date +%s) - t0)) -gt 180 ]; then
        echo "the jobs did not finish within 180 s" >&2
        show_state
        exit 1
    fi
    sleep 1
done

states=$(scontrol show job "$array_id" | grep -oE 'JobState=[A-Z_]+' | sort | uniq -c)
merge_state=$(scontrol show job "$merge_id" | grep -oE 'JobState=[A-Z_]+')
echo "== array tasks: $(echo $states); merge: $merge_state"
tasks=$(scontrol show job "$array_id" | grep -c 'JobState=COMPLETED' || true)
if [ "$tasks" -ne 3 ] || [ "$merge_state" != JobState=COMPLETED ]; then
    echo "expected 3 completed array tasks and a completed merge" >&2
    show_state
    exit 1
fi
for i in 1 2 3; do
    log=$work/out/mpclab-sweep-${array_id}_$i.log
    grep -q "SLURM_ARRAY_TASK_ID=$i of 3 tasks starting at 1" "$log" || {
        echo "$log does not say which shard it ran" >&2
        cat "$log" >&2
        exit 1
    }
done

# The tables without their measured-time columns.
no_times() {
    awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) keep[i] = ($i !~ /time/) }
        { s = ""; for (i = 1; i <= NF; i++) if (keep[i]) s = s (s == "" ? "" : ",") $i; print s }' "$1"
}
if ! diff <(no_times "$work/ref-merged/sweep.csv") <(no_times "$work/merged/sweep.csv") >"$work/diff.txt"; then
    echo "the merged table of the Slurm array differs from the unsharded run:" >&2
    head -20 "$work/diff.txt" >&2
    exit 1
fi
rows=$(($(wc -l <"$work/merged/sweep.csv") - 1))
echo "== Slurm array (3 tasks) + merge job: $rows rows, identical to the unsharded run apart from time columns"

# --- the Kubernetes Job file parses ---------------------------------------------
if python3 -c 'import yaml' 2>/dev/null; then
    python3 - "$repo/assets/cluster/sweep-job.yaml" <<'PY'
import sys, yaml
docs = list(yaml.safe_load_all(open(sys.argv[1])))
job = next(d for d in docs if d["kind"] == "Job" and d["metadata"]["name"] == "mpclab-sweep")
spec = job["spec"]
cmd = spec["template"]["spec"]["containers"][0]["command"]
assert spec["completionMode"] == "Indexed", spec
assert cmd[cmd.index("--shards") + 1] == str(spec["completions"]), (cmd, spec["completions"])
print(f"== sweep-job.yaml parses: {len(docs)} documents, an Indexed Job of {spec['completions']}")
PY
else
    echo "== sweep-job.yaml: python3 has no yaml module here, parse check skipped"
fi
