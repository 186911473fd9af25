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


class CLICase(unittest.TestCase):
    """A class of tests that needs build/ppdsbi and a temporary directory
    (cls.tmp, removed afterwards); subclasses make their inputs in prepare()."""

    @classmethod
    def setUpClass(cls):
        if not os.path.exists(CLI):
            raise unittest.SkipTest("build/ppdsbi not built (make)")
        cls.tmp = tempfile.mkdtemp(prefix="ppdsbi_py_")
        cls.prepare()

    @classmethod
    def prepare(cls):
        pass

    @classmethod
    def tearDownClass(cls):
        shutil.rmtree(cls.tmp, ignore_errors=True)


class Fixture(CLICase):
    """One simulated dataset and one model, made by the CLI and by Python."""

    @classmethod
    def prepare(cls):
        cls.sims = os.path.join(cls.tmp, "sims")
        run("simulate", "-n", 240, "--seed", 11, "--bins", BINS, "--threads", 2, "--out", cls.sims)
        cls.model_cli = os.path.join(cls.tmp, "cli.ppd")
        run("train", "--data", cls.sims, "--out", cls.model_cli, *TRAIN)
        cls.theta, cls.x, cls.meta = ppdsbi.simulate(240, seed=11, bins=BINS, threads=1)
        cls.model = ppdsbi.train(cls.theta, cls.x, meta=cls.meta, **TRAIN_KW)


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

    def test_train_embed_same_as_cli(self):
        out_cli = os.path.join(self.tmp, "emb_cli.ppd")
        run("train", "--data", self.sims, "--out", out_cli, "--embed", "mlp:8:3", "--max-epochs-flow", "2",
            "--seed", "5", "--hidden", "16")
        m = ppdsbi.train(self.theta, self.x, meta=self.meta, embed="mlp:8:3", max_epochs_flow=2, seed=5, hidden=16)
        out = os.path.join(self.tmp, "emb_py.ppd")
        m.save(out)
        with open(out, "rb") as a, open(out_cli, "rb") as b:
            self.assertEqual(a.read(), b.read())
        self.assertEqual(m.context, 3)
        self.assertFalse(m.has_encoder)
        m.close()
        with self.assertRaises(ppdsbi.Error) as c:
            ppdsbi.train(self.theta, self.x, meta=self.meta, embed="mlp:0")
        self.assertIn("width 0", str(c.exception))

    def test_train_flow_options_same_as_cli(self):
        out_cli = os.path.join(self.tmp, "maf_cli.ppd")
        run("train", "--data", self.sims, "--out", out_cli, "--flow", "maf", "--ensemble", "2", "--max-epochs-flow", "2",
            "--seed", "5", "--hidden", "16", "--no-encoder")
        m = ppdsbi.train(self.theta, self.x, meta=self.meta, flow="maf", ensemble=2, max_epochs_flow=2, seed=5, hidden=16,
                         no_encoder=True)
        out = os.path.join(self.tmp, "maf_py.ppd")
        m.save(out)
        with open(out, "rb") as a, open(out_cli, "rb") as b:
            self.assertEqual(a.read(), b.read())
        m.close()
        # a different kind gives a different file
        m = ppdsbi.train(self.theta, self.x, meta=self.meta, flow="nsf", ensemble=2, bins=4, max_epochs_flow=2, seed=5,
                         hidden=16, no_encoder=True)
        m.save(out)
        with open(out, "rb") as a, open(out_cli, "rb") as b:
            self.assertNotEqual(a.read(), b.read())
        m.close()
        with self.assertRaises(ValueError):
            ppdsbi.train(self.theta, self.x, meta=self.meta, flow="spline")
        with self.assertRaises(ppdsbi.Error) as c:
            ppdsbi.train(self.theta, self.x, meta=self.meta, ensemble=65, no_encoder=True)
        self.assertIn("n_flows", str(c.exception))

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


# ---- observe (ingestion of a spectrum) and mcmc (the exact posterior) ----

LAMBDA0_AIR = 6300.304
C_KMS = 299792.458
OBS_GRID = ["--bins", 1000, "--rays", 16, "--nr", 32, "--lsf-sigma", 3, "--grid", "-150:150:2", "--snr", "20:100"]


