#!/bin/sh
# Functions in src/*.h longer than MAX lines (120 unless given) must say
# why: a comment directly above the definition with a line that contains
# "Long because:". A long function is usually several steps that read
# better as named helpers; where one loop or one table really is long, the
# reason stays next to it. A definition starts at a line in column 0 with
# a name and "(" whose "{" comes before any ";", and ends at the next "}"
# in column 0. Lists every long function; exit 1 when one has no reason.
set -eu
cd "$(dirname "$0")/.."
max=${1:-120}
awk -v max="$max" '
function report(   name, s, blk, i, ok) {
    s = sig; sub(/\(.*/, "", s); n = split(s, w, /[ \t*]+/); name = w[n]
    ok = 0
    # the comment block that ends on the line above the signature
    if (start > 1 && prev[start - 1] ~ /\*\/[ \t]*$/) {
        for (i = start - 1; i >= 1 && i >= start - 60; i--) {
            if (prev[i] ~ /Long because:/) ok = 1
            if (prev[i] ~ /\/\*/) break
        }
    }
    if (ok) { printf "  ok    %s:%d %s (%d lines, reason above)\n", FILENAME, start, name, len; nok++ }
    else    { printf "  LONG  %s:%d %s (%d lines, no \"Long because:\" above)\n", FILENAME, start, name, len; nbad++ }
}
FNR == 1 { state = 0; delete prev }
{ prev[FNR] = $0 }
state == 0 && /^[A-Za-z_]/ && /\(/ && !/^(typedef|struct|enum|union|extern)/ && !/;[ \t]*(\/\*.*)?$/ {
    sig = $0; start = FNR
    if ($0 ~ /\{.*\}[ \t]*(\/\*.*\*\/)?[ \t]*$/) next    # one line
    if ($0 ~ /\{[ \t]*(\/\*.*\*\/)?[ \t]*$/) state = 2; else state = 1
    next
}
state == 1 {
    if ($0 ~ /;[ \t]*$/ || $0 ~ /^[ \t]*$/) { state = 0; next }
    if ($0 ~ /\{[ \t]*(\/\*.*\*\/)?[ \t]*$/) state = 2
    next
}
state == 2 && /^\}/ {
    len = FNR - start + 1
    if (len > max) report()
    state = 0
}
END {
    printf "check_func_len: %d function(s) over %d lines in src/*.h: %d with a reason, %d without\n", nok + nbad, max, nok, nbad
    exit nbad > 0
}' src/*.h
