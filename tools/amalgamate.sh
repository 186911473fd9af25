#!/bin/sh
# Build the single-file ppdsbi.h from src/: the doc block, the declaration
# parts, the end of the header guard, the implementation parts, the licence.
# Parts go in data-flow order: PARTS below lists the sections by name
# (>>io right after >>core, since every later section serialises through it);
# a part whose section is not listed (a new dNN_x.h / iNN_x.h) follows the
# listed ones in file-name order, so new files never need this script edited.
# Writes atomically.
set -e
cd "$(dirname "$0")/.."
out=${1:-ppdsbi.h}
tmp="$out.tmp.$$"
PARTS="core io wind line model obs gemm ad enc flow emb sbi seq sbc plot"
# ordered list of the parts with prefix $1 (d or i)
parts() {
  for s in $PARTS; do for f in src/$1[0-9][0-9]_"$s".h; do [ -f "$f" ] && echo "$f"; done; done
  for f in src/$1[0-9][0-9]_*.h; do
    s=$(basename "$f" .h); s=${s#?[0-9][0-9]_}
    case " $PARTS " in *" $s "*) ;; *) echo "$f" ;; esac
  done
}
{
  cat src/head.h
  for f in $(parts d); do printf '\n'; cat "$f"; done
  cat src/decl_end.h
  for f in $(parts i); do printf '\n'; cat "$f"; done
  cat src/tail.h
} > "$tmp"
mv "$tmp" "$out"
