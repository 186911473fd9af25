#!/bin/bash
# Fit observed [O I] 6300 spectra end to end: observe -> posterior -> ppc.
#   examples/fit_observed.sh SPECTRA_DIR [OUT_DIR]      (make observed runs it on ../shared/observed)
# SPECTRA_DIR holds text spectra (wave_air_A flux [err ...], '#' header lines
# with "barycentric correction = X km/s", "SPEC_RES (R) : R", "SPECSYS=BARYCENT"
# for barycentric files), e.g. oi6300_<star>_<instrument>_<date>.txt. Nothing
# from SPECTRA_DIR is copied into the repository; outputs go to OUT_DIR
# (default observed-out/).
# Two observation models, each simulated, trained and checked once:
#   echelle (UVES, FEROS): LSF R 40,000-80,000, grid -321..321 km/s in 1.5 km/s
#     pixels on a +-360 km/s model grid, the encoder;
#   xshooter (X-shooter VIS, whose 0.2 A = 9.5 km/s pixels are coarser than
#     the echelle grid): LSF R 11,000-18,400, grid -320..320 km/s in 10 km/s
#     pixels on a +-400 km/s model grid, the flow directly on the 64 pixels.
# Both: S/N 5-200 per pixel, nuisances dv_sys +-15 km/s and veiling 0-2 (and
# R_lsf, drawn), and --cont-fit 150: every training spectrum is divided by the
# linear continuum fitted where |v| >= 150 km/s, exactly as observe then
# normalises the file (so no continuum level/slope nuisances are needed).
# The grids reach 320 km/s so that these windows hold ~170 km/s of
# continuum a side: narrower windows (150..192 km/s) land on a few deep
# photospheric lines of CVSO 109 and put its continuum ~9% low (4% here).
# Steps per model: 1. simulate; 2. train; 3. SBC on the held-out split
# (nuisances on); 3b. SBC through the observe path (inject_sbc: injected
# air-wavelength text files, 0.8 km/s pixels for echelle, 9.52 for
# X-shooter). Then per spectrum: 4. observe (stellar RV and BARYCORR ->
# --rv; the telluric airglow at v_topo = 0 masked in barycentric FEROS
# files), posterior, ppc, with the model of its instrument; 5. the epochs
# of one star/instrument compared (see the README).
# Reuses finished steps (delete OUT_DIR to redo). N=20000 N_XS=20000
# INJECT=200 THREADS=2 by default.
set -euo pipefail
SPEC=${1:?usage: examples/fit_observed.sh SPECTRA_DIR [OUT_DIR]}
OUT=${2:-observed-out}
N=${N:-20000}
N_XS=${N_XS:-20000}
THREADS=${THREADS:-2}
EPOCHS=${EPOCHS:-25}
[ -d "$SPEC" ] && SPEC=$(cd "$SPEC" && pwd)
mkdir -p "$OUT" && OUT=$(cd "$OUT" && pwd)
cd "$(dirname "$0")/.."
P=./build/ppdsbi
[ -x $P ] || { echo "build first: make"; exit 1; }
[ -d "$SPEC" ] || { echo "fit_observed: no directory $SPEC"; exit 1; }
mkdir -p "$OUT"

# Assumed stellar (barycentric) radial velocities, km/s. Not measured here:
# the dv_sys nuisance (uniform +-15 km/s) carries their uncertainty, and its
# posterior is printed for every spectrum.
#   CVSO 109 (Orion OB1b): +20 (the OB1b group's mean RV, ~+20 km/s; assumed
#     uncertainty +-5)
#   EX Lup: -1 (assumed, +-3; periodic RV variations of a few km/s are known)
#   GQ Lup: -3 (assumed, +-2)
rv_star() {
  case $1 in
    CVSO_109) echo 20 ;; EX_Lup) echo -1 ;; GQ_Lup) echo -3 ;; *) echo 0 ;;
  esac
}

names_of() { grep -m1 '"names"' "$1/meta.json" | sed -E 's/.*\[(.*)\].*/\1/; s/[" ]//g'; }

# build_model NAME PIX "SIMULATE OPTIONS" "TRAIN OPTIONS" N
build_model() {
  local name=$1 pix=$2 sim=$3 tr=$4 n=$5 d="$OUT/$1"
  mkdir -p "$d"
  if [ ! -f "$d/data/x.npy" ]; then
    echo "== 1 [$name] simulate $n noisy observational spectra"
    # shellcheck disable=SC2086
    nice -n 10 $P simulate -n "$n" --threads "$THREADS" $sim --out "$d/data"
  fi
  if [ ! -f "$d/model.ppd" ]; then
    echo "== 2 [$name] train"
    # shellcheck disable=SC2086
    nice -n 10 $P train --data "$d/data" --out "$d/model.ppd" --seed 1 --threads "$THREADS" --no-truncate $tr
  fi
  if [ ! -f "$d/sbc.json" ]; then
    echo "== 3 [$name] SBC on the held-out simulations (nuisances on)"
    nice -n 10 $P sbc --model "$d/model.ppd" --data "$d/data" --out "$d/sbc.json" --n-test 300 --samples 500 \
        --threads "$THREADS" | tee "$d/sbc.txt" || echo "(sbc failed)"
  fi
  if [ ! -f "$d/inject/sbc.json" ] && [ -x ./build/inject_sbc ]; then
    echo "== 3b [$name] SBC through the observe path: ${INJECT:-200} injected air-wavelength text spectra on $pix km/s pixels"
    mkdir -p "$d/inject"
    nice -n 10 ./build/inject_sbc "$d/model.ppd" "$d/inject" "${INJECT:-200}" 500 7 "$pix"
    $P sbc --theta "$d/inject/theta.npy" --post "$d/inject/post.npy" --logq-true "$d/inject/logq_true.npy" \
        --logq "$d/inject/logq.npy" --names "$(names_of "$d/data")" --out "$d/inject/sbc.json" | tee "$d/inject/sbc.txt"
  fi
}
build_model echelle 0.8 "--seed 11 --bins 2880 --vmax 360 --lsf-R 40000:80000 --grid -321:321:1.5 --snr 5:200 --rv -15:15 --veil 0:2 --cont-fit 150" \
    "--epochs-encoder $EPOCHS --filters 16,32,64" "$N"