def write_spectrum(path, v_line=12.0, nan_rows=(), step_kms=0.8, seed=1, err=True, vacuum=False):
    """A synthetic [O I] 6300 spectrum as a text file: air (or vacuum)
    wavelengths over +-900 km/s in step_kms pixels, a Gaussian line of 15 km/s
    sigma at v_line in the file's frame on a sloped continuum of 20, noise of
    sd 0.2 (the third column); NaN fluxes in nan_rows."""
    rng = np.random.default_rng(seed)
    v = np.arange(-900.0, 900.0, step_kms)
    lam = LAMBDA0_AIR * (1.0 + v / C_KMS)
    if vacuum:
        lam = lam * 1.000277   # roughly air -> vacuum at 6300 A (n - 1 = 2.77e-4)
    flux = 20.0 * (1.0 + 0.4 * np.exp(-0.5 * (v - v_line) ** 2 / 15.0 ** 2)) * (1.0 + 0.02 * v / 100.0)
    flux += rng.normal(scale=0.2, size=v.size)
    with open(path, "w") as f:
        f.write("# synthetic [O I] 6300 test spectrum\n# wave_air_A, flux, err\n")
        for i, (a, b) in enumerate(zip(lam, flux)):
            fl = "nan" if i in nan_rows else "%.6e" % b
            f.write("%.6f, %s, %.3f\n" % (a, fl, 0.2) if err else "%.6f %s\n" % (a, fl))
    return v, lam, flux


