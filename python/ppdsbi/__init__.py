"""ppdsbi from Python: simulation-based inference of disk-wind line profiles.

A ctypes binding (numpy only) over the C library ppdsbi.h, built as a shared
library by ``make shared`` (build/libppdsbi.so). The same seeds give the same
numbers as the ``ppdsbi`` command line.

    import ppdsbi
    theta, x, meta = ppdsbi.simulate(3000, seed=1, bins=1000, threads=2)
    model = ppdsbi.train(theta, x, meta=meta, seed=1, filters=(32, 64, 128),
                         epochs_encoder=10, threads=2)
    model.save("model.ppd")
    samples, logq = model.posterior(x[0], n=1000, seed=7, log_prob=True)
    theta_map, lp = model.map(x[0])
    obs = ppdsbi.observe("spec.txt", grid=model, rv=20.0, R=65000)   # = ppdsbi observe
    samples = model.posterior(obs.x, n=1000, seed=7)
    ref = ppdsbi.mcmc(x_noisy, sigma=0.01, meta=meta, n=2000, seed=3)    # = ppdsbi mcmc

Every library error is raised as ``ppdsbi.Error`` carrying the library's
message; nothing is written when a call fails (model files are written
atomically by the library).
"""
import ctypes as C
import json
import os
import subprocess
import sys

import numpy as np

__all__ = ["Error", "Model", "simulate", "simulate_one", "train", "load", "params",
           "velocity_grid", "sbc", "read_spectrum", "read_meta", "observe", "Observation", "mcmc",
           "MCMCResult", "library_path", "version"]

# ppd_status values (the order of PPD_STATUS_LIST in ppdsbi.h >>core).
STATUS = ["ok", "invalid argument", "out of memory", "arena full", "shape mismatch",
          "non-finite value", "parameter outside the prior support",
          "maximum number of steps reached", "step size underflow",
          "iteration did not converge", "no physical solution", "I/O error",
          "bad or corrupt file format", "unsupported file version", "checksum mismatch",
          "unsupported"]


class Error(RuntimeError):
    """A ppdsbi library error: ``status`` (int), ``status_name`` and the message."""

    def __init__(self, status, message):
        self.status = status
        self.status_name = STATUS[status] if 0 <= status < len(STATUS) else "status %d" % status
        self.message = message
        super().__init__("%s: %s" % (self.status_name, message) if message else self.status_name)


_HERE = os.path.dirname(os.path.abspath(__file__))
_LIBNAME = "libppdsbi.dylib" if sys.platform == "darwin" else "libppdsbi.so"


def _find_library():
    """PPDSBI_LIB, the copy installed beside this file, or the repository's build/ (built on demand)."""
    env = os.environ.get("PPDSBI_LIB")
    if env:
        return env
    here = os.path.join(_HERE, _LIBNAME)
    if os.path.exists(here):
        return here
    repo = os.path.dirname(os.path.dirname(_HERE))
    built = os.path.join(repo, "build", _LIBNAME)
    if not os.path.exists(built) and os.path.exists(os.path.join(repo, "ppdsbi.h")):
        subprocess.run(["make", "-C", repo, "shared"], check=True, stdout=sys.stderr)
    if os.path.exists(built):
        return built
    raise ImportError("ppdsbi: no %s: run `make shared` in the repository or set PPDSBI_LIB" % _LIBNAME)


library_path = _find_library()
_lib = C.CDLL(library_path)

_MSG_FN = C.CFUNCTYPE(None, C.c_char_p)
_PROGRESS_FN = C.CFUNCTYPE(None, C.c_char_p, C.c_long, C.c_long, C.c_char_p)
_f32p = np.ctypeslib.ndpointer(dtype=np.float32, flags="C_CONTIGUOUS")
_f64p = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")
_ERRCAP = 256


class _SimOpts(C.Structure):
    _fields_ = [("bins", C.c_int), ("vmax", C.c_double), ("norm", C.c_int),
                ("rays", C.c_int), ("nr", C.c_int), ("paper_rays", C.c_int)]


class _TrainOpts(C.Structure):
    _fields_ = [("seed", C.c_uint64), ("threads", C.c_int), ("no_encoder", C.c_int),
                ("epochs_encoder", C.c_int), ("max_epochs_flow", C.c_int), ("batch", C.c_int),
                ("hidden", C.c_int), ("transforms", C.c_int), ("patience", C.c_int),
                ("no_truncate", C.c_int), ("filters", C.c_int * 3), ("test_frac", C.c_double),
                ("lr", C.c_double), ("embed", C.c_char_p), ("flow_kind", C.c_int), ("n_flows", C.c_int),
                ("bins", C.c_int)]


def _sig(name, res, args):
    f = getattr(_lib, name)
    f.restype = res
    f.argtypes = args
    return f