build_model xshooter 9.52 "--seed 21 --bins 1600 --vmax 400 --lsf-R 11000:18400 --grid -320:320:10 --snr 5:200 --rv -15:15 --veil 0:2 --cont-fit 150" \
    "--no-encoder" "$N_XS"

echo "== 4 observe -> posterior -> ppc"
summary="$OUT/summary.txt"
: > "$summary"
for f in "$SPEC"/*.txt; do
  b=$(basename "$f" .txt)
  star=$(echo "$b" | sed -E 's/^oi6300_(.*)_(UVES|XSHOOTER|FEROS)_.*/\1/')
  inst=$(echo "$b" | sed -E 's/^oi6300_.*_(UVES|XSHOOTER|FEROS)_.*/\1/')
  bc=$(grep -m1 -o 'barycentric correction = [-0-9.]*' "$f" | awk '{print $4}')
  R=$(grep -m1 'SPEC_RES' "$f" | sed -E 's/.*: *([0-9.]*).*/\1/')
  rvs=$(rv_star "$star")
  opts=()
  if grep -q 'SPECSYS=BARYCENT' "$f"; then
    rv=$rvs
    # telluric [O I] airglow at v_topo = 0 sits at v_bary = BARYCORR: mask +-8 km/s of it
    m=$(awk -v b="$bc" -v r="$rvs" 'BEGIN { printf "%.2f:%.2f", b - r - 8, b - r + 8 }')
    opts+=(--mask "$m")
    frame="barycentric"
  else
    rv=$(awk -v b="$bc" -v r="$rvs" 'BEGIN { printf "%.4f", r - b }')
    frame="topocentric"
  fi
  case $inst in
    UVES) [ -n "$R" ] || R=65000 ;;      # 0.6" slit, red arm: R ~ 65,000 assumed (not in the header)
    XSHOOTER) [ -n "$R" ] || R=18400 ;;  # VIS 0.4" slit assumed (the model draws R 11,000-18,400)
  esac
  M="$OUT/echelle/model.ppd"
  [ "$inst" = XSHOOTER ] && M="$OUT/xshooter/model.ppd"
  echo "-- $b: $star $inst, $frame, BARYCORR $bc, RV_star $rvs -> --rv $rv, R $R ${opts[*]:-}"
  if ! $P observe --in "$f" --grid "$M" --out "$OUT/$b.npy" --rv "$rv" --R "$R" "${opts[@]}"; then
    echo "   (observe refused $b: see the message above)"
    echo "$b REFUSED by observe" >> "$summary"
    continue
  fi
  $P posterior --model "$M" --x "$OUT/$b.npy" -n 5000 --seed 3 --threads "$THREADS" \
      --out "$OUT/$b.samples.npy" > "$OUT/$b.posterior.txt" || { echo "   posterior failed"; continue; }
  cat "$OUT/$b.posterior.txt"
  $P ppc --model "$M" --x "$OUT/$b.npy" --samples "$OUT/$b.samples.npy" -n 200 \
      --title "$star $inst $(echo "$b" | sed -E 's/.*_([0-9T]*)$/\1/')" --out "$OUT/$b.ppc.svg" | tee "$OUT/$b.ppc.txt"
  echo "$b $(grep -o 'chi2/dof [0-9.]*' "$OUT/$b.ppc.txt" | head -1)" >> "$summary"
done

echo "== 5 consistency of the CVSO 109 UVES epochs"
# metric: for every parameter and pair of epochs, z = |median_i - median_j| / sqrt(s_i^2 + s_j^2),
# s = half the 16-84% width; the epochs agree when every |z| < 2
files=$(ls "$OUT"/oi6300_CVSO_109_UVES_*.posterior.txt 2>/dev/null || true)
if [ -n "$files" ]; then
  awk '
    FNR == 1 { f++ }
    $1 != "spectrum" && $1 != "parameter" && NF >= 5 && $2 ~ /^[-0-9.]/ { med[f, $1] = $2; s[f, $1] = ($4 - $3) / 2; names[$1] = 1 }
    END {
      worst = 0
      for (n in names) for (i = 1; i <= f; i++) for (j = i + 1; j <= f; j++) {
        z = med[i, n] - med[j, n]; if (z < 0) z = -z
        d = sqrt(s[i, n]^2 + s[j, n]^2); if (d > 0) z /= d
        printf "  %-10s epochs %d-%d  z = %.2f\n", n, i, j, z
        if (z > worst) { worst = z; wn = n }
      }
      printf "max |z| = %.2f (%s) over %d epochs: %s\n", worst, wn, f, worst < 2 ? "consistent" : "NOT consistent"
    }' $files | sort | tee "$OUT/cvso109_consistency.txt"
fi
echo "== summary"; cat "$summary"
