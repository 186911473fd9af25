#!/bin/sh
# The library keeps no mutable global state and exports only ppd_ names:
# compile the implementation alone and inspect its symbol table.
#   - no data symbols B/b (bss), D/d (data), C (common): mutable globals or
#     static locals would show up here (const tables are R/r and allowed);
#   - every global text symbol (T) starts with ppd_.
# Checked with and without -fopenmp, and with PPDSBI_STATIC (no T at all).
# Built -fno-pic: under PIC a const table of pointers (const char *const t[])
# lands in .data.rel.ro, which nm also prints as 'd' although it is read-only.
# Usage: tools/check_symbols.sh   (make check-symbols)
set -u
cd "$(dirname "$0")/.."
CC=${CC:-cc}
NM=${NM:-nm}
dir=build/symcheck
mkdir -p "$dir"
printf '#define PPDSBI_IMPLEMENTATION\n#include "../../ppdsbi.h"\n' > "$dir/impl.c"
printf '#define PPDSBI_STATIC\n#define PPDSBI_IMPLEMENTATION\n#include "../../ppdsbi.h"\n' > "$dir/impl_static.c"
rc=0
check() {  # check <label> <source> <cflags...>
  label=$1; src=$2; shift 2
  obj="$dir/$label.o"
  if ! $CC -std=c99 -c "$src" -o "$obj" "$@"; then echo "check-symbols: $label: compile failed"; rc=1; return; fi
  data=$($NM "$obj" | awk '$2 ~ /^[BbDdCc]$/ && $3 !~ /^__/ {print}')
  bad_t=$($NM "$obj" | awk '$2 == "T" && $3 !~ /^ppd_/ {print}')
  if [ -n "$data" ]; then echo "check-symbols: $label: mutable data symbols:"; echo "$data" | sed 's/^/    /'; rc=1; fi
  if [ -n "$bad_t" ]; then echo "check-symbols: $label: global functions without the ppd_ prefix:"; echo "$bad_t" | sed 's/^/    /'; rc=1; fi
  if [ "$label" = static ]; then
    t=$($NM "$obj" | awk '$2 == "T" {print}')
    [ -z "$t" ] || { echo "check-symbols: static: PPDSBI_STATIC still exports:"; echo "$t" | sed 's/^/    /'; rc=1; }
  fi
  n_t=$($NM "$obj" | awk '$2 == "T"' | wc -l)
  echo "check-symbols: $label: $n_t global functions, $(echo "$data" | grep -c . ) data symbols"
}
# one optimised build (with OpenMP: its outlined functions are symbols too),
# the rest at -O0 to keep `make test` short
check openmp "$dir/impl.c" -O2 -fno-pic -fopenmp
check O0     "$dir/impl.c" -O0 -fno-pic
check static "$dir/impl_static.c" -O0 -fno-pic
[ $rc = 0 ] && echo "check-symbols: ok"
exit $rc
