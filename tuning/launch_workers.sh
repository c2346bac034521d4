#!/usr/bin/env bash
# Start N tuning workers of one study on this machine and wait for them all.
#
#   tuning/launch_workers.sh N [sb3_cacc tune flags...]
#
# Every worker runs `python -m sb3_cacc.tuning` (= `sb3_cacc tune`) with the same flags, so they
# share one study: on the default journal file (one machine) or on a database given with
# --storage or $SB3_CACC_TUNE_STORAGE (several machines: run this script on each of them, with
# N = the cores you give it, e.g. N=1 per GPU). --n-trials is the budget of the whole study.
# Worker i writes its log to $LOG_DIR/worker_<host>_<i>.log (LOG_DIR defaults to tune_logs).
# Put the database password in ~/.pgpass or $PGPASSWORD, not on the command line.
#
# Exit status: 0 when every worker finished cleanly, else the first non-zero status.
# Ctrl-C / SIGTERM stop every worker (their running trials end as FAIL; run again to continue).
set -euo pipefail

if [[ $# -lt 1 || ! $1 =~ ^[1-9][0-9]*$ ]]; then
  echo "usage: $0 N [sb3_cacc tune flags...]" >&2
  exit 2
fi
n_workers=$1
shift
python=${PYTHON:-python}
log_dir=${LOG_DIR:-tune_logs}
host=$(hostname -s 2>/dev/null || hostname)
mkdir -p "$log_dir"

pids=()
stop() {
  trap - INT TERM
  echo "stopping ${#pids[@]} worker(s)" >&2
  kill -TERM "${pids[@]}" 2>/dev/null || true
  wait || true
  exit 130
}
trap stop INT TERM

for ((i = 0; i < n_workers; i++)); do
  log="$log_dir/worker_${host}_${i}.log"
  "$python" -m sb3_cacc.tuning "$@" >"$log" 2>&1 &
  pids+=($!)
  echo "worker $i: pid $! log $log" >&2
  sleep 1  # stagger the starts: the first worker creates the study
done

status=0
for i in "${!pids[@]}"; do
  if wait "${pids[$i]}"; then
    echo "worker $i: done" >&2
  else
    code=$?
    echo "worker $i: exit status $code; last lines of its log:" >&2
    tail -n 5 "$log_dir/worker_${host}_${i}.log" >&2 || true
    [[ $status -eq 0 ]] && status=$code
  fi
done
exit $status