_vp, _cp, _i, _l, _u64, _d = C.c_void_p, C.c_char_p, C.c_int, C.c_long, C.c_uint64, C.c_double
_version = _sig("ppd_version_string", _cp, [])
_nparam = _sig("ppd_py_nparam", _i, [])
_param = _sig("ppd_py_param", _i, [_i, C.POINTER(_cp), C.POINTER(_cp), C.POINTER(_cp),
                                   C.POINTER(_d), C.POINTER(_d)])
_grid = _sig("ppd_py_grid", _i, [C.POINTER(_SimOpts), C.POINTER(_i), _vp, _i, _cp])
_simulate = _sig("ppd_py_simulate_shard", _i, [C.POINTER(_SimOpts), _u64, _l, _l, _l, _l, _l, _i, _vp, _vp, _cp,
                                               C.c_size_t, C.POINTER(_l), _MSG_FN, _PROGRESS_FN, _cp])
_simulate_one = _sig("ppd_py_simulate_one", _i, [C.POINTER(_SimOpts), _f64p, _f32p, _cp])
_train = _sig("ppd_py_train", _i, [_f32p, _f32p, _i, _i, _i, C.POINTER(_TrainOpts), _vp, _vp, _vp, _vp, _vp,
                                   _cp, _MSG_FN, _PROGRESS_FN, C.POINTER(_vp), _vp, _vp, _cp])
_load = _sig("ppd_py_model_load", _i, [_cp, C.POINTER(_vp), _cp])
_save = _sig("ppd_py_model_save", _i, [_vp, _cp, _cp])
_free_model = _sig("ppd_py_model_free", None, [_vp])
_dims = _sig("ppd_py_model_dims", None, [_vp, C.POINTER(_i), C.POINTER(_i), C.POINTER(_i), C.POINTER(_i)])
_mparam = _sig("ppd_py_model_param", None, [_vp, _i, C.POINTER(_cp), C.POINTER(_cp), C.POINTER(_d), C.POINTER(_d)])
_meta = _sig("ppd_py_model_meta", _cp, [_vp])
_posterior = _sig("ppd_py_posterior", _i, [_vp, _f32p, _i, _i, _u64, _i, _vp, _vp, _vp, _cp])
_log_prob = _sig("ppd_py_log_prob", _i, [_vp, _f32p, _i, _f32p, _i, _f32p, _cp])
_map = _sig("ppd_py_map", _i, [_vp, _f32p, _i, _i, _i, _u64, _i, _f32p, _f32p, _cp])
_sbc = _sig("ppd_py_sbc", _i, [_i, _i, _i, _f64p, _f64p, _vp, _vp, _vp, _vp, _vp, _i, _u64,
                               C.POINTER(_vp), _cp])
_pyfree = _sig("ppd_py_free", None, [_vp])


class _ObsOpts(C.Structure):
    _fields_ = [("vacuum", C.c_int), ("err_col", C.c_int), ("rv", C.c_double), ("R", C.c_double),
                ("lsf_sigma", C.c_double), ("max_upsample", C.c_double), ("line_lo", C.c_double),
                ("line_hi", C.c_double), ("seed", C.c_uint64), ("n_mask", C.c_int), ("n_cont", C.c_int),
                ("mask", C.c_double * 64), ("cont", C.c_double * 64)]


class _MCMCOpts(C.Structure):
    _fields_ = [("walkers", C.c_int), ("thin", C.c_int), ("threads", C.c_int), ("n", C.c_long),
                ("burn", C.c_long), ("init_draws", C.c_long), ("seed", C.c_uint64)]


_read_meta = _sig("ppd_py_read_meta", _i, [_cp, C.POINTER(_vp), _cp])
_obs_grid = _sig("ppd_py_obs_grid", _i, [_cp, C.POINTER(_i), C.POINTER(_d), C.POINTER(_d), _cp])
_spec_read = _sig("ppd_py_spectrum_read", _i, [_cp, _i, C.POINTER(_vp), C.POINTER(_i), C.POINTER(_i), _cp])
_spec_get = _sig("ppd_py_spectrum_get", None, [_vp, _f64p, _f64p, _vp])
_spec_free = _sig("ppd_py_spectrum_free", None, [_vp])
_observe = _sig("ppd_py_observe", _i, [_cp, _f64p, _f64p, _vp, _i, _i, _i, _cp, C.POINTER(_ObsOpts), _i, _f32p,
                                       _f32p, np.ctypeslib.ndpointer(dtype=np.uint8, flags="C_CONTIGUOUS"),
                                       C.POINTER(_vp), _cp, _vp, _cp])
_mcmc = _sig("ppd_py_mcmc", _i, [_cp, _f32p, _i, _f64p, _i, C.POINTER(_MCMCOpts), _MSG_FN, _PROGRESS_FN,
                                 C.POINTER(_vp), _vp, _cp])
_mcmc_dims = _sig("ppd_py_mcmc_dims", None, [_vp, C.POINTER(_l), C.POINTER(_i), C.POINTER(_i)])
_mcmc_get = _sig("ppd_py_mcmc_get", None, [_vp] + [_vp] * 10)
_mcmc_free = _sig("ppd_py_mcmc_free", None, [_vp])
_obs_save = _sig("ppd_py_obs_save", _i, [_cp, _f32p, _i, _cp, _cp])

