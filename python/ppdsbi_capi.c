/* ppdsbi_capi.c - the C side of the Python package (python/ppdsbi): the
   implementation of ppdsbi.h plus a flat API that ctypes can call without
   mirroring the library's structs (which change between versions): opaque
   model handles, plain arrays, scalar options in one small struct, and an
   error buffer that receives the library's message. `make shared` builds it
   into build/libppdsbi.so. Every function returns a ppd_status (0 = ok).

   The functions do what the CLI commands do, in the same order and with the
   same seeds, so that Python and `ppdsbi` give bitwise-identical results
   (tests/python/test_ppdsbi.py checks it). */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>
#include <math.h>

#define PPD_PY_ERRCAP 256

/* Progress and messages from the library to Python callbacks. */
typedef void (*ppd_py_msg_fn)(const char *msg);
typedef void (*ppd_py_progress_fn)(const char *what, long done, long total, const char *info);
typedef struct ppd_py_cb { ppd_py_msg_fn msg; ppd_py_progress_fn progress; } ppd_py_cb;

static void ppd__py_msg(void *user, const char *msg) {
    const ppd_py_cb *cb = (const ppd_py_cb *)user;
    if (cb->msg) cb->msg(msg);
}
static void ppd__py_progress(void *user, const char *what, long done, long total, const char *info) {
    const ppd_py_cb *cb = (const ppd_py_cb *)user;
    if (cb->progress) cb->progress(what, done, total, info ? info : "");
}
static ppd_logger ppd__py_logger(ppd_py_cb *cb) {
    ppd_logger lg;
    memset(&lg, 0, sizeof lg);
    if (cb->msg || cb->progress) { lg.fn = ppd__py_msg; lg.progress = ppd__py_progress; lg.user = cb; }
    return lg;
}
static ppd_status ppd__py_ret(const ppd_err *e, char *errbuf) {
    if (errbuf) { strncpy(errbuf, e->msg, PPD_PY_ERRCAP - 1); errbuf[PPD_PY_ERRCAP - 1] = '\0'; }
    return e->status;
}
static ppd_status ppd__py_fail(char *errbuf, ppd_status s, const char *msg) {
    ppd_err e;
    ppd_err_set(&e, s, "%s", msg);
    return ppd__py_ret(&e, errbuf);
}

/* ---- the forward model (as `ppdsbi simulate`) ---- */
typedef struct ppd_py_sim_opts {
    int    bins;        /* 0 -> 4000 */
    double vmax;        /* 0 -> 250 km/s */
    int    norm;        /* ppd_norm */
    int    rays, nr, paper_rays;
} ppd_py_sim_opts;

static ppd_status ppd__py_model(const ppd_py_sim_opts *o, ppd_model *m, ppd_err *e) {
    ppd_model_desc md;
    memset(&md, 0, sizeof md);
    md.line.n_bins = o->bins;
    md.line.v_max = o->vmax;
    md.line.n_rays = o->rays;
    md.line.n_r = o->nr;
    md.line.paper_rays = o->paper_rays;
    md.norm = (ppd_norm)o->norm;
    return ppd_model_init(m, &md, e);
}

PPD_API int ppd_py_nparam(void);
PPD_API int ppd_py_nparam(void) { return PPD_NPARAM; }

/* Parameter table row i: name, unit, scale, lo, hi. */
PPD_API ppd_status ppd_py_param(int i, const char **name, const char **unit, const char **scale, double *lo, double *hi);
PPD_API ppd_status ppd_py_param(int i, const char **name, const char **unit, const char **scale, double *lo, double *hi) {
    const ppd_param_info *p = ppd_param(i);
    if (!p) return PPD_ERR_INVALID_ARG;
    *name = p->name; *unit = p->unit; *scale = p->scale; *lo = p->lo; *hi = p->hi;
    return PPD_OK;
}

