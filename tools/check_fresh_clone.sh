#!/usr/bin/env bash
# Does a fresh clone work on its own?  Clones the repository (committed state of HEAD) into an
# empty temporary folder and runs the README's two commands there: the line after
# "# run the demo" and the line after "# run the tests" (extracted the way .ci/run does).
# Usage: tools/check_fresh_clone.sh [REPO]    (default: the repository this script is in)
# Exit code: 0 if both commands exit 0, else 1.  Keeps the clone only if KEEP=1.
set -uo pipefail
repo=${1:-$(cd "$(dirname "$0")/.." && pwd)}
parent=$(mktemp -d)
clone="$parent/p"
cleanup() { if [ "${KEEP:-0}" = 1 ]; then echo "clone kept in $clone"; else rm -rf "$parent"; fi; }
trap cleanup EXIT
git clone -q "$repo" "$clone" || { echo "check_fresh_clone: git clone $repo failed" >&2; exit 1; }
cd "$clone" || exit 1
echo "clone of $repo at $(git rev-parse --short HEAD) in $clone"
status=0
for marker in "# run the demo" "# run the tests"; do
  cmd=$(sed -n "/^${marker}/{n;p;q}" README.md)
  if [ -z "$cmd" ]; then
    echo "check_fresh_clone: README.md has no line after '${marker}'" >&2
    exit 1
  fi
  echo "+ $cmd"
  start=$SECONDS
  bash -euo pipefail -c "$cmd"
  rc=$?
  echo "== '${marker#\# }' exited $rc after $((SECONDS - start)) s"
  [ "$rc" -eq 0 ] || status=1
done
if [ "$status" -eq 0 ]; then echo "fresh clone: both README commands passed"; else echo "fresh clone: FAILED"; fi
exit "$status"
