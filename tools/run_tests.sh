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
  # a plain `cc -O2` build of the header runs the CPU's best GEMM kernel
  echo "== tools/check_kernel.sh"
  if ./tools/check_kernel.sh; then total_p=$((total_p+1)); else total_f=$((total_f+1)); rc=1; fi
fi
# The Python package (python/ppdsbi) against the CLI, when a python3 with
# numpy is there (Debian: apt-get install python3-numpy); skipped otherwise.
if [ $# -eq 0 ]; then
  echo "== tests/python (Python package)"
  py=""
  for c in python3 /usr/bin/python3; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c "import numpy" >/dev/null 2>&1; then py=$c; break; fi
  done
  if [ -z "$py" ]; then
    echo "tests/python: skipped: no python3 with numpy (apt-get install python3-numpy)"
  else
    out=$(mktemp)
    PYTHONPATH=python PPDSBI_LIB="$PWD/build/libppdsbi.so" "$py" -m unittest discover -s tests/python -v 2>&1 | tee "$out"
    # unittest ends with "Ran N tests" and "OK[ (skipped=S)]" or "FAILED (failures=F, errors=E[, skipped=S])"
    read -r n f s <<EOF2
$(awk '/^Ran [0-9]+ tests? in/ {n=$2}
       /^(OK|FAILED)/ {f=0; s=0; while (match($0, /(failures|errors|skipped)=[0-9]+/)) {
           kv=substr($0, RSTART, RLENGTH); split(kv, a, "="); if (a[1]=="skipped") s+=a[2]; else f+=a[2];
           $0=substr($0, RSTART+RLENGTH)}}
       END {print n, f, s}' "$out")
EOF2
    rm -f "$out"
    if [ -z "$n" ]; then echo "tests/python: crashed or printed no summary"; total_f=$((total_f+1)); rc=1
    else
      f=${f:-0}; s=${s:-0}
      total_p=$((total_p+n-f-s)); total_f=$((total_f+f)); [ "$f" = 0 ] || rc=1
    fi
  fi
  # ppdsbi.h equals a fresh amalgamation of src/; the CLI calls only the
  # front-door sections; no function in src/ over 120 lines without a
  # reason. Three more checks, counted like tests.
  for chk in tools/check_amalgamation.sh tools/check_cli_api.sh tools/check_func_len.sh; do
    echo "== $chk"
    if "./$chk"; then total_p=$((total_p+1)); else total_f=$((total_f+1)); rc=1; fi
  done
fi
echo "$total_p passed, $total_f failed"
exit $rc
