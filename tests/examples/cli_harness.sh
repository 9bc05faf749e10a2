# Sourced by the example programs' CLI tests: a scratch folder removed on exit, fail, and
# expect_refusal, which runs "$program" and requires a non-zero exit and a given message.
# The sourcing script sets `program` (the binary under test) first.
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fail() { echo "FAIL: $*" >&2; exit 1; }

expect_refusal() {  # expected-text, arguments...
  local text=$1; shift
  set +e
  "$program" "$@" > "$work/out.txt" 2>&1
  local rc=$?
  set -e
  [[ $rc -ne 0 ]] || fail "$(basename "$program") $* exited 0"
  grep -q -- "$text" "$work/out.txt" || fail "$(basename "$program") $* did not say '$text': $(cat "$work/out.txt")"
}

# run_and_kill DIR ROWS ARGS...: starts "$program" ARGS... in the background, kills it (-9)
# once DIR/curve.csv has ROWS lines, and requires that it left a checkpoint and had not finished.
run_and_kill() {
  local dir=$1 rows=$2; shift 2
  "$program" "$@" > /dev/null 2>&1 &
  local pid=$!
  for _ in $(seq 1 600); do
    if [[ -f "$dir/curve.csv" ]] && (( $(wc -l < "$dir/curve.csv") >= rows )); then break; fi
    sleep 0.05
  done
  kill -9 "$pid" 2> /dev/null || true
  wait "$pid" 2> /dev/null || true
  [[ -f "$dir/checkpoint.safetensors" ]] || fail "$dir: no checkpoint after the kill"
  [[ ! -f "$dir/summary.json" ]] || fail "$dir: the killed run had already finished: make it longer"
}
