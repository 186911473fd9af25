#!/bin/bash
# `make bench`: every build/bench_* prints one JSON line per figure on stdout.
# Peers (../shared/bench, tuned: OMP_WAIT_POLICY=passive + malloc thresholds,
# see that README) are measured in the same run when /usr/bin/python3 has
# torch: the MAF peer here first (bench_flow reads it via PEER_MAF_JSON and
# prints ratios), the Spender peer by bench_enc itself. Without torch, a JSON
# line says the peers were skipped. PEERS=0 skips them (PPD_BENCH_NO_PEER=1).
# Compare ours to the peer lines of the same run as ratios, never absolutely.
# BUSY=1 runs everything next to a competing `yes > /dev/null` (one core
# taken by another process: threads must degrade gracefully); the first line
# says so, and the GEMM kernel the run-time dispatch picked is printed next.
# AVX2_TOO=0 skips the extra AVX2-kernel GEMM run on AVX-512 CPUs.
set -u
cd "$(dirname "$0")/.."
rc=0
busy_pid=
if [ "${BUSY:-0}" = 1 ]; then
  yes > /dev/null &
  busy_pid=$!
fi
echo "{\"bench\":\"machine\",\"nproc\":$(nproc),\"load1_at_start\":$(cut -d' ' -f1 /proc/loadavg),\"competing_process\":$([ -n "$busy_pid" ] && echo '"yes > /dev/null"' || echo null)}"
[ -x build/bench_gemm ] && ./build/bench_gemm --kernel-only
peer=${PPD_PEER_DIR:-../shared/bench}   # PPD_PEER_DIR: a copy elsewhere (e.g. from a worktree)
out=$(mktemp -d); trap 'rm -rf "$out"; [ -n "$busy_pid" ] && kill "$busy_pid" 2>/dev/null' EXIT
if [ "${PEERS:-1}" = 0 ]; then
  export PPD_BENCH_NO_PEER=1
  echo '{"bench":"peers","skipped":"PEERS=0"}'
elif [ -d "$peer" ] && /usr/bin/python3 -c 'import torch' 2>/dev/null; then
  if PEER_OUT=$out /usr/bin/python3 "$peer/torch_maf.py" --omp-passive --malloc-tuned --tag ppd > "$out/maf.json" 2>"$out/maf.err"; then
    /usr/bin/python3 tools/peer_lines.py maf "$out/maf.json"
    export PEER_MAF_JSON=$out/maf.json
  else
    echo '{"bench":"peer_torch_maf","error":"torch_maf.py failed"}'
  fi
  export PPD_PEER_DIR=$peer
else
  export PPD_BENCH_NO_PEER=1
  echo '{"bench":"peers","skipped":"no /usr/bin/python3 with torch (apt-get install python3-torch) or no ../shared/bench"}'
fi
for b in "$@"; do "./$b" || { rc=1; echo "{\"bench\":\"$b\",\"error\":\"nonzero exit\"}"; }; done
# On an AVX-512 CPU, the AVX2 kernel too, against OpenBLAS's AVX2 (Haswell)
# kernel: the figures a machine without AVX-512 would see.
if [ -x build/bench_gemm ] && grep -qw avx512f /proc/cpuinfo 2>/dev/null && [ "${AVX2_TOO:-1}" = 1 ]; then
  OPENBLAS_CORETYPE=Haswell ./build/bench_gemm --kernel avx2 --blas-asis | grep -v '"sgemm_kernel"' || rc=1
fi
exit $rc