NORMS = {"continuum": 0, "luminosity": 1, "area": 2}


def version():
    """The library's version string."""
    return _version().decode()


def _check(status, errbuf):
    if status != 0:
        raise Error(status, errbuf.value.decode(errors="replace"))


def _callbacks(progress):
    """(msg, progress) C callbacks; progress(what, done, total, info) or None (silent)."""
    if progress is None:
        return _MSG_FN(0), _PROGRESS_FN(0)

    def on_msg(msg):
        try:
            progress("log", 0, 0, msg.decode(errors="replace"))
        except Exception:  # an exception must not cross the C frames
            pass

    def on_progress(what, done, total, info):
        try:
            progress(what.decode(errors="replace"), done, total, info.decode(errors="replace") if info else "")
        except Exception:
            pass
    return _MSG_FN(on_msg), _PROGRESS_FN(on_progress)


def _f32(a, name, ndim=None):
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise TypeError("%s: want a numeric array, got dtype %s" % (name, a.dtype))
    a = np.ascontiguousarray(a, dtype=np.float32)
    if ndim is not None and a.ndim not in ndim:
        raise ValueError("%s: want %s dimensions, got shape %s" % (name, " or ".join(map(str, ndim)), a.shape))
    return a


def _sim_opts(bins, vmax, norm, rays, nr, paper_rays):
    if norm not in NORMS:
        raise ValueError("norm: want one of %s, got %r" % (sorted(NORMS), norm))
    return _SimOpts(bins, vmax, NORMS[norm], rays, nr, 1 if paper_rays else 0)


def params():
    """The 9 model parameters: list of dicts name, unit, scale, lo, hi (model coordinates)."""
    out = []
    for i in range(_nparam()):
        n, u, s = _cp(), _cp(), _cp()
        lo, hi = _d(), _d()
        _param(i, C.byref(n), C.byref(u), C.byref(s), C.byref(lo), C.byref(hi))
        out.append({"name": n.value.decode(), "unit": u.value.decode(), "scale": s.value.decode(),
                    "lo": lo.value, "hi": hi.value})
    return out


def velocity_grid(bins=4000, vmax=0.0, norm="continuum"):
    """Velocity of each bin (km/s) of the forward model's grid."""
    o = _sim_opts(bins, vmax, norm, 0, 0, False)
    err = C.create_string_buffer(_ERRCAP)
    nx = _i()
    _check(_grid(C.byref(o), C.byref(nx), None, 0, err), err)
    v = np.zeros(nx.value, dtype=np.float64)
    _check(_grid(C.byref(o), C.byref(nx), v.ctypes.data, nx.value, err), err)
    return v


class Meta(dict):
    """meta.json of a simulated dataset as a dict; .text is the exact JSON text
    (the text `ppdsbi simulate` writes, which train() stores in the model)."""
    text = ""


def simulate(n, seed=0, bins=4000, vmax=0.0, norm="continuum", threads=1, rays=0, nr=0, paper_rays=False,
             shard=None, progress=None):
    """Draw n parameter sets from the prior and simulate their spectra, as
    ``ppdsbi simulate -n N --seed S --bins B [--shard i/K]``: row i depends
    only on (seed, i), whatever the thread count. Returns (theta (m, 9)
    float32 in model coordinates, x (m, bins) float32, Meta)."""
    n = int(n)
    si, sk = (0, 1) if shard is None else (int(shard[0]), int(shard[1]))
    if n < 1 or sk < 1 or not 0 <= si < sk:
        raise ValueError("simulate: want n >= 1 and shard (i, K) with 0 <= i < K")
    if seed < 0 or threads < 1 or bins < 2:
        raise ValueError("simulate: want seed >= 0, threads >= 1, bins >= 2")
    i0, i1 = int(float(n) * si / sk), int(float(n) * (si + 1) / sk)
    o = _sim_opts(bins, vmax, norm, rays, nr, paper_rays)
    err = C.create_string_buffer(_ERRCAP)
    nx = _i()
    _check(_grid(C.byref(o), C.byref(nx), None, 0, err), err)
    m = i1 - i0
    theta = np.zeros((m, _nparam()), dtype=np.float32)
    x = np.zeros((m, nx.value), dtype=np.float32)
    cap = 64 * 1024 + nx.value * 16
    meta = C.create_string_buffer(cap)
    redraws = _l()
    cb = _callbacks(progress)
    _check(_simulate(C.byref(o), int(seed), i0, i1, si, sk, n, int(threads), theta.ctypes.data, x.ctypes.data,
                     meta, cap, C.byref(redraws), cb[0], cb[1], err), err)
    md = Meta(json.loads(meta.value.decode()))
    md.text = meta.value.decode()
    return theta, x, md


