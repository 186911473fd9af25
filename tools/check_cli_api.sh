#!/bin/sh
# The CLI is a user of the library's front door: every ppd_* function that
# tools/cli_*.c calls must be declared (PPD_API) in one of the allowed
# sections below. Lower layers (>>wind, >>line, >>gemm, >>ad, >>enc, >>flow)
# are for library users who build their own pipeline, not for the CLI.
#   allowed everywhere: >>core (errors, RNG, logging, buffers, version),
#     >>model, >>obs (the observation model of the forward model), >>sbi,
#     >>sbc (statistics of finished samples), >>plot, >>io; from >>flow only
#     ppd_prior_kind_name (the prior-family names the CLI parses and prints),
#     from >>emb only ppd_emb_parse (the --embed spec of ppd_sbi_desc.embed)
#   allowed in one file: cli_wind.c may call >>wind (the command exists to
#     expose the wind solver's table)
# Exit 0 when clean; otherwise lists each offending call and exits 1.
set -eu
cd "$(dirname "$0")/.."
map=$(mktemp); calls=$(mktemp)
trap 'rm -f "$map" "$calls"' EXIT
# function -> section, from the declaration parts src/dNN_<section>.h
for f in src/d[0-9][0-9]_*.h; do
  sec=$(basename "$f" .h); sec=${sec#d[0-9][0-9]_}
  grep -h 'PPD_API' "$f" | grep -o 'ppd_[a-z0-9_]*[[:space:]]*(' | sed 's/[[:space:]]*($//' |
    awk -v s="$sec" '{ print $1, s }'
done | sort -u > "$map"
bad=0
for f in tools/cli_*.c; do
  b=$(basename "$f")
  # calls: ppd_name( not preceded by an identifier character (skips ppd__ privates too, which fail below)
  grep -no '[^A-Za-z0-9_]ppd_[a-z0-9_]*[[:space:]]*(' "$f" | sed 's/:[^p]*ppd_/:ppd_/; s/[[:space:]]*($//' > "$calls" || true
  while IFS=: read -r line fn; do
    sec=$(awk -v f="$fn" '$1 == f { print $2; exit }' "$map")
    case "$sec" in
      core|model|obs|sbi|sbc|plot|io) ;;
      flow) [ "$fn" = ppd_prior_kind_name ] || { echo "$f:$line: $fn is in >>flow, below the front door"; bad=1; } ;;
      emb) [ "$fn" = ppd_emb_parse ] || { echo "$f:$line: $fn is in >>emb, below the front door"; bad=1; } ;;
      wind) [ "$b" = cli_wind.c ] || { echo "$f:$line: $fn is in >>wind"; bad=1; } ;;
      "") echo "$f:$line: $fn is not a public (PPD_API) function"; bad=1 ;;
      *) echo "$f:$line: $fn is in >>$sec, below the front door"; bad=1 ;;
    esac
  done < "$calls"
done
[ "$bad" = 0 ] && echo "check_cli_api: tools/cli_*.c call only >>core/model/obs/sbi/sbc/plot/io (and >>wind from cli_wind.c)"
exit "$bad"
