#!/usr/bin/env bash
# The make_dataset program on tiny settings: bad input is refused; a short run writes the three
# datasets and the reference scores, and the reader (make_dataset --inspect, which loads a file
# with data::read_d4rl_hdf5) finds the expected keys and rows, episode flags that agree with the
# observations, and a medium-replay of exactly the medium snapshot's step; a run killed during
# its training and resumed writes the same data; resuming a finished run rewrites nothing.
set -euo pipefail
make_dataset=$1
program=$make_dataset
source "$(dirname "$0")/cli_harness.sh"
expect_refusal "unknown option '--bogus'" --bogus 1
expect_refusal "usage: make_dataset" --bogus 1
expect_refusal "unknown environment 'moon'" --env moon --out "$work/x"
expect_refusal "--transitions needs an integer" --transitions ten --out "$work/x"
expect_refusal "--warmup (2000) must be below --train-steps (2000)" --train-steps 2000 --warmup 2000 --out "$work/x"
expect_refusal "cannot resume" --resume "$work/nothing-here"

tiny=(--train-steps 2000 --warmup 1000 --eval-every 250 --eval-episodes 2 --transitions 300 --reference-episodes 5
      --seed 3 --quiet)
field() { grep "^$2: " <<< "$1" | cut -d' ' -f2; }  # field INSPECT-OUTPUT KEY
json_number() { grep -o "\"$2\": [-0-9.]*" "$1" | head -1 | cut -d' ' -f2; }

"$make_dataset" --env hopper "${tiny[@]}" --out "$work/whole" > /dev/null 2>&1 || fail "the tiny hopper run failed"
reference="$work/whole/hopper_reference-gcrl.json"
[[ -f "$reference" ]] || fail "no hopper_reference-gcrl.json"
for key in random_return expert_return medium_step medium_return; do
  [[ -n "$(json_number "$reference" $key)" ]] || fail "the reference JSON lacks $key: $(cat "$reference")"
done
medium_step=$(json_number "$reference" medium_step)
(( medium_step > 1000 && medium_step <= 2000 && medium_step % 250 == 0 )) ||
  fail "medium_step $medium_step is not a trained evaluation step"
for dataset in expert medium medium-replay; do
  file="$work/whole/hopper_$dataset-gcrl.hdf5"
  [[ -f "$file" ]] || fail "no $file"
  info=$("$make_dataset" --inspect "$file") || fail "the reader refused $file"
  rows=300; qpos=6
  if [[ $dataset == medium-replay ]]; then rows=$medium_step; qpos=0; fi
  [[ $(field "$info" rows) == "$rows" ]] || fail "$dataset: expected $rows rows: $info"
  [[ $(field "$info" obs_dim) == 11 && $(field "$info" act_dim) == 3 ]] || fail "$dataset: widths: $info"
  [[ $(field "$info" next_observations) == yes ]] || fail "$dataset: no next_observations"
  [[ $(field "$info" qpos) == "$qpos" && $(field "$info" qvel) == "$qpos" ]] || fail "$dataset: infos/qpos, qvel: $info"
  [[ $(field "$info" discontinuities) == 0 ]] || fail "$dataset: episode flags disagree with the observations: $info"
  (( $(field "$info" terminals) + $(field "$info" timeouts) > 0 )) || fail "$dataset: no episode ends: $info"
  [[ $(field "$info" metadata/dataset) == "$dataset" ]] || fail "$dataset: metadata/dataset: $info"
  if command -v h5ls > /dev/null; then  # the D4RL keys, as h5py users find them
    keys=$(h5ls -r "$file" | cut -d' ' -f1 | tr '\n' ' ')
    for key in /observations /actions /rewards /next_observations /terminals /timeouts; do
      [[ " $keys " == *" $key "* ]] || fail "$dataset: h5ls finds no $key: $keys"
    done
  fi
  echo "$info" | grep -v '^file:' > "$work/whole-$dataset.txt"
done

# HalfCheetah never falls: every episode ends by its 1000-step timeout.
"$make_dataset" --env halfcheetah "${tiny[@]}" --transitions 1200 --out "$work/cheetah" > /dev/null 2>&1 ||
  fail "the tiny halfcheetah run failed"
info=$("$make_dataset" --inspect "$work/cheetah/halfcheetah_expert-gcrl.hdf5")
[[ $(field "$info" rows) == 1200 && $(field "$info" timeouts) == 1 && $(field "$info" terminals) == 0 ]] ||
  fail "halfcheetah expert: expected 1200 rows and one timeout: $info"
[[ $(field "$info" obs_dim) == 17 && $(field "$info" act_dim) == 6 && $(field "$info" qpos) == 9 ]] ||
  fail "halfcheetah expert widths: $info"
info=$("$make_dataset" --inspect "$work/cheetah/halfcheetah_medium-replay-gcrl.hdf5")
[[ $(field "$info" terminals) == 0 && $(field "$info" discontinuities) == 0 ]] || fail "halfcheetah medium-replay: $info"

# Killed during training (after its 7th evaluation, updates running since step 1000), then resumed.
run_and_kill "$work/killed/hopper-sac" 7 --env hopper "${tiny[@]}" --out "$work/killed"
[[ ! -f "$work/killed/hopper_reference-gcrl.json" ]] || fail "the killed run had already finished: make it longer"
"$make_dataset" --resume "$work/killed/hopper-sac" > /dev/null 2>&1 || fail "the resumed run failed"
for dataset in expert medium medium-replay; do
  "$make_dataset" --inspect "$work/killed/hopper_$dataset-gcrl.hdf5" | grep -v '^file:' > "$work/killed-$dataset.txt"
  cmp -s "$work/whole-$dataset.txt" "$work/killed-$dataset.txt" ||
    fail "resumed $dataset differs: $(diff "$work/whole-$dataset.txt" "$work/killed-$dataset.txt")"
done
timing='per_second'
cmp -s <(grep -v "$timing" "$reference") <(grep -v "$timing" "$work/killed/hopper_reference-gcrl.json") ||
  fail "resumed reference JSON differs: $(diff "$reference" "$work/killed/hopper_reference-gcrl.json")"

# A finished run resumed: no training, the datasets are kept, the same reference scores come out.
cp "$reference" "$work/reference-before.json"
output=$("$make_dataset" --resume "$work/whole/hopper-sac" 2>&1) || fail "resuming a finished run failed: $output"
grep -q "hopper_expert-gcrl.hdf5 (already written)" <<< "$output" || fail "a finished run rewrote its datasets: $output"
cmp -s <(grep -v "$timing" "$work/reference-before.json") <(grep -v "$timing" "$reference") ||
  fail "a finished run's reference JSON changed on --resume"
echo "test_make_dataset_cli: passed"