class TestObserve(CLICase):
    """ppdsbi.observe against `ppdsbi observe` on a synthetic text spectrum."""

    @classmethod
    def prepare(cls):
        cls.grid = os.path.join(cls.tmp, "g")
        run("simulate", "-n", 2, "--seed", 2, *OBS_GRID, "--out", cls.grid)
        cls.spec = os.path.join(cls.tmp, "spec.txt")
        write_spectrum(cls.spec, nan_rows=(400, 1201, 1202))

    OPTS = ["--rv", 12, "--R", 60000, "--err-col", 3, "--mask", "30:36,-60:-55", "--continuum",
            "-800:-200,200:800", "--seed", 4]
    KW = dict(rv=12, R=60000, err_col=3, mask=[(30, 36), (-60, -55)], continuum=[(-800, -200), (200, 800)], seed=4)

    def test_bitwise_with_cli(self):
        out = os.path.join(self.tmp, "X.npy")
        run("observe", "--in", self.spec, "--grid", self.grid, "--out", out, *self.OPTS)
        with open(os.path.join(self.tmp, "X.json")) as f:
            cli_report = f.read()
        cli_x = np.load(out)
        o = ppdsbi.observe(self.spec, grid=self.grid, **self.KW)
        self.assertEqual(cli_x.dtype, np.float32)
        self.assertTrue(np.array_equal(o.x, cli_x))
        self.assertEqual(o.report_text, cli_report)
        self.assertEqual(o.report["nan_pixels_masked"], 3)
        self.assertEqual("".join("1" if m else "0" for m in o.mask), o.report["mask"])
        self.assertTrue(np.allclose(o.sigma, o.report["sigma"], rtol=1e-5, atol=0))
        # arrays in (read_spectrum) give the same bits; the grid as a Model-free meta text too
        w, f, e = ppdsbi.read_spectrum(self.spec, err_col=3)
        self.assertEqual(w.shape, (2250,))
        self.assertTrue(np.isnan(f[400]))
        o2 = ppdsbi.observe(w, f, e, grid=ppdsbi.read_meta(self.grid), input=self.spec, **self.KW)
        self.assertTrue(np.array_equal(o2.x, cli_x))
        self.assertEqual(o2.report_text, cli_report)
        # save() writes what `ppdsbi observe --out` writes
        y = os.path.join(self.tmp, "Y.npy")
        o.save(y)
        self.assertTrue(np.array_equal(np.load(y), cli_x))
        with open(os.path.join(self.tmp, "Y.json")) as fh:
            self.assertEqual(fh.read(), cli_report)

    def test_known_answers(self):
        # the line sits at +12 km/s in the file's frame: with rv = 12 its peak is at 0 in the star's
        # frame, the continuum (20 at v = 0, slope 2% per 100 km/s) is divided out, and the
        # normalised contrast is 0.4 (before the 15 km/s line is smoothed by the 2 km/s pixels)
        o = ppdsbi.observe(self.spec, grid=self.grid, rv=12, lsf_sigma=3)
        self.assertLess(abs(o.v[np.argmax(o.x)]), 3.0)
        self.assertAlmostEqual(o.report["continuum_fit"]["level_at_v0"], 20.0, delta=0.1)
        self.assertAlmostEqual(o.report["continuum_fit"]["slope_per_100kms"], 0.02, delta=0.003)
        self.assertAlmostEqual(float(o.x.max()), 1.4, delta=0.05)
        # without an error column the noise comes from the continuum's scatter: sd 0.2 / 20 = 0.01
        # per 0.8 km/s file pixel -> 0.01 / sqrt(2 / 0.8) per 2 km/s model pixel
        self.assertAlmostEqual(float(np.median(o.sigma)), 0.01 / math.sqrt(2.5), delta=0.001)
        # read as vacuum wavelengths, the same file puts the line c (n - 1) ~ 83 km/s to the blue
        ov = ppdsbi.observe(self.spec, grid=self.grid, rv=12, vacuum=True)
        self.assertAlmostEqual(float(ov.v[np.argmax(ov.x)]), -83.0, delta=4.0)

    def test_errors_leave_nothing(self):
        w, f, _ = ppdsbi.read_spectrum(self.spec)
        out = os.path.join(self.tmp, "bad", "X.npy")
        os.makedirs(os.path.dirname(out))
        cases = [
            (lambda: ppdsbi.observe(w, f[:-1], grid=self.grid, out=out), "differ in length"),
            (lambda: ppdsbi.observe(np.where(np.arange(w.size) == 5, np.nan, w), f, grid=self.grid, out=out),
             "row 6: wavelength nan"),
            (lambda: ppdsbi.observe(os.path.join(self.tmp, "none.txt"), grid=self.grid, out=out), "none.txt"),
            (lambda: ppdsbi.observe(self.spec, grid=os.path.join(self.tmp, "nogrid"), out=out), "nogrid"),
            (lambda: ppdsbi.observe(self.spec, grid=self.spec, out=out), "neither a model file"),
            (lambda: ppdsbi.observe(self.spec, grid=self.grid, rv=2000, out=out), "not inside the file"),
            (lambda: ppdsbi.observe(self.spec, grid=self.grid, mask=[(-150, 20)], out=out), "in-painted"),
            (lambda: ppdsbi.observe(self.spec, grid=self.grid, out=os.path.join(self.tmp, "nodir", "X.npy")),
             "nodir"),
            (lambda: ppdsbi.read_spectrum(os.path.join(self.tmp, "g", "theta.npy")), "theta.npy"),
        ]
        for fn, msg in cases:
            with self.assertRaises(ppdsbi.Error) as c:
                fn()
            self.assertIn(msg, str(c.exception))
            self.assertEqual(os.listdir(os.path.dirname(out)), [])
        self.assertFalse(os.path.exists(os.path.join(self.tmp, "nodir")))
        # the same input through the CLI: exit 2 and no output either
        p = subprocess.run([CLI, "observe", "--in", self.spec, "--grid", self.grid, "--rv", "2000", "--out", out],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.assertEqual(p.returncode, 2)
        self.assertIn("not inside the file", p.stderr.decode())
        self.assertEqual(os.listdir(os.path.dirname(out)), [])


class TestObservedSpectra(unittest.TestCase):
    """Real spectra, when the repository sits beside ../shared/observed."""

    def test_shared_spectrum_bitwise(self):
        d = os.path.join(ROOT, "..", "shared", "observed", "oi6300_spectra")
        if not os.path.isdir(d):
            self.skipTest("no %s: the real spectra are not beside this checkout" % os.path.normpath(d))
        if not os.path.exists(CLI):
            self.skipTest("build/ppdsbi not built (make)")
        files = sorted(f for f in os.listdir(d) if "UVES" in f and f.endswith(".txt"))
        if not files:
            self.skipTest("no UVES spectrum in %s" % d)
        tmp = tempfile.mkdtemp(prefix="ppdsbi_pyshared_")
        try:
            grid = os.path.join(tmp, "g")
            run("simulate", "-n", 2, "--seed", 2, "--bins", 2000, "--rays", 16, "--nr", 32, "--lsf-R", "40000:80000",
                "--grid", "-192:192:1.5", "--snr", "5:200", "--out", grid)
            spec, out = os.path.join(d, files[0]), os.path.join(tmp, "X.npy")
            run("observe", "--in", spec, "--grid", grid, "--rv", 11.5, "--R", 65000, "--out", out)
            o = ppdsbi.observe(spec, grid=grid, rv=11.5, R=65000)
            self.assertTrue(np.array_equal(o.x, np.load(out)))
            with open(os.path.join(tmp, "X.json")) as f:
                self.assertEqual(o.report_text, f.read())
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


class TestMCMC(CLICase):
    """ppdsbi.mcmc against `ppdsbi mcmc` (tiny chain: bitwise, not converged)."""

    @classmethod
    def prepare(cls):
        cls.data = os.path.join(cls.tmp, "d")
        run("simulate", "-n", 2, "--seed", 11, "--bins", BINS, "--out", cls.data)
        x = np.load(os.path.join(cls.data, "x.npy"))[0]
        rng = np.random.default_rng(2)
        cls.x = (x + rng.normal(scale=0.01, size=x.size)).astype(np.float32)
        cls.xpath = os.path.join(cls.tmp, "x.npy")
        np.save(cls.xpath, cls.x)

    def test_bitwise_with_cli(self):
        out = os.path.join(self.tmp, "S.npy")
        p = subprocess.run([CLI, "mcmc", "--x", self.xpath, "--sigma", "0.01", "--meta", os.path.join(self.data, "meta.json"),
                            "--out", out, "-n", "6", "--walkers", "18", "--burn", "2", "--init-draws", "20",
                            "--seed", "3", "--threads", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.assertEqual(p.returncode, 4, p.stderr.decode())   # written, but 6 steps are not 50 tau
        self.assertIn("NOT CONVERGED", p.stderr.decode())
        with self.assertWarns(RuntimeWarning):
            r = ppdsbi.mcmc(self.x, sigma=0.01, meta=self.data, n=6, walkers=18, burn=2, init_draws=20, seed=3,
                            threads=1)
        cli = np.load(out)
        self.assertEqual(cli.shape, (6 * 18, 9))
        self.assertTrue(np.array_equal(r.samples, cli))
        self.assertEqual(r.chain.shape, (6, 18, 9))
        self.assertFalse(r.converged)
        self.assertEqual(r.tau.shape, (9,))
        self.assertTrue(0.0 <= r.acceptance <= 1.0)
        self.assertTrue(np.allclose(r.mean, r.chain.reshape(-1, 9).mean(axis=0), rtol=1e-12, atol=1e-12))
        lo = np.array([q["lo"] for q in ppdsbi.params()])
        hi = np.array([q["hi"] for q in ppdsbi.params()])
        self.assertTrue(((r.samples >= lo) & (r.samples <= hi)).all())
        # the printed start is the chain's start: the best of the 20 draws
        self.assertIn("log posterior %.2f" % r.start["log_post"], p.stdout.decode())
        self.assertIn("acceptance %.3f" % r.acceptance, p.stdout.decode())

    def test_errors(self):
        kw = dict(meta=self.data, n=4, walkers=18, init_draws=2, warn=False)
        bad_x = self.x.copy()
        bad_x[3] = np.nan
        err0 = np.full(self.x.size, 0.01)
        err0[7] = 0.0
        cases = [
            (lambda: ppdsbi.mcmc(self.x[:-1], sigma=0.01, **kw), "dataset's spectra %d" % BINS),
            (lambda: ppdsbi.mcmc(bad_x, sigma=0.01, **kw), "bin 3"),
            (lambda: ppdsbi.mcmc(self.x, err=err0, **kw), "bin 7"),
            (lambda: ppdsbi.mcmc(self.x, err=err0[:-1], **kw), "sigma %d" % (BINS - 1)),
            (lambda: ppdsbi.mcmc(self.x, sigma=0.01, meta=os.path.join(self.tmp, "none.json"), n=4), "none.json"),
            (lambda: ppdsbi.mcmc(self.x, sigma=0.01, meta='{"format": "other"}', n=4), "not a ppdsbi dataset"),
            (lambda: ppdsbi.mcmc(self.x, sigma=0.01, meta=self.data, n=4, walkers=17), "walkers"),
        ]
        for fn, msg in cases:
            with self.assertRaises(ppdsbi.Error) as c:
                fn()
            self.assertIn(msg, str(c.exception))
        with self.assertRaises(ValueError):
            ppdsbi.mcmc(self.x, meta=self.data)


if __name__ == "__main__":
    unittest.main()
