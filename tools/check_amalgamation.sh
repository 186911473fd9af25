#!/bin/sh
# ppdsbi.h must be exactly what tools/amalgamate.sh makes of src/: users
# vendor the single header, so a header that lags src/ ships code nobody
# tested. Compares a fresh amalgamation with the committed ppdsbi.h (git
# HEAD) when src/ has no uncommitted changes, else with the working-tree
# ppdsbi.h (which `make` regenerates; commit it together with src/).
# Exit 0 when they agree, 1 (with a diff summary) when not.
set -eu
cd "$(dirname "$0")/.."
fresh=$(mktemp); ref=$(mktemp)
trap 'rm -f "$fresh" "$ref"' EXIT
./tools/amalgamate.sh "$fresh"
what="ppdsbi.h (working tree)"
cp ppdsbi.h "$ref"
if command -v git >/dev/null 2>&1 && git rev-parse --git-dir >/dev/null 2>&1 &&
   git cat-file -e HEAD:ppdsbi.h 2>/dev/null && git diff --quiet HEAD -- src tools/amalgamate.sh; then
  git show HEAD:ppdsbi.h > "$ref"
  what="ppdsbi.h as committed (HEAD)"
fi
if cmp -s "$fresh" "$ref"; then
  echo "check_amalgamation: $what equals a fresh amalgamation of src/"
  exit 0
fi
echo "check_amalgamation: $what differs from a fresh amalgamation of src/ (run make and commit ppdsbi.h):"
diff "$ref" "$fresh" | head -20
exit 1