def simulate_one(theta, bins=4000, vmax=0.0, norm="continuum", rays=0, nr=0, paper_rays=False):
    """The spectrum of one parameter vector (9 values, model coordinates)."""
    th = np.ascontiguousarray(theta, dtype=np.float64)
    if th.shape != (_nparam(),):
        raise ValueError("simulate_one: theta must have %d values, got shape %s" % (_nparam(), th.shape))
    o = _sim_opts(bins, vmax, norm, rays, nr, paper_rays)
    err = C.create_string_buffer(_ERRCAP)
    nx = _i()
    _check(_grid(C.byref(o), C.byref(nx), None, 0, err), err)
    x = np.zeros(nx.value, dtype=np.float32)
    _check(_simulate_one(C.byref(o), th, x, err), err)
    return x


def _strings(seq, d, name):
    if seq is None:
        return None, None
    seq = list(seq)
    if len(seq) != d:
        raise ValueError("%s: want %d strings, got %d" % (name, d, len(seq)))
    keep = [s.encode() for s in seq]
    arr = (_cp * d)(*keep)
    return arr, keep


def train(theta, x, meta=None, seed=0, threads=1, filters=None, epochs_encoder=0, max_epochs_flow=0,
          batch=0, hidden=0, transforms=0, lr=0.0, patience=0, test_frac=0.0, no_encoder=False,
          no_truncate=False, lo=None, hi=None, names=None, units=None, vgrid=None, progress=None, embed=None,
          flow=None, ensemble=0, bins=0):
    """Train the encoder and the flow on (theta (n, d), x (n, l)), as ``ppdsbi
    train``. Zero options mean the library's defaults. flow: "nsf" (spline
    flows, the default) or "maf" (the paper's affine MAF), as ``train --flow``;
    ensemble: the number of flows mixed (0: the default, 3), as ``--ensemble``;
    bins: spline bins (0: 10), as ``--bins``. embed: an embedding-net
    spec as ``train --embed`` ("mlp:64,64", "cnn:8,16", optionally ":OUT"),
    trained with the flow instead of the encoder. meta: the dict from
    simulate() (or a meta.json text): its names, units, prior box and velocity
    grid are used as the CLI uses them, unless given explicitly. Returns a Model."""
    th = _f32(theta, "theta", (1, 2))
    xx = _f32(x, "x", (1, 2))
    if th.ndim == 1:
        th = th[:, None]
    if xx.ndim == 1:
        xx = xx[:, None]
    n, d = th.shape
    l = xx.shape[1]
    if xx.shape[0] != n:
        raise ValueError("train: theta has %d rows and x %d" % (n, xx.shape[0]))
    meta_text = None
    if meta is not None:
        if isinstance(meta, bytes):
            meta = meta.decode()
        md = json.loads(meta) if isinstance(meta, str) else meta
        meta_text = meta if isinstance(meta, str) else (getattr(meta, "text", "") or json.dumps(md, indent=2))
        if names is None and len(md.get("names", [])) == d:
            names = md["names"]
        if units is None and len(md.get("units", [])) == d:
            sc = md.get("scales", [])
            units = ["log10 " + u if len(sc) == d and sc[j] == "log10" else u for j, u in enumerate(md["units"])]
        if lo is None and hi is None and len(md.get("lo", [])) == d and len(md.get("hi", [])) == d:
            lo, hi = md["lo"], md["hi"]
        if vgrid is None and len(md.get("velocity_kms", [])) == l:
            vgrid = md["velocity_kms"]
    if (lo is None) != (hi is None):
        raise ValueError("train: give both lo and hi, or neither")
    lo_a = None if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
    hi_a = None if hi is None else np.ascontiguousarray(hi, dtype=np.float64)
    if lo_a is not None and (lo_a.shape != (d,) or hi_a.shape != (d,)):
        raise ValueError("train: lo and hi need %d values each" % d)
    vg = None if vgrid is None else np.ascontiguousarray(vgrid, dtype=np.float32)
    if vg is not None and vg.shape != (l,):
        raise ValueError("train: vgrid needs %d values" % l)
    na, keep_n = _strings(names, d, "names")
    ua, keep_u = _strings(units, d, "units")
    o = _TrainOpts()
    o.seed, o.threads, o.no_encoder = int(seed), int(threads), 1 if no_encoder else 0
    o.epochs_encoder, o.max_epochs_flow, o.batch = int(epochs_encoder), int(max_epochs_flow), int(batch)
    o.hidden, o.transforms, o.patience = int(hidden), int(transforms), int(patience)
    o.no_truncate, o.test_frac, o.lr = 1 if no_truncate else 0, float(test_frac), float(lr)
    o.embed = embed.encode() if embed else None
    if flow not in (None, "maf", "nsf"):
        raise ValueError("train: flow wants 'maf' or 'nsf', not %r" % (flow,))
    o.flow_kind = 0 if flow is None else (1 if flow == "maf" else 2)
    o.n_flows, o.bins = int(ensemble), int(bins)
    if filters is not None:
        f = [int(v) for v in filters]
        if len(f) != 3 or min(f) < 1:
            raise ValueError("train: filters wants three positive integers")
        o.filters[:] = f
    err = C.create_string_buffer(_ERRCAP)
    h = _vp()
    rep_i = (C.c_int * 6)()
    rep_d = (C.c_double * 2)()
    cb = _callbacks(progress)
    _check(_train(th, xx, n, d, l, C.byref(o), None if lo_a is None else lo_a.ctypes.data,
                  None if hi_a is None else hi_a.ctypes.data, na, ua, None if vg is None else vg.ctypes.data,
                  meta_text.encode() if meta_text else None, cb[0], cb[1], C.byref(h), rep_i, rep_d, err), err)
    del keep_n, keep_u
    m = Model(h)
    m.report = {"n_rows": rep_i[0], "n_dropped": rep_i[1], "n_test": rep_i[2], "n_used": rep_i[3],
                "enc_epochs": rep_i[4], "flow_epochs": rep_i[5], "enc_val_loss": rep_d[0],
                "flow_best_val": rep_d[1]}
    return m


