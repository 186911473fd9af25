/* =========================================================================
   >>seq (implementation)
   ========================================================================= */

static ppd_status ppd__seq_default_lp(void *user, const double *theta, int d, double *lp) {
    (void)user;
    if (d != PPD_NPARAM) return PPD_ERR_SHAPE;
    return ppd_prior_log_prob(theta, lp, NULL);
}

static int ppd__seq_cmp_float(const void *a, const void *b) {
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

/* lower Cholesky factor of the symmetric (d x d) a in place; 0 if not
   positive definite */
static int ppd__seq_chol(double *a, int d) {
    int i, j, k;
    for (j = 0; j < d; j++) {
        double s = a[j * d + j];
        for (k = 0; k < j; k++) s -= a[j * d + k] * a[j * d + k];
        if (!(s > 0.0)) return 0;
        a[j * d + j] = sqrt(s);
        for (i = j + 1; i < d; i++) {
            double t = a[i * d + j];
            for (k = 0; k < j; k++) t -= a[i * d + k] * a[j * d + k];
            a[i * d + j] = t / a[j * d + j];
        }
        for (k = j + 1; k < d; k++) a[j * d + k] = 0.0;
    }
    return 1;
}

/* u = L^{-1} (theta - mu) */
static void ppd__seq_whiten(const ppd_seq_region *g, const float *th, double *u) {
    int i, k, d = g->d;
    for (i = 0; i < d; i++) {
        double t = (double)th[i] - g->mu[i];
        for (k = 0; k < i; k++) t -= g->L[i * d + k] * u[k];
        u[i] = t / g->L[i * d + i];
    }
}

PPD_API void ppd_seq_region_destroy(ppd_seq_region *g) {
    if (!g) return;
    ppd_free(&g->allocator, g->ctx);
    ppd_free(&g->allocator, g->mu);
    memset(g, 0, sizeof *g);
}

PPD_API ppd_status ppd_seq_region_init(ppd_seq_region *g, const ppd_sbi_model *m, const float *x_obs, double eps,
                                       int n_samples, double margin, ppd_prior_log_prob_fn prior_lp, void *lp_user,
                                       ppd_rng *rng, int n_threads, ppd_err *err) {
    float *smp = NULL, *lp = NULL, *srt = NULL;
    double *u;
    int d, n, i, j, k, n_in = 0, cut;
    ppd_status s = PPD_OK;
    if (!g) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: g is NULL");
    memset(g, 0, sizeof *g);
    if (!m || !m->flow.params || !x_obs || !rng)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: model (trained), x_obs and rng must be set");
    if (eps < 0.0 || !(eps < 0.5)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: eps = %g not in [0, 0.5)", eps);
    if (margin < 0.0 || !isfinite(margin)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: margin = %g < 0", margin);
    d = m->d;
    if (d > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: d = %d > 64", d);
    n = n_samples > 0 ? n_samples : 20000;
    if (n < 10 * d + 10) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_init: %d samples, need >= %d for d = %d", n, 10 * d + 10, d);
    g->m = m; g->d = d; g->allocator = m->allocator; g->lp_max = (double)NAN;
    g->ctx = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)m->c);
    g->mu = (double *)ppd_calloc(&g->allocator, (size_t)d * (d + 3), sizeof(double));
    smp = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * d);
    lp = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * 2);
    if (!g->ctx || !g->mu || !smp || !lp) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_region_init: %d samples", n); goto done; }
    g->L = g->mu + d; g->half = g->L + (size_t)d * d;
    u = g->half + d;
    srt = lp + n;
    if ((s = ppd_sbi_posterior_sample(m, x_obs, n, rng, smp, lp, NULL, n_threads, err)) != PPD_OK) goto done;
    if ((s = ppd_sbi_context(m, 1, x_obs, g->ctx, n_threads, err)) != PPD_OK) goto done;
    /* the eps-quantile of log q: ties and -inf (outside a truncating model's
       box) sort first, so the threshold is the value of sorted row cut */
    memcpy(srt, lp, sizeof(float) * (size_t)n);
    qsort(srt, (size_t)n, sizeof(float), ppd__seq_cmp_float);
    cut = (int)floor(eps * n);
    g->thr = (double)srt[cut];
    if (!isfinite(g->thr)) { s = ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_region_init: log q threshold %g is not finite", g->thr); goto done; }
    /* mean and covariance of the samples inside the HPR */
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        for (j = 0; j < d; j++) g->mu[j] += (double)smp[(size_t)i * d + j];
        n_in++;
    }
    for (j = 0; j < d; j++) g->mu[j] /= n_in;
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        for (j = 0; j < d; j++)
            for (k = 0; k <= j; k++)
                g->L[j * d + k] += ((double)smp[(size_t)i * d + j] - g->mu[j]) * ((double)smp[(size_t)i * d + k] - g->mu[k]);
    }
    for (j = 0; j < d; j++) for (k = 0; k <= j; k++) { g->L[j * d + k] /= n_in - 1; g->L[k * d + j] = g->L[j * d + k]; }
    if (!ppd__seq_chol(g->L, d)) { s = ppd_err_set(err, PPD_ERR_NO_CONVERGE, "seq_region_init: the posterior samples' covariance is singular"); goto done; }
    for (i = 0; i < n; i++) {
        if (!((double)lp[i] >= g->thr)) continue;
        ppd__seq_whiten(g, smp + (size_t)i * d, u);
        for (j = 0; j < d; j++) if (fabs(u[j]) > g->half[j]) g->half[j] = fabs(u[j]);
    }
    g->box_log_vol = 0.0;
    for (j = 0; j < d; j++) { g->half[j] *= 1.0 + margin; g->box_log_vol += log(2.0 * g->half[j]) + log(g->L[j * d + j]); }
    if (prior_lp) {
        double th[64], l, best = -INFINITY;
        for (i = 0; i < n; i++) {
            if (!((double)lp[i] >= g->thr)) continue;
            for (j = 0; j < d; j++) th[j] = (double)smp[(size_t)i * d + j];
            if (prior_lp(lp_user, th, d, &l) == PPD_OK && l > best) best = l;
        }
        if (!isfinite(best)) { s = ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "seq_region_init: the prior density is zero at every posterior sample"); goto done; }
        g->lp_max = best;
    }
