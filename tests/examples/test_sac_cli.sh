#!/usr/bin/env bash
# The sac program as a user meets it: bad input is refused with the usage and a non-zero exit;
# a short run on each environment writes its files; a run killed at any moment resumes from its
# last checkpoint (taken mid-episode: the episode in progress is restored) and ends exactly
# where an uninterrupted run with the same seed ends: byte-identical weights, the same curve and
# summary apart from the wall-clock and throughput figures.
set -euo pipefail
sac=$1
program=$sac
source "$(dirname "$0")/cli_harness.sh"
expect_refusal "unknown option '--bogus'" --bogus 1
expect_refusal "usage: sac" --bogus 1
expect_refusal "unknown environment 'moon'" --env moon --out "$work/x"
expect_refusal "--steps needs an integer" --steps ten --out "$work/x"
expect_refusal "--steps needs an integer" --steps -5 --out "$work/x"
expect_refusal "--eval-episodes needs an integer >= 1" --eval-episodes 0 --out "$work/x"
expect_refusal "--save-every must be a multiple of --eval-every" --eval-every 300 --save-every 500 --out "$work/x"
expect_refusal "needs a value" --seed
expect_refusal "unexpected argument 'hopper'" hopper
expect_refusal "cannot resume" --resume "$work/nothing-here"
"$sac" --help | grep -q -- "--eval-every" || fail "--help does not list the options"

# Every environment runs end to end: random warm-up, then updates, three evaluations.
for env in hopper halfcheetah walker2d; do
  "$sac" --env "$env" --steps 600 --warmup 300 --eval-every 300 --eval-episodes 1 --seed 1 --quiet \
    --out "$work/$env" > /dev/null 2>&1 || fail "sac --env $env did not run"
  head -1 "$work/$env/curve.csv" | grep -q "^step,eval_return,eval_return_std,eval_length,d4rl_score,episode_return," ||
    fail "$env: curve.csv header"
  [[ $(cut -d, -f1 "$work/$env/curve.csv" | tail -n +2 | tr '\n' ' ') == "0 300 600 " ]] ||
    fail "$env: expected evaluations at steps 0, 300, 600: $(cat "$work/$env/curve.csv")"
  grep -q "\"env\": \"$env\"" "$work/$env/summary.json" || fail "$env: summary.json names another env"
  grep -q '"gradient_steps": 300,' "$work/$env/summary.json" || fail "$env: expected 300 updates"
  for key in final_eval_return final_d4rl_score updates_per_second env_steps_per_second peak_rss_mb; do
    grep -q "\"$key\"" "$work/$env/summary.json" || fail "$env: summary.json lacks $key"
  done
  [[ -s "$work/$env/agent.safetensors" && -s "$work/$env/checkpoint.safetensors" ]] || fail "$env: no weights or checkpoint"
done
expect_refusal "--seed cannot change on --resume" --resume "$work/hopper" --seed 9

# kill_and_resume NAME ARGS...: killed once its curve has 6 rows (evaluations at 0..1000, updates
# running since 600), then resumed: the same weights, curve and summary as an uninterrupted run.
kill_and_resume() {
  local name=$1; shift
  "$sac" "$@" --out "$work/$name-whole" > /dev/null 2>&1 || fail "$name: the uninterrupted run failed"
  run_and_kill "$work/$name-killed" 7 "$@" --out "$work/$name-killed"
  "$sac" --resume "$work/$name-killed" > /dev/null 2>&1 || fail "$name: the resumed run failed"
  cmp -s "$work/$name-whole/agent.safetensors" "$work/$name-killed/agent.safetensors" ||
    fail "$name: resumed weights differ"
  # Same curve apart from wall-clock (the last column): rows of the killed session are replaced, not repeated.
  cut -d, -f1-11 "$work/$name-whole/curve.csv" > "$work/a.csv"
  cut -d, -f1-11 "$work/$name-killed/curve.csv" > "$work/b.csv"
  cmp -s "$work/a.csv" "$work/b.csv" || fail "$name: resumed curve differs: $(diff "$work/a.csv" "$work/b.csv" | head)"
  local timing='wall_seconds|per_second|resumed|peak_rss_mb'
  grep -Ev "$timing" "$work/$name-whole/summary.json" > "$work/a.json"
  grep -Ev "$timing" "$work/$name-killed/summary.json" > "$work/b.json"
  cmp -s "$work/a.json" "$work/b.json" || fail "$name: resumed summary differs: $(diff "$work/a.json" "$work/b.json")"
  grep -q '"resumed": true' "$work/$name-killed/summary.json" || fail "$name: summary does not say resumed"
}
# Hopper ends episodes when it falls (checkpoints land anywhere in an episode); HalfCheetah's
# are always 1000 steps, so every checkpoint below falls inside one.
kill_and_resume hopper --env hopper --steps 1400 --warmup 600 --eval-every 200 --eval-episodes 1 --seed 5 --quiet
kill_and_resume halfcheetah --env halfcheetah --steps 1400 --warmup 600 --eval-every 200 --eval-episodes 1 --seed 6 --quiet

# Resuming a finished run changes nothing: the same weights and curve come out again.
cp "$work/hopper-whole/agent.safetensors" "$work/agent-before.safetensors"
cut -d, -f1-11 "$work/hopper-whole/curve.csv" > "$work/curve-before.csv"
"$sac" --resume "$work/hopper-whole" --quiet > /dev/null 2>&1 || fail "resuming a finished run failed"
cmp -s "$work/agent-before.safetensors" "$work/hopper-whole/agent.safetensors" || fail "a finished run changed on --resume"
cmp -s <(cut -d, -f1-11 "$work/hopper-whole/curve.csv") "$work/curve-before.csv" ||
  fail "a finished run's curve changed on --resume"
echo "test_sac_cli: passed"