def load(path):
    """A model file written by ``ppdsbi train`` or Model.save."""
    err = C.create_string_buffer(_ERRCAP)
    h = _vp()
    _check(_load(os.fsencode(path), C.byref(h), err), err)
    return Model(h)


class Model:
    """A trained posterior (encoder + flow). Use ppdsbi.train() or ppdsbi.load()."""

    def __init__(self, handle):
        self._h = handle
        self.report = None
        d, l, c, he = _i(), _i(), _i(), _i()
        _dims(handle, C.byref(d), C.byref(l), C.byref(c), C.byref(he))
        self.d, self.l, self.context, self.has_encoder = d.value, l.value, c.value, bool(he.value)
        self.names, self.units, self.lo, self.hi = [], [], np.zeros(self.d), np.zeros(self.d)
        for j in range(self.d):
            n, u, lo, hi = _cp(), _cp(), _d(), _d()
            _mparam(handle, j, C.byref(n), C.byref(u), C.byref(lo), C.byref(hi))
            self.names.append(n.value.decode())
            self.units.append(u.value.decode())
            self.lo[j], self.hi[j] = lo.value, hi.value
        mt = _meta(handle)
        self.meta = mt.decode() if mt else None

    def close(self):
        """Free the model now (otherwise when garbage-collected)."""
        if self._h:
            _free_model(self._h)
            self._h = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *a):
        self.close()

    def _handle(self):
        if not self._h:
            raise ValueError("ppdsbi.Model: closed")
        return self._h

    def _spectra(self, x):
        xx = _f32(x, "x", (1, 2))
        single = xx.ndim == 1
        if single:
            xx = xx[None, :]
        if xx.shape[1] != self.l:
            raise Error(4, "x: spectra of length %d, the model wants %d" % (xx.shape[1], self.l))
        if xx.shape[0] < 1:
            raise Error(1, "x: no spectrum")
        return np.ascontiguousarray(xx), single

    def save(self, path):
        """Write the model file atomically."""
        err = C.create_string_buffer(_ERRCAP)
        _check(_save(self._handle(), os.fsencode(path), err), err)

    def posterior(self, x, n=10000, seed=0, threads=1, log_prob=False, info=False):
        """n posterior samples for one spectrum (l) -> (n, d), or for a batch
        (k, l) -> (k, n, d), as ``ppdsbi posterior --seed``. log_prob=True also
        returns log q of each sample; info=True the prior-box acceptance rate."""
        xx, single = self._spectra(x)
        k = xx.shape[0]
        if int(n) < 1:
            raise ValueError("posterior: n must be >= 1")
        out = np.zeros((k, int(n), self.d), dtype=np.float32)
        lq = np.zeros((k, int(n)), dtype=np.float32) if log_prob else None
        acc = np.zeros(k, dtype=np.float64)
        err = C.create_string_buffer(_ERRCAP)
        _check(_posterior(self._handle(), xx, k, int(n), int(seed), int(threads), out.ctypes.data,
                          None if lq is None else lq.ctypes.data, acc.ctypes.data, err), err)
        if single:
            out, lq, acc = out[0], None if lq is None else lq[0], acc[0]
        res = (out,) + ((lq,) if log_prob else ()) + ((acc,) if info else ())
        return res[0] if len(res) == 1 else res

    def log_prob(self, x, theta, threads=1):
        """log q(theta_i | x) for theta (m, d) and one spectrum x (l)."""
        xx, single = self._spectra(x)
        if not single and xx.shape[0] != 1:
            raise ValueError("log_prob: one spectrum at a time")
        th = _f32(theta, "theta", (1, 2))
        if th.ndim == 1:
            th = th[None, :]
        if th.shape[1] != self.d:
            raise Error(4, "theta: %d columns, the model has %d parameters" % (th.shape[1], self.d))
        lp = np.zeros(th.shape[0], dtype=np.float32)
        err = C.create_string_buffer(_ERRCAP)
        _check(_log_prob(self._handle(), xx[0], th.shape[0], th, int(threads), lp, err), err)
        return lp

    def map(self, x, n=10000, refine=200, seed=0, threads=1):
        """MAP parameters and their log q, as ``ppdsbi map`` (the best of n samples, then refine steps)."""
        xx, single = self._spectra(x)
        k = xx.shape[0]
        th = np.zeros((k, self.d), dtype=np.float32)
        lp = np.zeros(k, dtype=np.float32)
        err = C.create_string_buffer(_ERRCAP)
        _check(_map(self._handle(), xx, k, int(n), int(refine), int(seed), int(threads), th, lp, err), err)
        return (th[0], float(lp[0])) if single else (th, lp)