done:
    ppd_free(&g->allocator, smp);
    ppd_free(&g->allocator, lp);
    if (s != PPD_OK) ppd_seq_region_destroy(g);
    return s;
}

PPD_API ppd_status ppd_seq_region_contains(const ppd_seq_region *g, int n, const float *theta, int *in, float *lq,
                                           int n_threads, ppd_err *err) {
    const ppd_sbi_model *m;
    float *buf, *lv;
    int *idx, i, j, k = 0, d;
    double u[64];
    ppd_status s = PPD_OK;
    if (!g || !g->m || !g->ctx) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: region not initialised");
    if (n < 0 || (n > 0 && (!theta || !in))) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: n = %d, theta/in must be set", n);
    if (n == 0) return PPD_OK;
    m = g->m; d = g->d;
    if (d > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_region_contains: d = %d > 64", d);
    buf = (float *)ppd_malloc(&g->allocator, sizeof(float) * (size_t)n * (d + 1));
    idx = (int *)ppd_malloc(&g->allocator, sizeof(int) * (size_t)n);
    if (!buf || !idx) { ppd_free(&g->allocator, buf); ppd_free(&g->allocator, idx); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_region_contains: %d rows", n); }
    lv = buf + (size_t)n * d;
    /* rows inside the support and the whitened box go to the flow */
    for (i = 0; i < n; i++) {
        const float *t = theta + (size_t)i * d;
        int ok = 1;
        in[i] = 0;
        if (lq) lq[i] = -INFINITY;
        for (j = 0; j < d && ok; j++) ok = isfinite(t[j]) && (double)t[j] >= m->lo[j] && (double)t[j] <= m->hi[j];
        if (ok) { ppd__seq_whiten(g, t, u); for (j = 0; j < d && ok; j++) ok = fabs(u[j]) <= g->half[j]; }
        if (!ok) continue;
        memcpy(buf + (size_t)k * d, t, sizeof(float) * (size_t)d);
        idx[k++] = i;
    }
    /* the model's q: the mixture of an ensemble's flows, as sampled */
    if (k > 0) s = ppd__sbi_mix_lp(m, k, buf, g->ctx, lv, n_threads, err);
    for (i = 0; s == PPD_OK && i < k; i++) {
        in[idx[i]] = (double)lv[i] >= g->thr;
        if (lq) lq[idx[i]] = lv[i];
    }
    ppd_free(&g->allocator, buf);
    ppd_free(&g->allocator, idx);
    return s;
}

/* ---- the truncated prior as a ppd_prior_fn for the batch driver ---- */
#define PPD__SEQ_BATCH 128
typedef struct ppd__seq_tp {
    const ppd_seq_region *g;
    int mode;                          /* PPD_SEQ_PRIOR / PPD_SEQ_BOX */
    ppd_prior_fn prior; void *prior_user;
    ppd_prior_log_prob_fn lpf; void *lp_user;
    long max_cand;
    long n_cand, n_acc, n_exceed;      /* summed over rows (atomic) */
} ppd__seq_tp;

/* one candidate into th (d doubles, float-rounded: the stored theta is
   what was tested); 0 if the prior draw failed */
static int ppd__seq_candidate(const ppd__seq_tp *tp, ppd_rng *rng, double *th, int d) {
    const ppd_seq_region *g = tp->g;
    int j, k;
    if (tp->mode == PPD_SEQ_PRIOR) {
        if (tp->prior(tp->prior_user, rng, th, d) != PPD_OK) return 0;
    } else {
        double u[64];
        for (j = 0; j < d; j++) u[j] = (2.0 * ppd_rng_uniform(rng) - 1.0) * g->half[j];
        for (j = 0; j < d; j++) {
            double t = g->mu[j];
            for (k = 0; k <= j; k++) t += g->L[j * d + k] * u[k];
            th[j] = t;
        }
    }
    for (j = 0; j < d; j++) th[j] = (double)(float)th[j];
    return 1;
}

static ppd_status ppd__seq_trunc_prior(void *user, ppd_rng *rng, double *theta, int d) {
    ppd__seq_tp *tp = (ppd__seq_tp *)user;
    float cand[PPD__SEQ_BATCH * 64];
    int in[PPD__SEQ_BATCH], ok[PPD__SEQ_BATCH], b, j;
    double th[64];
    long used = 0, exceed = 0;
    ppd_status s = PPD_ERR_MAX_STEPS;
    if (d != tp->g->d || d > 64) return PPD_ERR_SHAPE;
    while (used < tp->max_cand && s == PPD_ERR_MAX_STEPS) {
        for (b = 0; b < PPD__SEQ_BATCH; b++) {
            ok[b] = ppd__seq_candidate(tp, rng, th, d);
            for (j = 0; j < d; j++) cand[b * d + j] = ok[b] ? (float)th[j] : NAN;
        }
        if (ppd_seq_region_contains(tp->g, PPD__SEQ_BATCH, cand, in, NULL, 1, NULL) != PPD_OK) { s = PPD_ERR_NO_CONVERGE; break; }
        for (b = 0; b < PPD__SEQ_BATCH; b++) {
            used++;
            if (!ok[b] || !in[b]) continue;
            for (j = 0; j < d; j++) theta[j] = (double)cand[b * d + j];
            if (tp->mode == PPD_SEQ_BOX) {   /* flat proposal: keep with p(theta) / p_max */
                double l, a;
                if (tp->lpf(tp->lp_user, theta, d, &l) != PPD_OK || !(l > -(double)INFINITY)) continue;
                a = l - tp->g->lp_max;
                if (a > 0.0) exceed++;
                else if (!(ppd_rng_uniform(rng) < exp(a))) continue;
            }
            s = PPD_OK;
            break;
        }
    }
    PPD__OMP(omp atomic)
    tp->n_cand += used;
    PPD__OMP(omp atomic)
    tp->n_exceed += exceed;
    if (s == PPD_OK) {
        PPD__OMP(omp atomic)
        tp->n_acc += 1;
    }
    return s;
}

/* acceptance of n pilot candidates of one mode */
static ppd_status ppd__seq_pilot(ppd__seq_tp *tp, int n, uint64_t seed, double *acc, ppd_err *err) {
    float *cand;
    int *in, i, j, d = tp->g->d, *ok;
    double th[64], sum = 0.0;
    ppd_rng r;
    ppd_status s;
    cand = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)n * d);
    in = (int *)ppd_malloc(NULL, sizeof(int) * (size_t)n * 2);
    if (!cand || !in) { ppd_free(NULL, cand); ppd_free(NULL, in); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq: pilot"); }
    ok = in + n;
    ppd_rng_seed(&r, seed, 0x50494c4fu + (uint64_t)tp->mode);
    for (i = 0; i < n; i++) {
        ok[i] = ppd__seq_candidate(tp, &r, th, d);
        for (j = 0; j < d; j++) cand[(size_t)i * d + j] = ok[i] ? (float)th[j] : NAN;
    }
    s = ppd_seq_region_contains(tp->g, n, cand, in, NULL, 1, err);
    for (i = 0; s == PPD_OK && i < n; i++) {
        double l;
        if (!ok[i] || !in[i]) continue;
        if (tp->mode == PPD_SEQ_PRIOR) { sum += 1.0; continue; }
        for (j = 0; j < d; j++) th[j] = (double)cand[(size_t)i * d + j];
        if (tp->lpf(tp->lp_user, th, d, &l) == PPD_OK && l > -(double)INFINITY) sum += l >= tp->g->lp_max ? 1.0 : exp(l - tp->g->lp_max);
    }
    *acc = sum / n;
    ppd_free(NULL, cand);
    ppd_free(NULL, in);
    return s;
}

static ppd_status ppd__seq_check(const float *x_obs, const ppd_seq_desc *q, ppd_err *err) {
    long n1;
    int j, R = q->n_rounds ? q->n_rounds : 3;
    if (!q->sim) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: desc.sim (the simulator) is NULL");
    if (q->d < 1 || q->l < 1 || q->d > 64) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: d = %d (1..64), l = %d (>= 1)", q->d, q->l);
    if (!q->prior && q->d != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_SHAPE, "seq_train: the default prior needs d = 9, got %d", q->d);
    if (R < 1 || R > PPD_SEQ_MAX_ROUNDS) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: n_rounds = %d, need 1..%d", q->n_rounds, PPD_SEQ_MAX_ROUNDS);
    n1 = q->n_first ? q->n_first : q->n_per_round;
    if (q->n_per_round < 100 || n1 < 100)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: budget too small: %ld first-round and %ld per-round simulations, need >= 100 each", n1, q->n_per_round);
    /* in double: the product of a huge budget and R overflows a long */
    if ((double)n1 + (double)(R - 1) * (double)q->n_per_round > 2147483647.0 / (q->l > q->d ? q->l : q->d))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: %.0f simulations of length %d do not fit",
                           (double)n1 + (double)(R - 1) * (double)q->n_per_round, q->l);
    /* every round trains a new model from scratch on more rows: one
       checkpoint file cannot describe them */
    if (q->sbi.checkpoint || q->sbi.resume)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: sbi.checkpoint / resume are not supported across rounds");
    if ((q->init_theta == NULL) != (q->init_x == NULL)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: init_theta and init_x go together");
    if (q->eps < 0.0 || !(q->eps < 0.5)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: eps = %g not in [0, 0.5)", q->eps);
    if (q->margin < 0.0 || !isfinite(q->margin)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: margin = %g < 0", q->margin);
    if ((int)q->sampler < 0 || (int)q->sampler > 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: sampler = %d", (int)q->sampler);
    if (q->sampler == PPD_SEQ_BOX && !q->prior_log_prob && q->prior)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: the box sampler needs prior_log_prob for a custom prior");
    if (q->n_samples < 0 || q->max_candidates < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: n_samples = %d, max_candidates = %ld", q->n_samples, q->max_candidates);
    if (!x_obs) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: x_obs is NULL");
    for (j = 0; j < q->l; j++)
        if (!isfinite(x_obs[j])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_train: x_obs[%d] = %g is not finite", j, (double)x_obs[j]);
    if (q->init_x) {
        long i, nt = n1 * q->d, nx = n1 * q->l;
        for (i = 0; i < nt; i++) if (!isfinite(q->init_theta[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_train: init_theta[%ld] is not finite", i);
        for (i = 0; i < nx; i++) if (!isfinite(q->init_x[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "seq_train: init_x[%ld] is not finite", i);
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_seq_train(ppd_sbi_model *m, const float *x_obs, const ppd_seq_desc *desc,
                                 float *theta_out, float *x_out, ppd_seq_report *rep, ppd_err *err) {
    ppd_seq_desc q;
    ppd_seq_report rp;
    ppd_batch_desc bd;
    ppd_sbi_report srep;
    ppd_dataset ds;
    float *th = NULL, *xs = NULL;
    long n1, ntot, done;
    int R, r, d, l;
    ppd_status s = PPD_OK;
    if (!m || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "seq_train: NULL argument");
    memset(m, 0, sizeof *m);
    q = *desc;
    PPD__TRY(ppd__seq_check(x_obs, &q, err));
    R = q.n_rounds ? q.n_rounds : 3;
    d = q.d; l = q.l;
    n1 = q.n_first ? q.n_first : q.n_per_round;
    ntot = n1 + (long)(R - 1) * q.n_per_round;
    if (!q.prior) { q.prior = ppd_prior_fn_default; if (!q.prior_log_prob) q.prior_log_prob = ppd__seq_default_lp; }
    if (!q.eps) q.eps = 1e-4;
    if (!q.margin) q.margin = 0.25;
    if (!q.max_candidates) q.max_candidates = 1000000;
    /* the affine MAF unless a flow kind is asked for: the spline flow's
       fixed tail box does not narrow to a posterior holding ~1e-6 of the
       prior (test seq/gaussian_linear: KL 0.016 MAF, 38.7 spline) */
    if (!q.sbi.flow_kind && !q.sbi.flow.kind) q.sbi.flow_kind = PPD_SBI_FLOW_MAF;
    memset(&rp, 0, sizeof rp);
    th = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)ntot * d);
    xs = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)ntot * l);
    if (!th || !xs) { s = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "seq_train: %ld simulations of length %d", ntot, l); goto done; }
    memset(&bd, 0, sizeof bd);
    bd.sim = q.sim; bd.user = q.sim_user; bd.user_per_thread = q.sim_user_per_thread; bd.n_threads = q.n_threads;
    bd.d = d; bd.l = l; bd.seed = q.seed; bd.logger = q.logger;
    for (r = 0, done = 0; r < R; r++) {
        ppd_seq_round *rr = &rp.round[r];
        long nr = r ? q.n_per_round : n1;
        ppd_batch_info bi;
        rr->n_new = nr; rr->prior_mass = (double)NAN; rr->threshold = (double)NAN;
        ppd_log_progress(&q.logger, "tsnpe", r, R, "round %d of %d: %ld simulations", r + 1, R, nr);
        if (r == 0 && q.init_x) {
            memcpy(th, q.init_theta, sizeof(float) * (size_t)nr * d);
            memcpy(xs, q.init_x, sizeof(float) * (size_t)nr * l);
            rr->acceptance = 1.0;
        } else if (r == 0) {
            bd.prior = q.prior; bd.prior_user = q.prior_user; bd.i0 = 0; bd.i1 = nr;
            if ((s = ppd_simulate_batch(&bd, th, xs, &bi, err)) != PPD_OK) goto done;
            rr->acceptance = 1.0;
        } else {
            ppd_seq_region g;
            ppd__seq_tp tp;
            ppd_rng rg;
            double a_prior = 0.0, a_box = 0.0;
            ppd_rng_seed(&rg, q.seed, 0x53455100u + (uint64_t)r);
            if ((s = ppd_seq_region_init(&g, m, x_obs, q.eps, q.n_samples, q.margin, q.prior_log_prob, q.prior_lp_user,
                                         &rg, q.n_threads, err)) != PPD_OK)
                goto done;
            memset(&tp, 0, sizeof tp);
            tp.g = &g; tp.prior = q.prior; tp.prior_user = q.prior_user; tp.lpf = q.prior_log_prob; tp.lp_user = q.prior_lp_user;
            tp.max_cand = q.max_candidates;
            tp.mode = PPD_SEQ_PRIOR;
            s = ppd__seq_pilot(&tp, 4096, q.seed + (uint64_t)r, &a_prior, err);
            rr->prior_mass = a_prior;
            if (s == PPD_OK && q.prior_log_prob && q.sampler != PPD_SEQ_PRIOR) { tp.mode = PPD_SEQ_BOX; s = ppd__seq_pilot(&tp, 4096, q.seed + (uint64_t)r, &a_box, err); }
            tp.mode = q.sampler == PPD_SEQ_AUTO ? (a_box > a_prior ? PPD_SEQ_BOX : PPD_SEQ_PRIOR) : (int)q.sampler;
            /* the chosen sampler must have accepted in its pilot: else every
               row would spend max_candidates and all its redraws */
            if (s == PPD_OK && !((tp.mode == PPD_SEQ_BOX ? a_box : a_prior) > 0.0))
                s = ppd_err_set(err, PPD_ERR_NO_SOLUTION, "seq_train: round %d: no pilot candidate (of 4096 from the %s) was accepted in the truncation region",
                                r + 1, tp.mode == PPD_SEQ_BOX ? "whitened box" : "prior");
            if (s == PPD_OK) {
                ppd_log(&q.logger, "tsnpe round %d: region log q >= %.3f, prior mass %.3g, %s sampler (pilot acceptance prior %.3g, box %.3g)",
                        r + 1, g.thr, a_prior, tp.mode == PPD_SEQ_BOX ? "box" : "prior", a_prior, a_box);
                bd.prior = ppd__seq_trunc_prior; bd.prior_user = &tp; bd.i0 = done; bd.i1 = done + nr; bd.max_redraws = 100;
                s = ppd_simulate_batch(&bd, th + (size_t)done * d, xs + (size_t)done * l, &bi, err);
                if (s != PPD_OK && err && !err->msg[0])
                    ppd_err_set(err, s, "seq_train: round %d: drawing from the truncated prior failed (%s; acceptance %.3g in the pilot)", r + 1,
                                ppd_status_str(s), tp.mode == PPD_SEQ_BOX ? a_box : a_prior);
            }
            rr->sampler = tp.mode; rr->threshold = g.thr;
            rr->acceptance = tp.n_cand > 0 ? (double)tp.n_acc / (double)tp.n_cand : (double)NAN;
            rr->bound_exceeded = tp.n_exceed;
            ppd_seq_region_destroy(&g);
            if (s != PPD_OK) goto done;
            ppd_sbi_destroy(m);
        }
        done += nr;
        rr->n_total = done;
        ds.n = (int)done; ds.d = d; ds.l = l; ds.theta = th; ds.x = xs;
        if ((s = ppd_sbi_train(m, &ds, &q.sbi, &srep, err)) != PPD_OK) goto done;
        rr->val_logq = srep.flow_best_val;
        rp.n_rounds = r + 1; rp.n_total = done;
        ppd_log(&q.logger, "tsnpe round %d: %ld simulations (acceptance %.3g), trained on %ld, val log q %.3f", r + 1, nr,
                rr->acceptance, done, rr->val_logq);
    }
    ppd_log_progress(&q.logger, "tsnpe", R, R, "done");
    if (theta_out) memcpy(theta_out, th, sizeof(float) * (size_t)ntot * d);
    if (x_out) memcpy(x_out, xs, sizeof(float) * (size_t)ntot * l);
done:
    if (rep) *rep = rp;
    ppd_free(NULL, th);
    ppd_free(NULL, xs);
    if (s != PPD_OK) ppd_sbi_destroy(m);
    return s;
}
