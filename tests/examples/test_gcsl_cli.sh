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

args=(--env pointmass-empty --policy mlp --steps 6000 --seed 3 --eval-every 1000 --eval-episodes 5 --quiet)
"$gcsl" "${args[@]}" --out "$work/whole" > /dev/null 2>&1

# Kill a second run with SIGKILL part-way, then resume it.
"$gcsl" "${args[@]}" --out "$work/killed" > /dev/null 2>&1 &
pid=$!
for _ in $(seq 1 200); do
  if [[ -f "$work/killed/curve.csv" ]] && (( $(wc -l < "$work/killed/curve.csv") >= 4 )); then break; fi
  sleep 0.05
done
kill -9 "$pid" 2> /dev/null || true
wait "$pid" 2> /dev/null || true
[[ -f "$work/killed/checkpoint.safetensors" ]] || fail "no checkpoint after the kill"
[[ ! -f "$work/killed/summary.json" ]] || fail "the killed run had already finished: make it longer"
"$gcsl" --resume "$work/killed" > /dev/null 2>&1

cmp -s "$work/whole/policy.safetensors" "$work/killed/policy.safetensors" || fail "resumed weights differ"
# Same curve apart from wall-clock: rows of the interrupted session are replaced, not repeated.
cut -d, -f1-4,6- "$work/whole/curve.csv" > "$work/a.csv"
cut -d, -f1-4,6- "$work/killed/curve.csv" > "$work/b.csv"
cmp -s "$work/a.csv" "$work/b.csv" || fail "resumed curve differs: $(diff "$work/a.csv" "$work/b.csv" | head)"
grep -q '"resumed": true' "$work/killed/summary.json" || fail "summary does not say resumed"
grep -q '"final_success_ratio"' "$work/whole/summary.json" || fail "summary lacks final_success_ratio"
echo "test_gcsl_cli: passed"
