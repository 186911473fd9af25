"""Tests of the Python package against the ppdsbi command line (same seeds ->
the same bits) and of its error handling. Run by `make test` (tools/run_tests.sh)
when a python3 with numpy is available:
    PYTHONPATH=python python3 -m unittest discover -s tests/python -v
"""
import json
import math
import os
import shutil
import subprocess
import tempfile
import unittest

import numpy as np

import ppdsbi

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CLI = os.path.join(ROOT, "build", "ppdsbi")
BINS = 120
TRAIN = ["--filters", "4,4,8", "--epochs-encoder", "2", "--max-epochs-flow", "3", "--seed", "5",
         "--hidden", "16"]
TRAIN_KW = dict(filters=(4, 4, 8), epochs_encoder=2, max_epochs_flow=3, seed=5, hidden=16)


def run(*args):
    p = subprocess.run([CLI] + [str(a) for a in args], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if p.returncode != 0:
        raise AssertionError("ppdsbi %s: exit %d\n%s" % (" ".join(map(str, args)), p.returncode, p.stderr.decode()))
    return p


class Fixture(unittest.TestCase):
    """One simulated dataset and one model, made by the CLI and by Python."""

    @classmethod
    def setUpClass(cls):
        if not os.path.exists(CLI):
            raise unittest.SkipTest("build/ppdsbi not built (make)")
        cls.tmp = tempfile.mkdtemp(prefix="ppdsbi_py_")
        cls.sims = os.path.join(cls.tmp, "sims")
        run("simulate", "-n", 240, "--seed", 11, "--bins", BINS, "--threads", 2, "--out", cls.sims)
        cls.model_cli = os.path.join(cls.tmp, "cli.ppd")
        run("train", "--data", cls.sims, "--out", cls.model_cli, *TRAIN)
        cls.theta, cls.x, cls.meta = ppdsbi.simulate(240, seed=11, bins=BINS, threads=1)
        cls.model = ppdsbi.train(cls.theta, cls.x, meta=cls.meta, **TRAIN_KW)

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)


class TestAgainstCLI(Fixture):
    def test_simulate_bitwise(self):
        th = np.load(os.path.join(self.sims, "theta.npy"))
        x = np.load(os.path.join(self.sims, "x.npy"))
        self.assertEqual(th.dtype, np.float32)
        self.assertTrue(np.array_equal(th, self.theta))
        self.assertTrue(np.array_equal(x, self.x))
        with open(os.path.join(self.sims, "meta.json")) as f:
            self.assertEqual(json.load(f), dict(self.meta))

    def test_shard_concatenates(self):
        parts = [ppdsbi.simulate(240, seed=11, bins=BINS, shard=(i, 3)) for i in range(3)]
        self.assertTrue(np.array_equal(np.concatenate([p[1] for p in parts]), self.x))
        self.assertEqual(parts[1][2]["shard"]["index"], 1)

    def test_simulate_one_matches_dataset(self):
        # theta is stored as float32, so the spectrum of the rounded theta agrees to ~1e-6
        x0 = ppdsbi.simulate_one(self.theta[3].astype(np.float64), bins=BINS)
        self.assertTrue(np.allclose(x0, self.x[3], rtol=1e-4, atol=1e-6))
        self.assertFalse(np.allclose(x0, self.x[4], rtol=1e-4, atol=1e-6))

    def test_train_same_model_file(self):
        out = os.path.join(self.tmp, "py.ppd")
        self.model.save(out)
        with open(out, "rb") as a, open(self.model_cli, "rb") as b:
            self.assertEqual(a.read(), b.read())
        self.assertEqual(self.model.report["n_rows"], 240)
        self.assertEqual(self.model.names, self.meta["names"])

    def test_posterior_bitwise(self):
        spec = os.path.join(self.tmp, "spec.npy")
        np.save(spec, self.x[:2])
        out = os.path.join(self.tmp, "samples.npy")
        run("posterior", "--model", self.model_cli, "--x", spec, "-n", 300, "--seed", 9, "--out", out)
        cli = np.load(out)
        m = ppdsbi.load(self.model_cli)
        py, lq = m.posterior(self.x[:2], n=300, seed=9, log_prob=True)
        self.assertEqual(cli.shape, (2, 300, 9))
        self.assertTrue(np.array_equal(cli, py))
        # log q of the samples equals log_prob evaluated afterwards
        self.assertTrue(np.allclose(lq[1], m.log_prob(self.x[1], py[1]), rtol=0, atol=1e-5))
        # the default posterior has no mass outside the prior box
        self.assertTrue(((py >= m.lo) & (py <= m.hi)).all())
        m.close()

    def test_map_matches_cli(self):
        spec = os.path.join(self.tmp, "spec1.npy")
        np.save(spec, self.x[0])
        p = run("map", "--model", self.model_cli, "--x", spec, "-n", 500, "--refine", 5, "--seed", 4,
                "--out", os.path.join(self.tmp, "map_spec.npy"))
        th, lp = self.model.map(self.x[0], n=500, refine=5, seed=4)
        txt = p.stdout.decode()
        self.assertIn("log q = %.4f" % lp, txt)
        for j, name in enumerate(self.model.names):
            self.assertIn("%14.6g" % th[j], txt)

    def test_sbc_summary(self):
        m = self.model
        k = 40
        samples, lq = m.posterior(self.x[:k], n=200, seed=1, log_prob=True)
        lqt = np.array([m.log_prob(self.x[i], self.theta[i])[0] for i in range(k)], dtype=np.float64)
        s = ppdsbi.sbc(self.theta[:k], samples, lqt, lq, lo=m.lo, hi=m.hi, names=m.names)
        self.assertEqual(s["n_cases"], k)
        self.assertEqual(len(s["params"]), 9)