/* Length of x and the velocity grid (km/s) for the options. */
PPD_API ppd_status ppd_py_grid(const ppd_py_sim_opts *o, int *nx, double *v, int cap, char *errbuf);
PPD_API ppd_status ppd_py_grid(const ppd_py_sim_opts *o, int *nx, double *v, int cap, char *errbuf) {
    ppd_model m;
    ppd_err e;
    int k;
    ppd_err_clear(&e);
    if (ppd__py_model(o, &m, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    *nx = ppd_model_nx(&m);
    if (v) for (k = 0; k < *nx && k < cap; k++) v[k] = ppd_model_vbin(&m, k);
    return PPD_OK;
}

/* Rows [i0, i1) of the dataset of `seed`: theta ((i1-i0) x 9), x ((i1-i0) x bins),
   meta.json text into meta (metacap bytes, may be NULL). */
PPD_API ppd_status ppd_py_simulate(const ppd_py_sim_opts *o, uint64_t seed, long i0, long i1, int threads,
                                   float *theta, float *x, char *meta, size_t metacap, long *n_redraws,
                                   ppd_py_msg_fn msg, ppd_py_progress_fn progress, char *errbuf);
/* The same for shard shard_i of shard_k of an n_total-row dataset (meta says so). */
PPD_API ppd_status ppd_py_simulate_shard(const ppd_py_sim_opts *o, uint64_t seed, long i0, long i1, long shard_i,
                                         long shard_k, long n_total, int threads, float *theta, float *x, char *meta,
                                         size_t metacap, long *n_redraws, ppd_py_msg_fn msg,
                                         ppd_py_progress_fn progress, char *errbuf);
PPD_API ppd_status ppd_py_simulate(const ppd_py_sim_opts *o, uint64_t seed, long i0, long i1, int threads,
                                   float *theta, float *x, char *meta, size_t metacap, long *n_redraws,
                                   ppd_py_msg_fn msg, ppd_py_progress_fn progress, char *errbuf) {
    return ppd_py_simulate_shard(o, seed, i0, i1, 0, 1, i1, threads, theta, x, meta, metacap, n_redraws, msg, progress, errbuf);
}
PPD_API ppd_status ppd_py_simulate_shard(const ppd_py_sim_opts *o, uint64_t seed, long i0, long i1, long shard_i,
                                         long shard_k, long n_total, int threads, float *theta, float *x, char *meta,
                                         size_t metacap, long *n_redraws, ppd_py_msg_fn msg,
                                         ppd_py_progress_fn progress, char *errbuf) {
    ppd_model m;
    ppd_err e;
    ppd_batch_info info;
    ppd_py_cb cb;
    ppd_logger lg;
    cb.msg = msg; cb.progress = progress;
    lg = ppd__py_logger(&cb);
    ppd_err_clear(&e);
    if (ppd__py_model(o, &m, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    if (ppd_simulate_dataset(&m, seed, i0, i1, threads, theta, x, &info, &lg, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    if (n_redraws) *n_redraws = info.n_redraws;
    if (meta) {   /* the same text as `ppdsbi simulate` writes (shard = the rows asked for) */
        char extra[512];
        snprintf(extra, sizeof extra, "  \"shard\": {\"index\": %ld, \"count\": %ld, \"row_begin\": %ld, \"row_end\": %ld, \"n_total\": %ld}",
                 shard_i, shard_k, i0, i1, n_total);
        if (ppd_model_meta_json(&m, seed, i1 - i0, info.n_redraws, &info, extra, meta, metacap, &e) != PPD_OK)
            return ppd__py_ret(&e, errbuf);
    }
    return PPD_OK;
}

/* One spectrum for one theta (9, model coordinates). */
PPD_API ppd_status ppd_py_simulate_one(const ppd_py_sim_opts *o, const double *theta, float *x, char *errbuf);
PPD_API ppd_status ppd_py_simulate_one(const ppd_py_sim_opts *o, const double *theta, float *x, char *errbuf) {
    ppd_model m;
    ppd_sim_work w;
    ppd_err e;
    ppd_status st;
    ppd_err_clear(&e);
    if (ppd__py_model(o, &m, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    if (ppd_sim_work_create(&w, &m, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    st = ppd_simulate(&m, theta, x, &w, NULL, &e);
    ppd_sim_work_destroy(&w);
    return st == PPD_OK ? PPD_OK : ppd__py_ret(&e, errbuf);
}

/* ---- training (as `ppdsbi train`) ---- */
typedef struct ppd_py_train_opts {
    uint64_t seed;
    int threads, no_encoder, epochs_encoder, max_epochs_flow, batch, hidden, transforms, patience, no_truncate;
    int filters[3];
    double test_frac, lr;
    const char *embed;   /* NULL / "": none; else an embedding spec (ppd_emb_parse), as train --embed */
    int flow_kind;       /* ppd_sbi_desc.flow_kind: 0 default, PPD_SBI_FLOW_MAF, PPD_SBI_FLOW_NSF (train --flow) */
    int n_flows;         /* ensemble size, 0 default (train --ensemble) */
    int bins;            /* spline bins, 0 default (train --bins) */
} ppd_py_train_opts;

/* Train on (n x d) theta and (n x l) x. lo/hi (d) prior box or NULL; names/units
   (d strings) or NULL; vgrid (l) or NULL; meta text or NULL. *out gets a heap
   model (ppd_py_model_free). report: n_rows, n_dropped, n_test, n_used,
   enc_epochs, flow_epochs (6 ints) and enc_val_loss, flow_best_val (2 doubles). */
PPD_API ppd_status ppd_py_train(const float *theta, const float *x, int n, int d, int l, const ppd_py_train_opts *o,
                                const double *lo, const double *hi, const char *const *names,
                                const char *const *units, const float *vgrid, const char *meta,
                                ppd_py_msg_fn msg, ppd_py_progress_fn progress, ppd_sbi_model **out,
                                int *rep_i, double *rep_d, char *errbuf);
PPD_API ppd_status ppd_py_train(const float *theta, const float *x, int n, int d, int l, const ppd_py_train_opts *o,
                                const double *lo, const double *hi, const char *const *names,
                                const char *const *units, const float *vgrid, const char *meta,
                                ppd_py_msg_fn msg, ppd_py_progress_fn progress, ppd_sbi_model **out,
                                int *rep_i, double *rep_d, char *errbuf) {
    ppd_sbi_desc sd;
    ppd_sbi_report rep;
    ppd_dataset ds;
    ppd_err e;
    ppd_py_cb cb;
    ppd_sbi_model *m;
    *out = NULL;
    if (n < 1 || d < 1 || l < 1) return ppd__py_fail(errbuf, PPD_ERR_SHAPE, "train: theta and x need n >= 1 rows, d >= 1 and l >= 1 columns");
    m = (ppd_sbi_model *)calloc(1, sizeof *m);
    if (!m) return ppd__py_fail(errbuf, PPD_ERR_OUT_OF_MEMORY, "train: out of memory");
    cb.msg = msg; cb.progress = progress;
    memset(&sd, 0, sizeof sd);
    sd.seed = o->seed;
    sd.n_threads = o->threads;
    sd.no_encoder = o->no_encoder;
    sd.test_frac = (float)o->test_frac;
    sd.enc_train.epochs = o->epochs_encoder;
    sd.flow_train.max_epochs = o->max_epochs_flow;
    sd.flow_train.batch = o->batch;
    sd.flow.n_hidden = o->hidden;
    sd.flow.n_transforms = o->transforms;
    sd.flow_kind = o->flow_kind;
    sd.n_flows = o->n_flows;
    sd.flow.n_bins = o->bins;
    sd.flow_train.lr = (float)o->lr;
    sd.flow_train.patience = o->patience;
    if (o->no_truncate) sd.truncate = -1;
    if (o->filters[0] > 0) memcpy(sd.enc.filters, o->filters, sizeof o->filters);
    if (o->embed && o->embed[0]) {
        if (ppd_emb_parse(o->embed, &sd.embed, &e) != PPD_OK) { free(m); return ppd__py_ret(&e, errbuf); }
        sd.no_encoder = 1;
    }
    sd.lo = lo; sd.hi = hi; sd.names = names; sd.units = units; sd.vgrid = vgrid; sd.meta = meta;
    sd.logger = ppd__py_logger(&cb);
    ds.n = n; ds.d = d; ds.l = l; ds.theta = theta; ds.x = x;
    ppd_err_clear(&e);
    if (ppd_sbi_train(m, &ds, &sd, &rep, &e) != PPD_OK) { free(m); return ppd__py_ret(&e, errbuf); }
    if (rep_i) { rep_i[0] = rep.n_rows; rep_i[1] = rep.n_dropped; rep_i[2] = rep.n_test; rep_i[3] = rep.n_used;
                 rep_i[4] = rep.enc_epochs; rep_i[5] = rep.flow_epochs; }
    if (rep_d) { rep_d[0] = rep.enc_val_loss; rep_d[1] = rep.flow_best_val; }
    *out = m;
    return PPD_OK;
}

/* ---- model files ---- */
PPD_API ppd_status ppd_py_model_load(const char *path, ppd_sbi_model **out, char *errbuf);
PPD_API ppd_status ppd_py_model_load(const char *path, ppd_sbi_model **out, char *errbuf) {
    ppd_err e;
    ppd_sbi_model *m = (ppd_sbi_model *)calloc(1, sizeof *m);
    *out = NULL;
    if (!m) return ppd__py_fail(errbuf, PPD_ERR_OUT_OF_MEMORY, "load: out of memory");
    ppd_err_clear(&e);
    if (ppd_sbi_load(m, path, NULL, &e) != PPD_OK) { free(m); return ppd__py_ret(&e, errbuf); }
    *out = m;
    return PPD_OK;
}
PPD_API ppd_status ppd_py_model_save(const ppd_sbi_model *m, const char *path, char *errbuf);
PPD_API ppd_status ppd_py_model_save(const ppd_sbi_model *m, const char *path, char *errbuf) {
    ppd_err e;
    ppd_err_clear(&e);
    return ppd_sbi_save(m, path, &e) == PPD_OK ? PPD_OK : ppd__py_ret(&e, errbuf);
}
PPD_API void ppd_py_model_free(ppd_sbi_model *m);
PPD_API void ppd_py_model_free(ppd_sbi_model *m) {
    if (!m) return;
    ppd_sbi_destroy(m);
    free(m);
}
/* d, l, context length, has_encoder; parameter j's name, unit, lo, hi; meta text (or NULL). */
PPD_API void ppd_py_model_dims(const ppd_sbi_model *m, int *d, int *l, int *c, int *has_encoder);
PPD_API void ppd_py_model_dims(const ppd_sbi_model *m, int *d, int *l, int *c, int *has_encoder) {
    *d = m->d; *l = m->l; *c = m->c; *has_encoder = m->has_encoder;
}
PPD_API void ppd_py_model_param(const ppd_sbi_model *m, int j, const char **name, const char **unit, double *lo, double *hi);
PPD_API void ppd_py_model_param(const ppd_sbi_model *m, int j, const char **name, const char **unit, double *lo, double *hi) {
    *name = m->names[j]; *unit = m->units[j]; *lo = m->lo[j]; *hi = m->hi[j];
}
PPD_API const char *ppd_py_model_meta(const ppd_sbi_model *m);
PPD_API const char *ppd_py_model_meta(const ppd_sbi_model *m) { return m->meta; }

/* ---- inference (as `ppdsbi posterior` / `ppdsbi map`) ---- */
static ppd_status ppd__py_check_x(const ppd_sbi_model *m, const float *x, int k, char *errbuf) {
    long i;
    for (i = 0; i < (long)k * m->l; i++)
        if (!isfinite(x[i])) {
            char msg[128];
            snprintf(msg, sizeof msg, "x: spectrum %ld, bin %ld is not finite", i / m->l, i % m->l);
            return ppd__py_fail(errbuf, PPD_ERR_NOT_FINITE, msg);
        }
    return PPD_OK;
}

/* n samples for each of k spectra x (k x l) -> out (k x n x d), one RNG
   seeded (seed, 0) across the spectra as the CLI does; logq (k x n) or
   NULL; acceptance (k) or NULL. */
PPD_API ppd_status ppd_py_posterior(ppd_sbi_model *m, const float *x, int k, int n, uint64_t seed, int threads,
                                    float *out, float *logq, double *acceptance, char *errbuf);
PPD_API ppd_status ppd_py_posterior(ppd_sbi_model *m, const float *x, int k, int n, uint64_t seed, int threads,
                                    float *out, float *logq, double *acceptance, char *errbuf) {
    ppd_rng r;
    ppd_err e;
    int i;
    if (ppd__py_check_x(m, x, k, errbuf) != PPD_OK) return PPD_ERR_NOT_FINITE;
    ppd_rng_seed(&r, seed, 0);
    ppd_err_clear(&e);
    for (i = 0; i < k; i++) {
        ppd_flow_sample_info info;
        float *s = out + (size_t)i * n * m->d;
        const float *xi = x + (size_t)i * m->l;
        if (ppd_sbi_posterior_sample(m, xi, n, &r, s, logq ? logq + (size_t)i * n : NULL, &info, threads, &e) != PPD_OK)
            return ppd__py_ret(&e, errbuf);
        if (acceptance) acceptance[i] = info.acceptance;
    }
    return PPD_OK;
}

/* log q(theta_i | x) for n rows of theta (n x d), one spectrum x (l). */
PPD_API ppd_status ppd_py_log_prob(ppd_sbi_model *m, const float *x, int n, const float *theta, int threads,
                                   float *lp, char *errbuf);
PPD_API ppd_status ppd_py_log_prob(ppd_sbi_model *m, const float *x, int n, const float *theta, int threads,
                                   float *lp, char *errbuf) {
    ppd_err e;
    if (ppd__py_check_x(m, x, 1, errbuf) != PPD_OK) return PPD_ERR_NOT_FINITE;
    ppd_err_clear(&e);
    return ppd_sbi_log_prob(m, x, n, theta, lp, threads, &e) == PPD_OK ? PPD_OK : ppd__py_ret(&e, errbuf);
}

/* MAP for each of k spectra -> theta (k x d), lp (k); RNG (seed, 1) as `ppdsbi map`. */
PPD_API ppd_status ppd_py_map(ppd_sbi_model *m, const float *x, int k, int n_samples, int refine, uint64_t seed,
                              int threads, float *theta, float *lp, char *errbuf);
PPD_API ppd_status ppd_py_map(ppd_sbi_model *m, const float *x, int k, int n_samples, int refine, uint64_t seed,
                              int threads, float *theta, float *lp, char *errbuf) {
    ppd_rng r;
    ppd_err e;
    int i;
    if (ppd__py_check_x(m, x, k, errbuf) != PPD_OK) return PPD_ERR_NOT_FINITE;
    ppd_rng_seed(&r, seed, 1);
    ppd_err_clear(&e);
    for (i = 0; i < k; i++)
        if (ppd_sbi_map(m, x + (size_t)i * m->l, n_samples, refine, &r, theta + (size_t)i * m->d, lp ? lp + i : NULL, threads, &e) != PPD_OK)
            return ppd__py_ret(&e, errbuf);
    return PPD_OK;
}

/* ---- calibration summaries of given samples (as `ppdsbi sbc --theta --post`) ---- */
/* theta_true (M x D), samples (M x N x D), logq_true (M) and logq (M x N) or
   both NULL, box lo/hi (D) or NULL, names (D) or NULL. *json gets a malloc'd
   string (ppd_py_free). */
PPD_API ppd_status ppd_py_sbc(int M, int N, int D, const double *theta_true, const double *samples,
                              const double *logq_true, const double *logq, const double *lo, const double *hi,
                              const char *const *names, int bins, uint64_t seed, char **json, char *errbuf);
PPD_API ppd_status ppd_py_sbc(int M, int N, int D, const double *theta_true, const double *samples,
                              const double *logq_true, const double *logq, const double *lo, const double *hi,
                              const char *const *names, int bins, uint64_t seed, char **json, char *errbuf) {
    ppd_sbc s;
    ppd_sbc_desc sd;
    ppd_err e;
    size_t len;
    int i;
    *json = NULL;
    memset(&sd, 0, sizeof sd);
    sd.n_bins = bins; sd.seed = seed; sd.box_lo = lo; sd.box_hi = hi;
    ppd_err_clear(&e);
    if (ppd_sbc_create(&s, &sd, D, N, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    for (i = 0; i < M; i++)
        if (ppd_sbc_add(&s, theta_true + (size_t)i * D, samples + (size_t)i * N * D, logq_true ? logq_true + i : NULL,
                        logq ? logq + (size_t)i * N : NULL, &e) != PPD_OK) { ppd_sbc_destroy(&s); return ppd__py_ret(&e, errbuf); }
    if (ppd_sbc_finish(&s, &e) != PPD_OK || ppd_sbc_json(&s, names, json, &len, &e) != PPD_OK) {
        ppd_sbc_destroy(&s);
        return ppd__py_ret(&e, errbuf);
    }
    ppd_sbc_destroy(&s);
    return PPD_OK;
}

/* ---- observed spectra (as `ppdsbi observe`) ---- */
/* The meta.json text behind a model file, a meta.json or a dataset
   directory (ppd_sbi_read_meta); *meta for ppd_py_free. */
PPD_API ppd_status ppd_py_read_meta(const char *path, char **meta, char *errbuf);
PPD_API ppd_status ppd_py_read_meta(const char *path, char **meta, char *errbuf) {
    ppd_err e;
    ppd_err_clear(&e);
    return ppd_sbi_read_meta(path, meta, &e) == PPD_OK ? PPD_OK : ppd__py_ret(&e, errbuf);
}

/* The observation pixels a meta describes: count, first edge, width (km/s). */
PPD_API ppd_status ppd_py_obs_grid(const char *meta, int *n_pix, double *v_lo, double *dv, char *errbuf);
PPD_API ppd_status ppd_py_obs_grid(const char *meta, int *n_pix, double *v_lo, double *dv, char *errbuf) {
    ppd_obs_model om;
    ppd_obs_desc od;
    ppd_model_desc md;
    ppd_err e;
    float *sp = NULL;
    ppd_status st;
    ppd_err_clear(&e);
    if (!meta) return ppd__py_fail(errbuf, PPD_ERR_INVALID_ARG, "grid: no meta.json text");
    if ((st = ppd_obs_desc_from_meta(meta, &md, &od, &sp, &e)) == PPD_OK) st = ppd_obs_create(&om, &md, &od, &e);
    ppd_free(NULL, sp);   /* ppd_obs_create copied it */
    if (st != PPD_OK) return ppd__py_ret(&e, errbuf);
    *n_pix = om.n_pix; *v_lo = om.v_lo; *dv = om.dv;
    ppd_obs_destroy(&om);
    return PPD_OK;
}

/* A spectrum file (text/CSV or .npy): *out a handle for ppd_py_spectrum_get / _free. */
PPD_API ppd_status ppd_py_spectrum_read(const char *path, int err_col, ppd_obs_spectrum **out, int *n, int *has_err, char *errbuf);
PPD_API ppd_status ppd_py_spectrum_read(const char *path, int err_col, ppd_obs_spectrum **out, int *n, int *has_err, char *errbuf) {
    ppd_err e;
    ppd_obs_spectrum *sp = (ppd_obs_spectrum *)calloc(1, sizeof *sp);
    *out = NULL;
    if (!sp) return ppd__py_fail(errbuf, PPD_ERR_OUT_OF_MEMORY, "read: out of memory");
    ppd_err_clear(&e);
    if (ppd_obs_read_file(path, err_col, sp, &e) != PPD_OK) { free(sp); return ppd__py_ret(&e, errbuf); }
    *out = sp; *n = sp->n; *has_err = sp->has_err;
    return PPD_OK;
}
PPD_API void ppd_py_spectrum_get(const ppd_obs_spectrum *sp, double *wave, double *flux, double *err);
PPD_API void ppd_py_spectrum_get(const ppd_obs_spectrum *sp, double *wave, double *flux, double *err) {
    size_t n = sizeof(double) * (size_t)sp->n;
    memcpy(wave, sp->wave, n);
    memcpy(flux, sp->flux, n);
    if (err && sp->has_err) memcpy(err, sp->err, n);
}
PPD_API void ppd_py_spectrum_free(ppd_obs_spectrum *sp);
PPD_API void ppd_py_spectrum_free(ppd_obs_spectrum *sp) {
    if (!sp) return;
    ppd_obs_spectrum_free(sp);
    free(sp);
}

typedef struct ppd_py_obs_opts {
    int    vacuum, err_col;
    double rv, R, lsf_sigma, max_upsample, line_lo, line_hi;
    uint64_t seed;
    int    n_mask, n_cont;
    double mask[2 * PPD_OBS_MAX_MASK], cont[2 * PPD_OBS_MAX_MASK];   /* lo0, hi0, lo1, hi1, ... */
} ppd_py_obs_opts;

/* Reduce (wave, flux[, err]) of n_wave / n_flux / n_err rows (n_err < 0: no
   errors) onto the grid of meta (ppd_obs_observe): x, sigma, mask (n_pix
   each, from ppd_py_obs_grid); *report the X.json text (ppd_py_free). With
   out != NULL also writes out (X.npy) and the report beside it (ppd_obs_save;
   nothing is left on failure). info_i: n_in, n_nan, n_user_masked,
   n_cont_pix, n_out_masked, n_out_uncovered, used_errors (7). The arrays
   are borrowed, not copied, and not written (non-const only because
   ppd_obs_spectrum holds plain pointers). */
PPD_API ppd_status ppd_py_observe(const char *meta, double *wave, double *flux, double *err, int n_wave,
                                  int n_flux, int n_err, const char *input, const ppd_py_obs_opts *o, int n_pix, float *x,
                                  float *sigma, unsigned char *mask, char **report, const char *out, int *info_i,
                                  char *errbuf);
PPD_API ppd_status ppd_py_observe(const char *meta, double *wave, double *flux, double *err, int n_wave,
                                  int n_flux, int n_err, const char *input, const ppd_py_obs_opts *o, int n_pix, float *x,
                                  float *sigma, unsigned char *mask, char **report, const char *out, int *info_i,
                                  char *errbuf) {
    ppd_obs_model om;
    ppd_obs_desc od;
    ppd_model_desc md;
    ppd_obs_observe_desc obd;
    ppd_obs_reduce_info inf;
    ppd_obs_spectrum sp;
    ppd_err e;
    float *sp_pix = NULL;
    char *js = NULL;
    size_t jl = 0;
    ppd_status st;
    int q;
    *report = NULL;
    ppd_err_clear(&e);
    if (!meta) return ppd__py_fail(errbuf, PPD_ERR_INVALID_ARG, "observe: no meta.json text (grid)");
    if (n_wave != n_flux || (n_err >= 0 && n_err != n_wave)) {
        if (n_err < 0) ppd_err_set(&e, PPD_ERR_SHAPE, "observe: wavelength (%d) and flux (%d) arrays differ in length", n_wave, n_flux);
        else ppd_err_set(&e, PPD_ERR_SHAPE, "observe: wavelength (%d), flux (%d) and error (%d) arrays differ in length", n_wave, n_flux, n_err);
        return ppd__py_ret(&e, errbuf);
    }
    if (o->n_mask < 0 || o->n_mask > PPD_OBS_MAX_MASK || o->n_cont < 0 || o->n_cont > PPD_OBS_MAX_MASK)
        return ppd__py_fail(errbuf, PPD_ERR_INVALID_ARG, "observe: at most 32 masks and 32 continuum windows");
    memset(&obd, 0, sizeof obd);
    obd.reduce.vacuum = o->vacuum; obd.reduce.rv = o->rv; obd.reduce.seed = o->seed; obd.reduce.max_upsample = o->max_upsample;
    obd.reduce.line_lo = o->line_lo; obd.reduce.line_hi = o->line_hi;
    obd.reduce.n_mask = o->n_mask; obd.reduce.n_cont = o->n_cont;
    for (q = 0; q < o->n_mask; q++) { obd.reduce.mask_lo[q] = o->mask[2 * q]; obd.reduce.mask_hi[q] = o->mask[2 * q + 1]; }
    for (q = 0; q < o->n_cont; q++) { obd.reduce.cont_lo[q] = o->cont[2 * q]; obd.reduce.cont_hi[q] = o->cont[2 * q + 1]; }
    obd.R = o->R; obd.lsf_sigma = o->lsf_sigma; obd.err_col = o->err_col; obd.input = input;
    if ((st = ppd_obs_desc_from_meta(meta, &md, &od, &sp_pix, &e)) == PPD_OK) st = ppd_obs_create(&om, &md, &od, &e);
    ppd_free(NULL, sp_pix);
    if (st != PPD_OK) return ppd__py_ret(&e, errbuf);
    if (om.n_pix != n_pix) { ppd_obs_destroy(&om); return ppd__py_fail(errbuf, PPD_ERR_SHAPE, "observe: output arrays do not match the grid"); }
    /* the caller's arrays, borrowed (ppd_obs_observe reads them only) */
    memset(&sp, 0, sizeof sp);
    sp.n = n_wave; sp.n_cols = n_err >= 0 ? 3 : 2; sp.has_err = n_err >= 0;
    sp.wave = wave; sp.flux = flux; sp.err = sp.has_err ? err : NULL;
    st = ppd_obs_observe(&sp, &om, &obd, x, sigma, mask, &inf, &js, &jl, &e);
    if (st == PPD_OK && out) st = ppd_obs_save(out, x, n_pix, js, jl, &e);
    ppd_obs_destroy(&om);
    if (st != PPD_OK) { ppd_free(NULL, js); return ppd__py_ret(&e, errbuf); }
    if (info_i) {
        info_i[0] = inf.n_in; info_i[1] = inf.n_nan; info_i[2] = inf.n_user_masked; info_i[3] = inf.n_cont_pix;
        info_i[4] = inf.n_out_masked; info_i[5] = inf.n_out_uncovered; info_i[6] = inf.used_errors;
    }
    *report = js;
    return PPD_OK;
}

/* Write X.npy (x, n_pix) and the report beside it (ppd_obs_save). */
PPD_API ppd_status ppd_py_obs_save(const char *path, const float *x, int n_pix, const char *report, char *errbuf);
PPD_API ppd_status ppd_py_obs_save(const char *path, const float *x, int n_pix, const char *report, char *errbuf) {
    ppd_err e;
    ppd_err_clear(&e);
    if (!report) return ppd__py_fail(errbuf, PPD_ERR_INVALID_ARG, "save: no report");
    return ppd_obs_save(path, x, n_pix, report, strlen(report), &e) == PPD_OK ? PPD_OK : ppd__py_ret(&e, errbuf);
}

/* ---- the exact posterior by MCMC (as `ppdsbi mcmc`) ---- */
typedef struct ppd_py_mcmc_opts {
    int walkers, thin, threads;
    long n, burn, init_draws;
    uint64_t seed;
} ppd_py_mcmc_opts;

/* x (L) and sigma (L) for the dataset of meta (ppd_spec_model_from_meta),
   ppd_spec_mcmc with the CLI's defaults for zero fields. *out a chain
   handle (ppd_py_mcmc_get / ppd_py_mcmc_free); start: best draw, its log
   posterior, simulator calls, calls without a solution (4). */
PPD_API ppd_status ppd_py_mcmc(const char *meta, const float *x, int n_x, const double *sigma, int n_sigma,
                               const ppd_py_mcmc_opts *o, ppd_py_msg_fn msg, ppd_py_progress_fn progress, ppd_mcmc **out,
                               double *start, char *errbuf);
PPD_API ppd_status ppd_py_mcmc(const char *meta, const float *x, int n_x, const double *sigma, int n_sigma,
                               const ppd_py_mcmc_opts *o, ppd_py_msg_fn msg, ppd_py_progress_fn progress, ppd_mcmc **out,
                               double *start, char *errbuf) {
    ppd_model m;
    double lo[PPD_NPARAM], hi[PPD_NPARAM];
    ppd_spec_mcmc_desc sd;
    ppd_spec_mcmc_info si;
    ppd_py_cb cb;
    ppd_err e;
    ppd_mcmc *ch;
    *out = NULL;
    ppd_err_clear(&e);
    if (!meta) return ppd__py_fail(errbuf, PPD_ERR_INVALID_ARG, "mcmc: no meta.json text");
    if (ppd_spec_model_from_meta(meta, &m, lo, hi, &e) != PPD_OK) return ppd__py_ret(&e, errbuf);
    if (n_x != ppd_model_nx(&m) || n_sigma != n_x) {
        ppd_err_set(&e, PPD_ERR_SHAPE, "mcmc: x has %d bins and sigma %d, the dataset's spectra %d", n_x, n_sigma, ppd_model_nx(&m));
        return ppd__py_ret(&e, errbuf);
    }
    ch = (ppd_mcmc *)calloc(1, sizeof *ch);
    if (!ch) return ppd__py_fail(errbuf, PPD_ERR_OUT_OF_MEMORY, "mcmc: out of memory");
    cb.msg = msg; cb.progress = progress;
    memset(&sd, 0, sizeof sd);
    sd.n_walkers = o->walkers; sd.n_steps = o->n; sd.n_burn = o->burn; sd.thin = o->thin;
    sd.init_draws = o->init_draws; sd.n_threads = o->threads; sd.seed = o->seed;
    sd.logger = ppd__py_logger(&cb);
    if (ppd_spec_mcmc(ch, &m, x, sigma, lo, hi, &sd, &si, &e) != PPD_OK) { free(ch); return ppd__py_ret(&e, errbuf); }
    if (start) { start[0] = (double)si.start_draw; start[1] = si.start_logp; start[2] = (double)si.n_calls; start[3] = (double)si.n_fail; }
    *out = ch;
    return PPD_OK;
}
/* Sizes: n_kept rows per walker, walkers, d. */
PPD_API void ppd_py_mcmc_dims(const ppd_mcmc *ch, long *n_kept, int *walkers, int *d);
PPD_API void ppd_py_mcmc_dims(const ppd_mcmc *ch, long *n_kept, int *walkers, int *d) {
    *n_kept = ch->n_kept; *walkers = ch->n_walkers; *d = ch->d;
}
/* Copy out: chain (n_kept, W, d), logp (n_kept, W), acc_walker (W), and per
   parameter tau, n_eff, mean, std, mcse (d each), cov (d, d); scal:
   acceptance, tau_max, tau_factor, converged, n_evals, n_steps, n_burn (7).
   Any pointer may be NULL. */
PPD_API void ppd_py_mcmc_get(const ppd_mcmc *ch, double *chain, double *logp, double *acc_walker, double *tau, double *n_eff,
                             double *mean, double *std, double *mcse, double *cov, double *scal);
PPD_API void ppd_py_mcmc_get(const ppd_mcmc *ch, double *chain, double *logp, double *acc_walker, double *tau, double *n_eff,
                             double *mean, double *std, double *mcse, double *cov, double *scal) {
    size_t R = (size_t)ch->n_kept * ch->n_walkers, D = (size_t)ch->d;
    if (chain) memcpy(chain, ch->chain, sizeof(double) * R * D);
    if (logp) memcpy(logp, ch->logp, sizeof(double) * R);
    if (acc_walker) memcpy(acc_walker, ch->acc_walker, sizeof(double) * (size_t)ch->n_walkers);
    if (tau) memcpy(tau, ch->tau, sizeof(double) * D);
    if (n_eff) memcpy(n_eff, ch->n_eff, sizeof(double) * D);
    if (mean) memcpy(mean, ch->mean, sizeof(double) * D);
    if (std) memcpy(std, ch->std, sizeof(double) * D);
    if (mcse) memcpy(mcse, ch->mcse, sizeof(double) * D);
    if (cov) memcpy(cov, ch->cov, sizeof(double) * D * D);
    if (scal) {
        scal[0] = ch->acceptance; scal[1] = ch->tau_max; scal[2] = ch->tau_factor; scal[3] = ch->converged;
        scal[4] = (double)ch->n_evals; scal[5] = (double)ch->n_steps; scal[6] = (double)ch->n_burn;
    }
}
PPD_API void ppd_py_mcmc_free(ppd_mcmc *ch);
PPD_API void ppd_py_mcmc_free(ppd_mcmc *ch) {
    if (!ch) return;
    ppd_mcmc_free(ch);
    free(ch);
}

/* Free memory the library allocated for Python (JSON strings). */
PPD_API void ppd_py_free(void *p);
PPD_API void ppd_py_free(void *p) { ppd_free(NULL, p); }
