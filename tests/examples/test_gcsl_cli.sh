#!/usr/bin/env bash
# The gcsl program as a user meets it: bad input is refused with the usage and a non-zero
# exit; a run killed at any moment resumes from its last checkpoint and ends exactly where
# an uninterrupted run with the same seed ends (the final weights are byte-identical).
set -euo pipefail
gcsl=$1
program=$gcsl
source "$(dirname "$0")/cli_harness.sh"
expect_refusal "unknown option '--bogus'" --bogus 1
expect_refusal "usage: gcsl" --bogus 1
expect_refusal "unknown environment 'moon'" --env moon --out "$work/x"
expect_refusal "unknown policy 'rnn'" --policy rnn --out "$work/x"
expect_refusal "unknown or repeated policy option '+foo'" --policy gated+foo --out "$work/x"
expect_refusal "unknown or repeated policy option '+vr'" --policy gated+vr+vr --out "$work/x"
expect_refusal "+vr is for the transformer policies" --policy mlp+vr --out "$work/x"
expect_refusal "--steps needs an integer" --steps ten --out "$work/x"
expect_refusal "--steps needs an integer" --steps -5 --out "$work/x"
expect_refusal "needs a value" --seed
expect_refusal "cannot resume" --resume "$work/nothing-here"

# Every environment of the help text runs end to end (a short run: random phase, first updates).
for env in pointmass-empty pointmass-rooms lunar pusher door; do
  "$gcsl" --env "$env" --steps 1200 --eval-every 600 --eval-episodes 2 --quiet --out "$work/$env" > /dev/null 2>&1 ||
    fail "gcsl --env $env did not run"
  grep -q "\"env\": \"$env\"" "$work/$env/summary.json" || fail "--env $env: summary.json names another env"
done

# Every policy preset trains (a few hundred gradient steps) and writes its weights.
for policy in mlp+tgt full-s full-l full-s-goal-last full-l-goal-last+vr constrained+vr base concat film gated+tgt+vr; do
  "$gcsl" --policy "$policy" --steps 1200 --eval-every 600 --eval-episodes 2 --quiet --out "$work/$policy" \
    > /dev/null 2>&1 || fail "gcsl --policy $policy did not run"
  grep -q "\"policy\": \"$policy\"" "$work/$policy/summary.json" || fail "--policy $policy: wrong summary"
done
[[ -f "$work/gated+tgt+vr/target.safetensors" ]] || fail "+tgt wrote no target.safetensors"

# kill_and_resume NAME ARGS...: a run killed once its curve has 4 rows, then resumed, ends with
# the same weights and curve as an uninterrupted run.
kill_and_resume() {
  local name=$1; shift
  "$gcsl" "$@" --out "$work/$name-whole" > /dev/null 2>&1
  run_and_kill "$work/$name-killed" 4 "$@" --out "$work/$name-killed"
  "$gcsl" --resume "$work/$name-killed" > /dev/null 2>&1
  for weights in policy target; do
    [[ -f "$work/$name-whole/$weights.safetensors" ]] || continue
    cmp -s "$work/$name-whole/$weights.safetensors" "$work/$name-killed/$weights.safetensors" ||
      fail "$name: resumed $weights weights differ"
  done
  # Same curve apart from wall-clock: rows of the interrupted session are replaced, not repeated.
  cut -d, -f1-4,6- "$work/$name-whole/curve.csv" > "$work/a.csv"
  cut -d, -f1-4,6- "$work/$name-killed/curve.csv" > "$work/b.csv"
  cmp -s "$work/a.csv" "$work/b.csv" || fail "$name: resumed curve differs: $(diff "$work/a.csv" "$work/b.csv" | head)"
  grep -q '"resumed": true' "$work/$name-killed/summary.json" || fail "$name: summary does not say resumed"
}
kill_and_resume mlp --env pointmass-empty --policy mlp --steps 6000 --seed 3 --eval-every 1000 --eval-episodes 5 --quiet
# The transformer's checkpoint also holds its EMA target and its dropout streams.
kill_and_resume gated --env pointmass-empty --policy gated+tgt+vr --steps 2000 --seed 4 --eval-every 400 \
  --eval-episodes 2 --quiet
# A resume continues the saved run: a flag that would make it another run is refused.
expect_refusal "--env cannot change on --resume" --resume "$work/mlp-killed" --env door
grep -q '"final_success_ratio"' "$work/mlp-whole/summary.json" || fail "summary lacks final_success_ratio"

# --evaluate DIR: the saved acting network on fresh episodes, the same each time, the run untouched.
evaluate_twice() {  # folder expected-text: prints the goal sensitivity
  local before; before=$(cat "$1"/* | md5sum)
  "$gcsl" --evaluate "$1" --eval-episodes 20 > "$work/e1.txt" 2>&1 || fail "--evaluate $1 failed: $(cat "$work/e1.txt")"
  "$gcsl" --evaluate "$1" --eval-episodes 20 > "$work/e2.txt" 2>&1
  cmp -s "$work/e1.txt" "$work/e2.txt" || fail "--evaluate $1 is not repeatable"
  grep -q -- "$2" "$work/e1.txt" || fail "--evaluate $1 did not say '$2': $(cat "$work/e1.txt")"
  [[ "$(cat "$1"/* | md5sum)" == "$before" ]] || fail "--evaluate changed $1"
  sed -n 's/.*goal sensitivity \([0-9.]*\).*/\1/p' "$work/e1.txt"
}
# Trained weights, not the initialisation's, act: untrained transformers measured 0-0.012 goal sensitivity.
for run in "mlp-whole:at step 6000 (policy acting), 20 episodes: success ratio" \
           "gated-whole:at step 2000 (target network acting), 20 episodes: success ratio"; do
  sensitivity=$(evaluate_twice "$work/${run%%:*}" "${run#*:}")
  awk -v s="$sensitivity" 'BEGIN { exit !(s > 0.2) }' || fail "--evaluate ${run%%:*}: goal sensitivity $sensitivity"
done
"$gcsl" --evaluate "$work/mlp-whole" --eval-episodes 20 > "$work/e3.txt"
"$gcsl" --evaluate "$work/mlp-whole" --seed 9 --eval-episodes 20 > "$work/e4.txt"
cmp -s "$work/e3.txt" "$work/e4.txt" && fail "--evaluate --seed 9 gave the episodes of the run's seed"
expect_refusal "cannot evaluate" --evaluate "$work/nothing-here"
expect_refusal "--env cannot change on --evaluate" --evaluate "$work/mlp-whole" --env door
expect_refusal "--resume and --evaluate cannot go together" --evaluate "$work/mlp-whole" --resume "$work/mlp-whole"
echo "test_gcsl_cli: passed"