def sbc(theta_true, samples, logq_true=None, logq=None, lo=None, hi=None, names=None, bins=0, seed=0):
    """Simulation-based calibration of given posterior samples (as ``ppdsbi
    sbc --theta --post``): theta_true (M, D), samples (M, N, D), optional log q
    of truth (M) and samples (M, N) for joint HPD coverage, optional TARP box.
    Returns the summary dict (the JSON of ppd_sbc_json)."""
    tt = np.ascontiguousarray(theta_true, dtype=np.float64)
    ss = np.ascontiguousarray(samples, dtype=np.float64)
    if tt.ndim != 2 or ss.ndim != 3 or ss.shape[0] != tt.shape[0] or ss.shape[2] != tt.shape[1]:
        raise ValueError("sbc: want theta_true (M, D) and samples (M, N, D)")
    M, N, D = ss.shape
    if (logq_true is None) != (logq is None):
        raise ValueError("sbc: give both logq_true and logq, or neither")
    lt = None if logq_true is None else np.ascontiguousarray(logq_true, dtype=np.float64)
    lq = None if logq is None else np.ascontiguousarray(logq, dtype=np.float64)
    if lt is not None and (lt.shape != (M,) or lq.shape != (M, N)):
        raise ValueError("sbc: logq_true must be (M,) and logq (M, N)")
    if (lo is None) != (hi is None):
        raise ValueError("sbc: give both lo and hi, or neither")
    lo_a = None if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
    hi_a = None if hi is None else np.ascontiguousarray(hi, dtype=np.float64)
    na, keep = _strings(names, D, "names")
    err = C.create_string_buffer(_ERRCAP)
    js = _vp()
    _check(_sbc(M, N, D, tt, ss, None if lt is None else lt.ctypes.data, None if lq is None else lq.ctypes.data,
                None if lo_a is None else lo_a.ctypes.data, None if hi_a is None else hi_a.ctypes.data, na,
                int(bins), int(seed), C.byref(js), err), err)
    del keep
    try:
        return json.loads(C.string_at(js.value).decode())
    finally:
        _pyfree(js)


# ---- observed spectra (as `ppdsbi observe`) ----

def _take_string(p):
    """A library-allocated C string -> str (freed)."""
    try:
        return C.string_at(p.value).decode()
    finally:
        _pyfree(p)


def read_meta(path):
    """The meta.json text behind a model file, a meta.json or a dataset directory."""
    err = C.create_string_buffer(_ERRCAP)
    p = _vp()
    _check(_read_meta(os.fsencode(path), C.byref(p), err), err)
    return _take_string(p)


def _meta_text(grid, what="grid"):
    """meta.json text from a Model, a Meta / dict, a JSON text, or a path (model file, meta.json, dataset dir)."""
    if isinstance(grid, Model):
        if not grid.meta:
            raise Error(1, "%s: the model stores no meta.json (no grid): train it on `ppdsbi simulate` data" % what)
        return grid.meta
    if isinstance(grid, Meta) and grid.text:
        return grid.text
    if isinstance(grid, dict):
        return json.dumps(grid, indent=2)
    if isinstance(grid, bytes):
        grid = grid.decode()
    if isinstance(grid, str) and grid.lstrip().startswith("{"):
        return grid
    if isinstance(grid, (str, os.PathLike)):
        return read_meta(grid)
    raise TypeError("%s: want a Model, a meta dict / JSON text or a path, got %r" % (what, type(grid).__name__))


def read_spectrum(path, err_col=0):
    """A spectrum file as the library reads it for ``ppdsbi observe``: text or
    CSV (wavelength [A], flux[, error]; '#' comments; whitespace and/or commas)
    or .npy (N x 2|3). err_col: 1-based column of the errors (0: none).
    Returns (wavelength, flux, err or None), float64 arrays."""
    err = C.create_string_buffer(_ERRCAP)
    h, n, he = _vp(), _i(), _i()
    _check(_spec_read(os.fsencode(path), int(err_col), C.byref(h), C.byref(n), C.byref(he), err), err)
    try:
        w = np.zeros(n.value, dtype=np.float64)
        f = np.zeros(n.value, dtype=np.float64)
        e = np.zeros(n.value, dtype=np.float64) if he.value else None
        _spec_get(h, w, f, None if e is None else e.ctypes.data)
    finally:
        _spec_free(h)
    return w, f, e


