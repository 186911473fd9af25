"""The C quick start (examples/quickstart.c) from Python: simulate from the
prior, train the encoder and the flow, sample the posterior of a held-out
spectrum, and print its summary.

    make shared
    PYTHONPATH=python python3 python/examples/quickstart.py [N]
"""
import sys

import numpy as np

import ppdsbi


def progress(what, done, total, info):
    if total and what in ("simulate", "encoder epoch", "flow epoch"):
        sys.stderr.write("\r%-14s %d/%d %s" % (what, done, total, info[:40]))
        if done == total:
            sys.stderr.write("\n")


def main():
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    theta, x, meta = ppdsbi.simulate(n + 1, seed=42, bins=500, threads=2, progress=progress)
    x_obs, theta_true = x[-1], theta[-1]            # one spectrum the networks never see
    model = ppdsbi.train(theta[:-1], x[:-1], meta=meta, seed=1, filters=(16, 32, 64),
                         epochs_encoder=10, threads=2, progress=progress)
    model.save("quickstart.ppd")
    samples, logq = model.posterior(x_obs, n=2000, seed=7, log_prob=True)
    theta_map, lp = model.map(x_obs, n=2000, seed=7)
    print("%-10s %9s %9s %9s %9s" % ("parameter", "true", "p16", "p84", "MAP"))
    for j, name in enumerate(model.names):
        lo, hi = np.percentile(samples[:, j], [16, 84])
        print("%-10s %9.4g %9.4g %9.4g %9.4g" % (name, theta_true[j], lo, hi, theta_map[j]))
    print("log q at the MAP %.3f; model written to quickstart.ppd" % lp)


if __name__ == "__main__":
    main()