class TestClosedForms(unittest.TestCase):
    def test_sbc_of_exact_posterior_is_uniform(self):
        # Gaussian conjugate toy: theta ~ N(0,1), x ~ N(theta, 1) -> posterior N(x/2, 1/2);
        # samples from the exact posterior must pass the rank test.
        rng = np.random.default_rng(0)
        M, N = 400, 99
        th = rng.normal(size=(M, 1))
        x = th + rng.normal(size=(M, 1))
        smp = x[:, None, :] / 2 + math.sqrt(0.5) * rng.normal(size=(M, N, 1))
        s = ppdsbi.sbc(th, smp)
        p = s["params"][0]
        self.assertGreater(p["ks_p"], 1e-3)
        # a posterior half as wide fails it
        bad = x[:, None, :] / 2 + 0.5 * math.sqrt(0.5) * rng.normal(size=(M, N, 1))
        self.assertLess(ppdsbi.sbc(th, bad)["params"][0]["ks_p"], 1e-3)

    def test_params_table(self):
        ps = ppdsbi.params()
        self.assertEqual(len(ps), 9)
        self.assertEqual(ps[8]["name"], "inc")
        self.assertTrue(all(p["lo"] < p["hi"] for p in ps))
        v = ppdsbi.velocity_grid(bins=100)
        self.assertEqual(v.shape, (100,))
        self.assertTrue(np.all(np.diff(v) > 0))


class TestErrors(Fixture):
    def test_wrong_length(self):
        with self.assertRaises(ppdsbi.Error) as c:
            self.model.posterior(np.ones(BINS + 1, dtype=np.float32), n=10)
        self.assertIn("model wants %d" % BINS, str(c.exception))

    def test_nan(self):
        x = self.x[0].copy()
        x[7] = np.nan
        with self.assertRaises(ppdsbi.Error) as c:
            self.model.posterior(x, n=10)
        self.assertIn("bin 7", str(c.exception))
        self.assertEqual(c.exception.status_name, "non-finite value")

    def test_missing_model(self):
        with self.assertRaises(ppdsbi.Error) as c:
            ppdsbi.load(os.path.join(self.tmp, "no-such.ppd"))
        self.assertIn("no-such.ppd", str(c.exception))

    def test_corrupt_model(self):
        bad = os.path.join(self.tmp, "corrupt.ppd")
        with open(self.model_cli, "rb") as f:
            b = bytearray(f.read())
        b[len(b) // 2] ^= 0xFF
        with open(bad, "wb") as f:
            f.write(b)
        with self.assertRaises(ppdsbi.Error):
            ppdsbi.load(bad)

    def test_unwritable_leaves_nothing(self):
        d = os.path.join(self.tmp, "no-dir", "m.ppd")
        with self.assertRaises(ppdsbi.Error):
            self.model.save(d)
        self.assertFalse(os.path.exists(os.path.dirname(d)))

    def test_out_of_prior(self):
        th = self.theta[0].astype(np.float64)
        th[1] = 100.0
        with self.assertRaises(ppdsbi.Error) as c:
            ppdsbi.simulate_one(th, bins=BINS)
        self.assertIn("c_s", str(c.exception))

    def test_train_bad_shapes(self):
        with self.assertRaises(ValueError):
            ppdsbi.train(self.theta[:10], self.x[:9])
        bad = self.x[:50].copy()
        bad[:] = np.nan
        with self.assertRaises(ppdsbi.Error):
            ppdsbi.train(self.theta[:50], bad, **TRAIN_KW)

    def test_progress_callback(self):
        seen = []
        ppdsbi.simulate(8, seed=1, bins=BINS, progress=lambda w, d, t, i: seen.append((w, d, t)))
        self.assertTrue(any(w == "simulate" and d == t == 8 for w, d, t in seen))


if __name__ == "__main__":
    unittest.main()
