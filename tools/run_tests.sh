#!/bin/bash
# Runs the test binaries (C, implementation-as-C++, ASan+UBSan) and the
# symbol check, and prints one combined last line "N passed, N failed".
set -u
cd "$(dirname "$0")/.."
total_p=0; total_f=0; rc=0
for bin in build/test_all build/test_cxx build/test_san; do
  q=""; [ "$bin" = build/test_all ] || q="--quick"
  echo "== $bin"
  out=$(mktemp)
  "./$bin" $q "$@" 2>&1 | tee "$out"
  st=${PIPESTATUS[0]}
  line=$(grep -E '^[0-9]+ passed, [0-9]+ failed$' "$out" | tail -1)
  rm -f "$out"
  if [ -z "$line" ]; then echo "$bin: crashed or printed no summary (exit $st)"; total_f=$((total_f+1)); rc=1; continue; fi
  p=${line%% passed*}; f=${line#*passed, }; f=${f%% failed}
  total_p=$((total_p+p)); total_f=$((total_f+f))
  [ "$st" = 0 ] || rc=1
done
# No mutable globals, only ppd_ exports (the determinism and style contract):
# one more check, counted like a test.
if [ $# -eq 0 ]; then
  echo "== tools/check_symbols.sh"
  if ./tools/check_symbols.sh; then total_p=$((total_p+1)); else total_f=$((total_f+1)); rc=1; fi
  # ppdsbi.h equals a fresh amalgamation of src/; the CLI calls only the
  # front-door sections. Two more checks, counted like tests.
  for chk in tools/check_amalgamation.sh tools/check_cli_api.sh; do
    echo "== $chk"
    if "./$chk"; then total_p=$((total_p+1)); else total_f=$((total_f+1)); rc=1; fi
  done
fi
echo "$total_p passed, $total_f failed"
exit $rc
