#!/usr/bin/env bash
# The intrinsic program as a user meets it: bad input is refused with the usage and a non-zero
# exit; both methods run end to end and write curve.csv (with its header), summary.json and
# the checkpoints; the same seed gives the same curve.
set -euo pipefail
intrinsic=$1
program=$intrinsic
source "$(dirname "$0")/cli_harness.sh"
expect_refusal "unknown option '--bogus'" --bogus 1
expect_refusal "usage: intrinsic" --bogus 1
expect_refusal "unknown environment 'moon'" --env moon --out "$work/x"
expect_refusal "--method must be ppo or intrinsic-ppo" --method sac --out "$work/x"
expect_refusal "--steps needs an integer" --steps ten --out "$work/x"
expect_refusal "--steps needs an integer" --steps 100 --out "$work/x"
expect_refusal "needs a value" --seed
expect_refusal "--behaviour-epsilon needs a number in \[0, 1\]" --behaviour-epsilon 1.5 --out "$work/x"
expect_refusal "unknown option '--resume'" --resume "$work/x"
expect_refusal "--value-clip must be on or off" --value-clip maybe --out "$work/x"
expect_refusal "--behaviour must be" --behaviour oracle --out "$work/x"

for method in ppo intrinsic-ppo; do
  "$intrinsic" --method "$method" --steps 2048 --seed 1 --dynamics-data 2000 --dynamics-epochs 1 --behaviour-steps 1024 --quiet \
    --out "$work/$method" > /dev/null 2>&1 || fail "--method $method did not run"
  head -1 "$work/$method/curve.csv" | grep -qx "step,success_ratio,episode_return,wall_seconds" ||
    fail "$method: curve.csv header"
  [[ $(wc -l < "$work/$method/curve.csv") -eq 5 ]] || fail "$method: expected 4 rows (2048 / 512)"
  grep -q "\"method\": \"$method\"" "$work/$method/summary.json" || fail "$method: summary.json"
  [[ -s "$work/$method/policy.safetensors" ]] || fail "$method: no policy checkpoint"
done
[[ -s "$work/intrinsic-ppo/dynamics.safetensors" && -s "$work/intrinsic-ppo/encoder.safetensors" ]] ||
  fail "intrinsic-ppo: no model checkpoints"

# Past the report: pointmass-rooms as a sparse-reward task, the displacement model as P.
expect_refusal "--behaviour shortest-path is for the gridworld" --env pointmass-rooms --behaviour shortest-path \
  --out "$work/x"
"$intrinsic" --env pointmass-rooms --method intrinsic-ppo --steps 2048 --seed 1 --dynamics-data 2000 \
  --dynamics-epochs 1 --behaviour-steps 1024 --quiet --out "$work/rooms" > /dev/null 2>&1 ||
  fail "pointmass-rooms intrinsic-ppo did not run"
[[ $(wc -l < "$work/rooms/curve.csv") -eq 5 && -s "$work/rooms/dynamics.safetensors" ]] ||
  fail "pointmass-rooms: curve or dynamics checkpoint missing"
grep -q '"env": "pointmass-rooms"' "$work/rooms/summary.json" || fail "pointmass-rooms: summary.json"
grep -q '"dynamics_step_rms": [0-9]' "$work/rooms/summary.json" || fail "pointmass-rooms: no step error in summary.json"

"$intrinsic" --method ppo --steps 2048 --seed 1 --quiet --out "$work/again" > /dev/null 2>&1
cmp -s <(cut -d, -f1-3 "$work/ppo/curve.csv") <(cut -d, -f1-3 "$work/again/curve.csv") ||
  fail "the same seed gave a different curve"
echo "intrinsic CLI: all checks passed"
