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
