#!/usr/bin/env python3
"""Where does a posterior predictive check's chi-square come from?

    python3 examples/ppc_diagnose.py SPECTRUM.txt X.npy [PPC.json]

SPECTRUM.txt is the file given to `ppdsbi observe`, X.npy its output (X.json
beside it), PPC.json what `ppdsbi ppc` wrote for it (default: X.ppc.json).
Prints, with numpy only:

1. the noise model: in the continuum windows observe used, the file's
   continuum-normalised pixels give sigma three ways: from first differences
   (what observe uses without an error column: robust MAD / sqrt 2), from the
   scatter about a running median of up to 21 pixels, and from the error column
   when there is one; and the autocorrelation of the residuals at lags 1-3
   (resampled pipeline spectra have correlated noise, which first
   differences underestimate by sqrt(1 - rho1)). On the model grid: the
   scatter of X about a 9-pixel running median in the windows against the
   sigma observe reports.
2. the chi-square by velocity region of the model grid (line core |v| < 40,
   blue wing -120..-40, red wing 40..120, continuum |v| >= 120 km/s): pixels,
   chi2 per pixel and the mean signed residual; a high-velocity component
   the model lacks shows as a positive mean residual in one wing.
3. how much of the residual is structure rather than noise: the lag-1
   autocorrelation of the residuals (0 for white noise) and the share of
   sum r^2 in r smoothed over 5 pixels (1/5 for white noise); photospheric
   absorption lines in the continuum show as runs of negative residuals.
"""
import json
import os
import sys

import numpy as np

C = 299792.458
LAM0_AIR = 6300.304


def running_median(y, w):
    h = w // 2
    out = np.empty_like(y)
    for i in range(len(y)):
        out[i] = np.median(y[max(0, i - h):i + h + 1])
    return out


def acf(r, lag):
    r = r - r.mean()
    return float(np.dot(r[:-lag], r[lag:]) / np.dot(r, r)) if len(r) > lag + 2 else float("nan")


def read_spectrum(path):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.split("#", 1)[0].replace(",", " ").split()
            if len(line) >= 2:
                rows.append([float(v) for v in line])
    n = min(len(r) for r in rows)
    return np.array([r[:n] for r in rows])


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    spec, xpath = sys.argv[1], sys.argv[2]
    base = xpath[:-4] if xpath.endswith(".npy") else xpath
    ppath = sys.argv[3] if len(sys.argv) > 3 else base + ".ppc.json"
    xj = json.load(open(base + ".json"))
    pj = json.load(open(ppath)) if os.path.exists(ppath) else None
    x = np.load(xpath).astype(float)
    sig = np.array(xj["sigma"], float)
    v = xj["grid_v_lo_kms"] + (np.arange(xj["n_pix"]) + 0.5) * xj["grid_dv_kms"]
    windows = xj["continuum_windows_kms"]
    rv = xj["rv_kms"]
    cf = xj["continuum_fit"]

    # 1. noise, file pixels (air wavelengths; the small air/vacuum difference
    # of the velocity scale, 3e-4, does not matter for selecting windows)
    a = read_spectrum(spec)
    lam, flux = a[:, 0], a[:, 1]
    vf = C * (lam / LAM0_AIR - 1.0) - rv
    inw = np.zeros(len(vf), bool)
    for lo, hi in windows:
        inw |= (vf >= lo) & (vf <= hi)
    inw &= np.isfinite(flux)
    cont = cf["level_at_v0"] * (1.0 + cf["slope_per_100kms"] * vf / 100.0)
    y = flux / cont
    print(f"{os.path.basename(spec)}: {inw.sum()} file pixels in the continuum windows {windows}")
    sd_diff = sd_med = np.nan
    rho = [np.nan] * 3
    d = []   # per window, so that differences never span the line
    r_all = []
    for lo, hi in windows:
        m = inw & (vf >= lo) & (vf <= hi)
        yy = y[m]
        if len(yy) < 12:
            continue
        d.append(np.diff(yy))
        r_all.append(yy - running_median(yy, min(21, (len(yy) // 2) | 1)))
    if d:
        dd = np.concatenate(d)
        sd_diff = 1.4826 * np.median(np.abs(dd - np.median(dd))) / np.sqrt(2.0)
        rr = np.concatenate(r_all)
        sd_med = 1.4826 * np.median(np.abs(rr))
        rho = [np.mean([acf(r, k) for r in r_all]) for k in (1, 2, 3)]
    print(f"  noise per file pixel (continuum units): first differences {sd_diff:.4g}, "
          f"about a running median of up to 21 px {sd_med:.4g} (ratio {sd_med / sd_diff:.2f})")
    if a.shape[1] >= 3:
        e = a[:, 2] / cont
        print(f"  error column: median {np.nanmedian(e[inw]):.4g} (ratio to first differences {np.nanmedian(e[inw]) / sd_diff:.3g})")
    print(f"  residual autocorrelation at lags 1, 2, 3: {rho[0]:+.2f} {rho[1]:+.2f} {rho[2]:+.2f}"
          f"  (first differences underestimate sigma by sqrt(1 - rho1) = {np.sqrt(max(1e-9, 1 - rho[0])):.2f})")
    # on the model grid
    mw = np.zeros(len(v), bool)
    for lo, hi in windows:
        mw |= (v >= lo) & (v <= hi)
    if mw.sum() >= 10:
        rx = []
        for lo, hi in windows:
            m = (v >= lo) & (v <= hi)
            if m.sum() >= 9:
                rx.append(x[m] - running_median(x[m], 9))
        rx = np.concatenate(rx)
        print(f"  model grid ({xj['grid_dv_kms']} km/s): scatter of X about a 9-px running median in the windows "
              f"{1.4826 * np.median(np.abs(rx)):.4g} vs observe's sigma {np.median(sig[mw]):.4g} "
              f"({mw.sum()} pixels; a running median removes some noise: expect a ratio ~0.9 for white noise)")
    if pj is None:
        return
    # 2. chi2 by region
    res = np.array([np.nan if r is None else r for r in pj["residual"]], float)
    good = np.isfinite(res)
    print(f"  ppc: chi2/dof {pj['chi2_dof']:.3g}, line {pj['chi2_per_line_pixel']:.3g}/px, "
          f"continuum {pj.get('chi2_per_continuum_pixel', float('nan')):.3g}/px")
    regions = [("line core |v|<40", np.abs(v) < 40), ("blue wing -120..-40", (v >= -120) & (v < -40)),
               ("red wing 40..120", (v > 40) & (v <= 120)), ("continuum |v|>=120", np.abs(v) >= 120)]
    tot = np.sum(res[good] ** 2)
    for name, m in regions:
        m = m & good
        if m.sum() == 0:
            continue
        c2 = np.sum(res[m] ** 2)
        print(f"    {name:22s} {m.sum():4d} px  chi2/px {c2 / m.sum():8.2f}  share {c2 / tot:5.1%}  mean residual {res[m].mean():+7.2f} sigma")
    # 3. structure vs noise
    r = np.where(good, res, 0.0)
    k = 5
    sm = np.convolve(r, np.ones(k) / k, mode="same")
    share = np.sum(sm[good] ** 2) * k / tot
    print(f"  residual lag-1 autocorrelation {acf(res[good], 1):+.2f} (white: 0); share of sum r^2 in r smoothed over "
          f"{k} px, times {k}: {share:.2f} (white: ~1; structure on > {k} px scales: up to {k})")


if __name__ == "__main__":
    main()