def _windows(v, name):
    if v is None:
        return []
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 1 and a.size == 2:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != 2 or a.shape[0] > 32:
        raise ValueError("%s: want up to 32 (lo, hi) pairs in km/s" % name)
    return [(float(lo), float(hi)) for lo, hi in a]


class Observation:
    """A spectrum reduced onto a model's grid (``ppdsbi.observe``): x
    (float32, model pixels; feed it to Model.posterior), sigma (float32, same
    units), mask (bool, True = in-painted), v (pixel centres, km/s), report
    (dict: what X.json holds) and report_text (the exact X.json text)."""

    def __init__(self, x, sigma, mask, v, report_text):
        self.x, self.sigma, self.mask, self.v = x, sigma, mask, v
        self.report_text = report_text
        self.report = json.loads(report_text)

    def save(self, path):
        """Write path (X.npy) and X.json beside it, as ``ppdsbi observe --out``
        (atomic; on failure neither file is left)."""
        _check_save(path, self.x, self.report_text)

    def __repr__(self):
        return "<ppdsbi.Observation %d pixels, %d in-painted, S/N %.1f per pixel>" % (
            self.x.size, int(self.mask.sum()), self.report.get("snr_pix", float("nan")))


def _check_save(path, x, report_text):
    errbuf = C.create_string_buffer(_ERRCAP)
    xx = np.ascontiguousarray(x, dtype=np.float32)
    _check(_obs_save(os.fsencode(path), xx, xx.size, report_text.encode(), errbuf), errbuf)


def observe(wavelength, flux=None, err=None, grid=None, rv=0.0, vacuum=False, mask=None, continuum=None,
            line=None, R=0.0, lsf_sigma=0.0, seed=0, max_upsample=0.0, err_col=0, out=None, input=None):
    """Reduce an observed spectrum onto a model's velocity grid, as ``ppdsbi
    observe --in FILE --grid GRID --out X.npy`` (the same library call, so the
    same bits). Either arrays (wavelength [A], flux[, err]) or a file path as
    the first argument (then err_col as --err-col). grid: a Model, a Meta /
    meta dict / JSON text, or a path (model file, meta.json, dataset dir).
    rv: the star's velocity in the file's frame (km/s, subtracted); vacuum:
    wavelengths in vacuum (default air); mask / continuum: (lo, hi) pairs in
    star-frame km/s; line: the (lo, hi) window that must be inside the data;
    R or lsf_sigma: the instrument (recorded, checked by posterior/ppc);
    out: also write X.npy + X.json (atomically; nothing is written on error).
    Returns an Observation."""
    if grid is None:
        raise ValueError("observe: grid= is required (a Model, meta or path)")
    if isinstance(wavelength, (str, bytes, os.PathLike)):
        if flux is not None or err is not None:
            raise ValueError("observe: give a file path or arrays, not both")
        name = os.fsdecode(wavelength)
        w, f, e = read_spectrum(wavelength, err_col)
        if input is None:
            input = name
    else:
        if flux is None:
            raise ValueError("observe: flux is required with a wavelength array")
        w = np.ascontiguousarray(wavelength, dtype=np.float64).ravel()
        f = np.ascontiguousarray(flux, dtype=np.float64).ravel()
        e = None if err is None else np.ascontiguousarray(err, dtype=np.float64).ravel()
        if input is None:
            input = "(arrays)"
        if err is not None and err_col == 0:
            err_col = 3
    meta = _meta_text(grid).encode()
    errbuf = C.create_string_buffer(_ERRCAP)
    n_pix, v_lo, dv = _i(), _d(), _d()
    _check(_obs_grid(meta, C.byref(n_pix), C.byref(v_lo), C.byref(dv), errbuf), errbuf)
    o = _ObsOpts()
    o.vacuum, o.err_col, o.rv, o.R, o.lsf_sigma = 1 if vacuum else 0, int(err_col), float(rv), float(R), float(lsf_sigma)
    o.max_upsample, o.seed = float(max_upsample), int(seed)
    if line is not None:
        (o.line_lo, o.line_hi), = _windows(line, "line")
    ms, cs = _windows(mask, "mask"), _windows(continuum, "continuum")
    o.n_mask, o.n_cont = len(ms), len(cs)
    for q, (lo, hi) in enumerate(ms):
        o.mask[2 * q], o.mask[2 * q + 1] = lo, hi
    for q, (lo, hi) in enumerate(cs):
        o.cont[2 * q], o.cont[2 * q + 1] = lo, hi
    n = n_pix.value
    x = np.zeros(n, dtype=np.float32)
    sg = np.zeros(n, dtype=np.float32)
    mk = np.zeros(n, dtype=np.uint8)
    rep = _vp()
    info = (C.c_int * 7)()
    _check(_observe(meta, w, f, None if e is None else e.ctypes.data, w.size, f.size, -1 if e is None else e.size,
                    str(input).encode(), C.byref(o), n, x, sg, mk, C.byref(rep),
                    None if out is None else os.fsencode(out), info, errbuf), errbuf)
    v = v_lo.value + (np.arange(n) + 0.5) * dv.value
    return Observation(x, sg, mk.astype(bool), v, _take_string(rep))


