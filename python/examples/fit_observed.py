"""Fit an observed [O I] 6300 spectrum from a text file, end to end, in Python:
observe (reduce it onto the model's grid) -> posterior -> summary, and
optionally the exact posterior by MCMC for comparison.

    PYTHONPATH=python python3 python/examples/fit_observed.py SPECTRUM.txt MODEL.ppd \\
        [--rv-star 20 | --rv RV] [--R 65000] [--mask V1:V2,...] [-n 5000] [--mcmc 2000] [--out PREFIX]

SPECTRUM: text/CSV (wavelength in A, flux[, error]; '#' comments), air
wavelengths unless --vacuum. Header lines as in ESO-archive cut-outs are used
when present: "barycentric correction = X km/s", "SPEC_RES (R) : R" and
"SPECSYS=BARYCENT". --rv-star is the star's barycentric velocity: for a
topocentric file the shift applied is RV_star - BARYCORR, for a barycentric
file RV_star, and the telluric [O I] airglow (at v_topo = 0) is then masked
+-8 km/s. MODEL: a model file from `ppdsbi train` / Model.save trained on
spectra of this instrument (`ppdsbi simulate --lsf-R ... --grid ... --snr
...`, see the README). --mcmc N runs the reference posterior (N steps per
walker) with the reduced spectrum's per-pixel sigma; it needs a model
trained on the built-in simulator's own grid (no observation model), as the
likelihood is then explicit. Nothing is written unless --out is given.
"""
import argparse
import re
import sys
import time

import numpy as np

import ppdsbi


def header_info(path):
    """BARYCORR (km/s), R and whether the file is barycentric, from '#' header lines."""
    bc, R, bary = None, None, False
    with open(path, errors="replace") as f:
        for line in f:
            if not line.startswith("#"):
                break
            m = re.search(r"barycentric correction = ([-+0-9.eE]+)", line)
            if m:
                bc = float(m.group(1))
            m = re.search(r"SPEC_RES \(R\)\s*:\s*([0-9.]+)", line)
            if m:
                R = float(m.group(1))
            if "SPECSYS=BARYCENT" in line:
                bary = True
    return bc, R, bary


def pairs(s):
    """'a:b,c:d' -> [(a, b), (c, d)]"""
    out = []
    for item in filter(None, (s or "").split(",")):
        lo, hi = item.split(":")
        out.append((float(lo), float(hi)))
    return out


