# Shared by the reproduce scripts: run_grid ENV STEPS EVAL_EVERY POLICY... runs every policy with
# seeds $SEEDS (default "0 1 2") into runs/reproduce/ENV-POLICY-SEED, $JOBS (default 2) at a time,
# skipping finished runs and resuming interrupted ones; then plot_figure NAME FOLDERS... draws
# them (success ratio and final distance, mean and spread over seeds) into docs/figures/NAME.png
# and prints the table. Each finished run's curve.csv and summary.json are also kept in
# docs/runs/ENV-POLICY-SEED (a few KB, committed), so a figure can be redrawn and a table checked
# on a machine that never ran it; the scripts plot from there. Collection after the random phase
# samples the softmax, as the report's transformer runs did ("explore"); COLLECTION=greedy
# overrides. A script that runs fewer steps than the report sets `tag` (e.g. tag=300k): its
# folders are then ENV-TAG-POLICY-SEED, apart from the full-length runs.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
gcsl=${GCSL:-$root/build/examples/gcsl}
seeds=${SEEDS:-0 1 2}
jobs=${JOBS:-2}
collection=${COLLECTION:-sample}
[[ -x "$gcsl" ]] || { echo "build gcsl first: scripts/test (or cmake --build build --target gcsl)" >&2; exit 1; }

run_one() {  # env steps eval_every policy seed
  local out="$root/runs/reproduce/$1${tag:+-$tag}-$4-$5"
  if [[ -f "$out/summary.json" ]]; then keep_record "$out"; return 0; fi
  if [[ -f "$out/checkpoint.safetensors" ]]; then
    "$gcsl" --resume "$out" --quiet > "$out.log" 2>&1
  else
    "$gcsl" --env "$1" --policy "$4" --steps "$2" --eval-every "$3" --seed "$5" --collection "$collection" \
      --out "$out" --quiet > "$out.log" 2>&1
  fi
  keep_record "$out"
  echo "done: $1 $4 seed $5: $(grep -o '"final_success_ratio": [0-9.]*' "$out/summary.json")"
}

keep_record() {  # run folder: copies its curve and summary into docs/runs/
  local record="$root/docs/runs/$(basename "$1")"
  mkdir -p "$record"
  cp "$1/curve.csv" "$1/summary.json" "$record/"
}

run_grid() {  # env steps eval_every policy...
  local env=$1 steps=$2 every=$3
  shift 3
  mkdir -p "$root/runs/reproduce"
  for policy in "$@"; do
    for seed in $seeds; do
      while (( $(jobs -rp | wc -l) >= jobs )); do wait -n; done
      run_one "$env" "$steps" "$every" "$policy" "$seed" &
    done
  done
  wait
}

plot_figure() {  # name folders...
  local name=$1
  shift
  mkdir -p "$root/docs/figures"
  "$root/scripts/plot_curves" "$@" -o "$root/docs/figures/$name.png"
  "$root/scripts/summarize_runs" "$@"
}