# ---- the exact posterior by MCMC (as `ppdsbi mcmc`) ----

class MCMCResult:
    """The chain of ``ppdsbi.mcmc``: samples ((n/thin) * walkers, 9) float32
    (the rows ``ppdsbi mcmc --out`` writes), chain (n/thin, walkers, 9) and
    logp (n/thin, walkers) float64, per parameter tau (integrated
    autocorrelation time, steps), n_eff, mean, std, mcse, cov; acceptance,
    tau_max, converged (n >= 50 tau_max), start (best prior draw, its log
    posterior, simulator calls, calls without a solution)."""

    def __repr__(self):
        return "<ppdsbi.MCMCResult %d x %d walkers, acceptance %.3f, tau_max %.1f, %s>" % (
            self.chain.shape[0], self.chain.shape[1], self.acceptance, self.tau_max,
            "converged" if self.converged else "NOT CONVERGED")


def mcmc(x, sigma=None, err=None, meta=None, n=2000, walkers=36, burn=0, thin=1, seed=0, threads=1,
         init_draws=1000, progress=None, warn=True):
    """The exact posterior of one spectrum x (the dataset's bins) under the
    built-in simulator and Gaussian noise, as ``ppdsbi mcmc --x X --sigma S |
    --err E --meta META`` (the same library call: the same bits for the same
    seed, any thread count). sigma: one noise sd for every bin, or err: one per
    bin. meta: the dataset's Meta / meta dict / JSON text, a Model trained on
    it, or a path (meta.json, dataset dir, model file). burn 0 = n // 2.
    A chain that is not converged is returned with converged False (and a
    warning unless warn=False), as the CLI writes it and exits 4."""
    if meta is None:
        raise ValueError("mcmc: meta= is required (the dataset's meta.json, a Model or a path)")
    if (sigma is None) == (err is None):
        raise ValueError("mcmc: give exactly one of sigma (a number) or err (one sd per bin)")
    xx = _f32(x, "x", (1, 2))
    if xx.ndim == 2:
        if xx.shape[0] != 1:
            raise ValueError("mcmc: one spectrum at a time")
        xx = xx[0]
    xx = np.ascontiguousarray(xx)
    if err is not None:
        sg = np.ascontiguousarray(np.asarray(err, dtype=np.float64).ravel())
    else:
        s = float(sigma)
        if not s > 0:
            raise ValueError("mcmc: sigma must be > 0")
        sg = np.full(xx.size, s, dtype=np.float64)
    n, walkers, thin, burn = int(n), int(walkers), int(thin), int(burn)
    if burn == 0:
        burn = n // 2
    o = _MCMCOpts(walkers, thin, int(threads), n, burn, int(init_draws), int(seed))
    text = _meta_text(meta, "meta").encode()
    errbuf = C.create_string_buffer(_ERRCAP)
    h = _vp()
    start = (C.c_double * 4)()
    cb = _callbacks(progress)
    _check(_mcmc(text, xx, xx.size, sg, sg.size, C.byref(o), cb[0], cb[1], C.byref(h), start, errbuf), errbuf)
    try:
        nk, W, D = _l(), _i(), _i()
        _mcmc_dims(h, C.byref(nk), C.byref(W), C.byref(D))
        r = MCMCResult()
        r.chain = np.zeros((nk.value, W.value, D.value))
        r.logp = np.zeros((nk.value, W.value))
        r.acc_walker = np.zeros(W.value)
        r.tau, r.n_eff, r.mean, r.std, r.mcse = (np.zeros(D.value) for _ in range(5))
        r.cov = np.zeros((D.value, D.value))
        scal = np.zeros(7)
        _mcmc_get(h, *[a.ctypes.data for a in (r.chain, r.logp, r.acc_walker, r.tau, r.n_eff, r.mean, r.std,
                                               r.mcse, r.cov, scal)])
    finally:
        _mcmc_free(h)
    r.samples = r.chain.reshape(-1, D.value).astype(np.float32)
    r.acceptance, r.tau_max, r.tau_factor = float(scal[0]), float(scal[1]), float(scal[2])
    r.converged, r.n_evals, r.n_steps, r.n_burn = bool(scal[3]), int(scal[4]), int(scal[5]), int(scal[6])
    r.start = {"draw": int(start[0]), "log_post": float(start[1]), "simulator_calls": int(start[2]),
               "no_solution": int(start[3])}
    r.names = [p["name"] for p in params()]
    if warn and not r.converged:
        import warnings
        warnings.warn("ppdsbi.mcmc: NOT CONVERGED: n / max tau = %.1f < %.0f; run longer (n) before using these "
                      "samples" % (r.n_steps / r.tau_max, r.tau_factor), RuntimeWarning, stacklevel=2)
    return r