class Progress:
    """progress(what, done, total, info) -> one updating stderr line with rate and ETA."""

    def __init__(self):
        self.t0, self.what, self.last = None, None, 0.0

    def __call__(self, what, done, total, info):
        if what == "log":
            print(info, file=sys.stderr)
            return
        now = time.time()
        if what != self.what:
            self.t0, self.what, self.last = now, what, 0.0
        if now - self.last < 0.5 and done < total:
            return
        self.last = now
        dt = now - self.t0
        rate = done / dt if dt > 0 else 0.0
        eta = (total - done) / rate if rate > 0 and total > 0 else 0.0
        end = "\n" if total and done >= total else ""
        print("\r%s %d/%d  %.1f/s  ETA %.0f s  %s\033[K" % (what, done, total, rate, eta, info), end=end,
              file=sys.stderr, flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("spectrum", help="text/CSV spectrum: wavelength [A], flux[, error]")
    ap.add_argument("model", help="model file trained for this instrument")
    ap.add_argument("--rv", type=float, help="shift (km/s) to subtract, in the file's frame (overrides --rv-star)")
    ap.add_argument("--rv-star", type=float, default=0.0, help="the star's barycentric RV, km/s [0]")
    ap.add_argument("--R", type=float, default=0.0, help="resolving power (default: the header's SPEC_RES)")
    ap.add_argument("--lsf-sigma", type=float, default=0.0, help="or the instrument's Gaussian LSF sigma, km/s")
    ap.add_argument("--vacuum", action="store_true", help="wavelengths are in vacuum")
    ap.add_argument("--err-col", type=int, default=0, help="1-based column of the flux errors")
    ap.add_argument("--mask", default="", help="V1:V2,... star-frame km/s to mask")
    ap.add_argument("-n", type=int, default=5000, help="posterior samples [5000]")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--mcmc", type=int, default=0, help="also run the exact posterior: steps per walker")
    ap.add_argument("--walkers", type=int, default=36)
    ap.add_argument("--out", help="write PREFIX.npy + PREFIX.json (reduced), PREFIX.samples.npy")
    a = ap.parse_args()

    bc, R_hdr, bary = header_info(a.spectrum)
    masks = pairs(a.mask)
    if a.rv is not None:
        rv = a.rv
    elif bary:
        rv = a.rv_star
        if bc is not None:   # the telluric airglow at v_topo = 0 sits at v_bary = BARYCORR
            masks.append((bc - a.rv_star - 8.0, bc - a.rv_star + 8.0))
    else:
        rv = a.rv_star - (bc or 0.0)
    R = a.R or (0.0 if a.lsf_sigma else (R_hdr or 0.0))
    print("%s: %s frame, BARYCORR %s, rv %.3f km/s, R %s, masks %s" % (
        a.spectrum, "barycentric" if bary else "topocentric", "%.3f" % bc if bc is not None else "-", rv,
        "%.0f" % R if R else "-", masks or "none"))

    model = ppdsbi.load(a.model)
    try:
        obs = ppdsbi.observe(a.spectrum, grid=model, rv=rv, R=R, lsf_sigma=a.lsf_sigma, vacuum=a.vacuum,
                             err_col=a.err_col, mask=masks or None)
    except ppdsbi.Error as e:
        print("observe refused the spectrum: %s" % e.message, file=sys.stderr)
        return 2
    r = obs.report
    print("reduced: %d model pixels (%g..%g km/s), %d in-painted; continuum %.4g at v = 0, slope %.3g per 100 km/s; "
          "S/N %.1f per pixel" % (obs.x.size, obs.v[0], obs.v[-1], int(obs.mask.sum()),
                                  r["continuum_fit"]["level_at_v0"], r["continuum_fit"]["slope_per_100kms"],
                                  r["snr_pix"]))
    if a.out:
        obs.save(a.out + ".npy")

    samples = model.posterior(obs.x, n=a.n, seed=a.seed, threads=a.threads)
    theta_map, lp = model.map(obs.x, seed=a.seed, threads=a.threads)
    q = np.percentile(samples, [2.5, 16, 50, 84, 97.5], axis=0)
    print("\nposterior (%d samples)\n  %-10s %-14s %10s %10s %10s %10s %10s %10s" % (
        a.n, "parameter", "unit", "2.5%", "16%", "median", "84%", "97.5%", "MAP"))
    for j, name in enumerate(model.names):
        print("  %-10s %-14s %10.4g %10.4g %10.4g %10.4g %10.4g %10.4g" % (
            name, model.units[j], q[0, j], q[1, j], q[2, j], q[3, j], q[4, j], theta_map[j]))
    if a.out:
        np.save(a.out + ".samples.npy", samples)

    if a.mcmc:
        if model.meta and '"observation":' in model.meta:
            print("\nmcmc: skipped: the model was trained with an observation model (instrument LSF, pixels, "
                  "nuisances); the exact likelihood here is the built-in simulator on its own grid")
        else:
            ref = ppdsbi.mcmc(obs.x, err=obs.sigma, meta=model, n=a.mcmc, walkers=a.walkers, seed=a.seed,
                              threads=a.threads, progress=Progress(), warn=False)
            print("\nexact posterior (MCMC %d steps x %d walkers, acceptance %.2f, %s)" % (
                ref.n_steps, ref.chain.shape[1], ref.acceptance,
                "converged" if ref.converged else "NOT converged: n / tau_max = %.1f < 50" % (ref.n_steps / ref.tau_max)))
            print("  %-10s %10s %10s %10s %10s %10s" % ("parameter", "mean", "sd", "tau", "n_eff", "NPE median"))
            for j, name in enumerate(ref.names):
                print("  %-10s %10.4g %10.4g %10.1f %10.0f %10.4g" % (name, ref.mean[j], ref.std[j], ref.tau[j],
                                                                     ref.n_eff[j], q[2, j]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
