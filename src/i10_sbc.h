/* =========================================================================
   >>sbc (implementation)
   ========================================================================= */

/* ---- special functions ------------------------------------------------ */

/* Series for P(a,x): x^a e^-x / Gamma(a+1) * sum_n x^n / ((a+1)...(a+n)). */
static double ppd__sbc_gamma_series(double a, double x) {
    double term = 1.0 / a, sum = term, ap = a;
    int n;
    for (n = 0; n < 100000; n++) {
        ap += 1.0;
        term *= x / ap;
        sum += term;
        if (fabs(term) < fabs(sum) * 1e-16) break;
    }
    return sum * exp(-x + a * log(x) - lgamma(a));
}

/* Continued fraction for Q(a,x) (modified Lentz), valid for x > a+1:
   Q = e^-x x^a / Gamma(a) * 1/(x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...))). */
static double ppd__sbc_gamma_cf(double a, double x) {
    const double tiny = 1e-300;
    double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
    int i;
    for (i = 1; i < 100000; i++) {
        double an = -(double)i * ((double)i - a), del;
        b += 2.0;
        d = an * d + b; if (fabs(d) < tiny) d = tiny;
        c = b + an / c; if (fabs(c) < tiny) c = tiny;
        d = 1.0 / d;
        del = d * c;
        h *= del;
        if (fabs(del - 1.0) < 1e-16) break;
    }
    return exp(-x + a * log(x) - lgamma(a)) * h;
}

PPD_API double ppd_sbc_gamma_p(double a, double x) {
    if (!(a > 0.0) || !(x >= 0.0) || !isfinite(a)) return NAN;
    if (x == 0.0) return 0.0;
    if (!isfinite(x)) return 1.0;
    if (x < a + 1.0) return ppd__sbc_gamma_series(a, x);
    return 1.0 - ppd__sbc_gamma_cf(a, x);
}

PPD_API double ppd_sbc_gamma_q(double a, double x) {
    if (!(a > 0.0) || !(x >= 0.0) || !isfinite(a)) return NAN;
    if (x == 0.0) return 1.0;
    if (!isfinite(x)) return 0.0;
    if (x < a + 1.0) return 1.0 - ppd__sbc_gamma_series(a, x);
    return ppd__sbc_gamma_cf(a, x);
}

PPD_API double ppd_sbc_chi2_sf(double x, double dof) {
    if (!(dof > 0.0)) return NAN;
    if (x <= 0.0) return x == 0.0 ? 1.0 : (double)NAN;
    return ppd_sbc_gamma_q(0.5 * dof, 0.5 * x);
}

PPD_API double ppd_sbc_kolmogorov_sf(double t) {
    int k;
    if (t != t) return NAN;
    if (t <= 0.0) return 1.0;
    if (t < 1.18) {
        /* P(K <= t) = sqrt(2 pi)/t sum_k exp(-(2k-1)^2 pi^2 / (8 t^2)) */
        double s = 0.0, w = PPD__PI * PPD__PI / (8.0 * t * t);
        for (k = 1; k < 50; k++) {
            double term = exp(-(double)((2 * k - 1) * (2 * k - 1)) * w);
            s += term;
            if (term < 1e-18 * s) break;
        }
        return 1.0 - sqrt(2.0 * PPD__PI) / t * s;
    } else {
        /* P(K > t) = 2 sum_k (-1)^(k-1) exp(-2 k^2 t^2) */
        double s = 0.0, sign = 1.0;
        for (k = 1; k < 100; k++) {
            double term = exp(-2.0 * (double)k * (double)k * t * t);
            s += sign * term;
            sign = -sign;
            if (term < 1e-18) break;
        }
        s *= 2.0;
        return s < 0.0 ? 0.0 : (s > 1.0 ? 1.0 : s);
    }
}

PPD_API double ppd_sbc_ks_pvalue(double d, double n) {
    double sn;
    if (!(n > 0.0) || !(d >= 0.0)) return NAN;
    sn = sqrt(n);
    return ppd_sbc_kolmogorov_sf((sn + 0.12 + 0.11 / sn) * d);
}

PPD_API int ppd_sbc_binom_quantile(int n, double p, double q) {
    double lp, lq, cdf = 0.0, lgn;
    int k;
    if (n < 0 || !(p >= 0.0 && p <= 1.0) || !(q >= 0.0 && q <= 1.0)) return -1;
    if (p == 0.0 || n == 0) return 0;
    if (p == 1.0) return n;
    lp = log(p); lq = log1p(-p); lgn = lgamma((double)n + 1.0);
    for (k = 0; k <= n; k++) {
        cdf += exp(lgn - lgamma((double)k + 1.0) - lgamma((double)(n - k) + 1.0)
                   + (double)k * lp + (double)(n - k) * lq);
        if (cdf >= q * (1.0 - 1e-12)) return k;
    }
    return n;
}

static int ppd__sbc_cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : (x > y ? 1 : 0);
}

PPD_API double ppd_sbc_ks_uniform(double *x, size_t n) {
    size_t i;
    double d = 0.0;
    if (n == 0 || !x) return NAN;
    qsort(x, n, sizeof *x, ppd__sbc_cmp_double);
    for (i = 0; i < n; i++) {
        double f = x[i] < 0.0 ? 0.0 : (x[i] > 1.0 ? 1.0 : x[i]);
        double lo = f - (double)i / (double)n, hi = (double)(i + 1) / (double)n - f;
        if (lo > d) d = lo;
        if (hi > d) d = hi;
    }
    return d;
}

PPD_API double ppd_sbc_ks_2samp(double *a, size_t na, double *b, size_t nb) {
    size_t i = 0, j = 0;
    double d = 0.0;
    if (!a || !b || na == 0 || nb == 0) return NAN;
    qsort(a, na, sizeof *a, ppd__sbc_cmp_double);
    qsort(b, nb, sizeof *b, ppd__sbc_cmp_double);
    while (i < na && j < nb) {
        double v = a[i] <= b[j] ? a[i] : b[j], diff;
        while (i < na && a[i] <= v) i++;       /* ties: step both ECDFs past v */
        while (j < nb && b[j] <= v) j++;
        diff = fabs((double)i / (double)na - (double)j / (double)nb);
        if (diff > d) d = diff;
    }
    return d;
}

/* ---- accumulator -------------------------------------------------------- */

static void ppd__sbc_free_summaries(ppd_sbc *s) {
    const ppd_allocator *a = &s->allocator;
    ppd_free(a, s->hist_expect); ppd_free(a, s->hist);
    ppd_free(a, s->chi2); ppd_free(a, s->chi2_p); ppd_free(a, s->ks); ppd_free(a, s->ks_p);
    ppd_free(a, s->bias); ppd_free(a, s->disp); ppd_free(a, s->cov_marg); ppd_free(a, s->cov_hpd);
    ppd_free(a, s->tarp_alpha); ppd_free(a, s->tarp_ecp);
    ppd_free(a, s->dap_mean); ppd_free(a, s->dap_std); ppd_free(a, s->prior_mean);
    ppd_free(a, s->prior_std); ppd_free(a, s->dap_ks_p);
    ppd_free(a, s->dap_edges); ppd_free(a, s->prior_hist); ppd_free(a, s->dap_hist);
    s->dap_edges = NULL; s->prior_hist = s->dap_hist = NULL;
    s->hist_expect = NULL; s->hist = NULL; s->chi2 = s->chi2_p = s->ks = s->ks_p = NULL;
    s->bias = s->disp = s->cov_marg = s->cov_hpd = s->tarp_alpha = s->tarp_ecp = NULL;
    s->dap_mean = s->dap_std = s->prior_mean = s->prior_std = s->dap_ks_p = NULL;
}

PPD_API void ppd_sbc_destroy(ppd_sbc *s) {
    const ppd_allocator *a;
    if (!s) return;
    a = &s->allocator;
    ppd__sbc_free_summaries(s);
    ppd_free(a, s->levels); ppd_free(a, s->box_lo); ppd_free(a, s->box_hi);
    ppd_free(a, s->ranks); ppd_free(a, s->pit); ppd_free(a, s->truth); ppd_free(a, s->dap);
    ppd_free(a, s->hpd_f); ppd_free(a, s->tarp_f);
    memset(s, 0, sizeof *s);
}

PPD_API ppd_status ppd_sbc_create(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err) {
    ppd_sbc_desc d;
    int i;
    if (!s) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: s is NULL");
    memset(s, 0, sizeof *s);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (D < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: D=%d, want >= 1", D);
    if (N < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: N=%d samples, want >= 1", N);
    if (d.n_bins < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: n_bins=%d, want >= 0", d.n_bins);
    if (d.n_tarp < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: n_tarp=%d, want >= 0", d.n_tarp);
    if (d.levels && d.n_levels < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: levels given with n_levels=%d", d.n_levels);
    if (d.levels)
        for (i = 0; i < d.n_levels; i++)
            if (!(d.levels[i] > 0.0 && d.levels[i] < 1.0))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: levels[%d]=%g, want in (0,1)",
                                   i, d.levels[i]);
    if ((d.box_lo == NULL) != (d.box_hi == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: give both box_lo and box_hi or neither");
    if (d.box_lo)
        for (i = 0; i < D; i++)
            if (!(d.box_hi[i] > d.box_lo[i]) || !isfinite(d.box_lo[i]) || !isfinite(d.box_hi[i]))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_create: box[%d] = [%g, %g], want lo < hi",
                                   i, d.box_lo[i], d.box_hi[i]);
    s->allocator = d.allocator;
    s->D = D; s->N = N;
    s->B = d.n_bins;
    s->n_tarp = d.n_tarp ? d.n_tarp : 100;
    s->n_levels = d.levels ? d.n_levels : 99;
    s->levels = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)s->n_levels);
    if (!s->levels) goto oom;
    for (i = 0; i < s->n_levels; i++) s->levels[i] = d.levels ? d.levels[i] : (double)(i + 1) / 100.0;
    if (d.box_lo) {
        s->has_box = 1;
        s->box_lo = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)D);
        s->box_hi = (double *)ppd_malloc(&s->allocator, sizeof(double) * (size_t)D);
        if (!s->box_lo || !s->box_hi) goto oom;
        memcpy(s->box_lo, d.box_lo, sizeof(double) * (size_t)D);
        memcpy(s->box_hi, d.box_hi, sizeof(double) * (size_t)D);
    }
    ppd_rng_seed(&s->rng, d.seed, 0x5bc5bc);
    return PPD_OK;
oom:
    ppd_sbc_destroy(s);
    return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_create: out of memory");
}

static ppd_status ppd__sbc_grow(ppd_sbc *s) {
    int ncap = s->cap ? 2 * s->cap : 64;
    size_t nd = (size_t)ncap * (size_t)s->D;
    void *p;
#define PPD__SBC_GROW(field, T, count)                                            \
    p = ppd_realloc(&s->allocator, s->field, sizeof(T) * (count));                \
    if (!p) return PPD_ERR_OUT_OF_MEMORY;                                         \
    s->field = (T *)p;
    PPD__SBC_GROW(ranks, int, nd)
    PPD__SBC_GROW(pit, double, nd)
    PPD__SBC_GROW(truth, double, nd)
    PPD__SBC_GROW(dap, double, nd)
    PPD__SBC_GROW(hpd_f, double, (size_t)ncap)
    PPD__SBC_GROW(tarp_f, double, (size_t)ncap)
#undef PPD__SBC_GROW
    s->cap = ncap;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_add(ppd_sbc *s, const double *theta_true, const double *samples,
                               const double *logq_true, const double *logq_samples, ppd_err *err) {
    int D, N, j, n, i;
    double *ref, *scale, *shift, dstar = 0.0;
    size_t closer = 0;
    if (!s || !s->levels) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: not initialised");
    if (!theta_true || !samples) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: theta_true or samples is NULL");
    if ((logq_true == NULL) != (logq_samples == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_add: give both logq_true and logq_samples or neither");
    D = s->D; N = s->N; i = s->M;
    for (j = 0; j < D; j++)
        if (!isfinite(theta_true[j]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d theta_true[%d] = %g", i, j, theta_true[j]);
    for (n = 0; n < N; n++)
        for (j = 0; j < D; j++)
            if (!isfinite(samples[(size_t)n * (size_t)D + (size_t)j]))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d sample %d parameter %d is %g",
                                   i, n, j, samples[(size_t)n * (size_t)D + (size_t)j]);
    if (logq_true && !(logq_true[0] == logq_true[0]))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "sbc_add: case %d logq_true is NaN", i);
    if (s->M == s->cap && ppd__sbc_grow(s) != PPD_OK)
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_add: out of memory at case %d", i);

    /* ranks and randomised PIT */
    for (j = 0; j < D; j++) {
        int r = 0;
        double t = theta_true[j];
        for (n = 0; n < N; n++) r += samples[(size_t)n * (size_t)D + (size_t)j] < t;
        s->ranks[(size_t)i * (size_t)D + (size_t)j] = r;
        s->pit[(size_t)i * (size_t)D + (size_t)j] = ((double)r + ppd_rng_uniform(&s->rng)) / (double)(N + 1);
        s->truth[(size_t)i * (size_t)D + (size_t)j] = t;
        s->dap[(size_t)i * (size_t)D + (size_t)j] = samples[j];
    }
    /* joint HPD rank */
    if (logq_true) {
        size_t below = 0;
        for (n = 0; n < N; n++) below += logq_samples[n] < logq_true[0];
        s->hpd_f[i] = (double)below / (double)N;
        s->n_hpd++;
    } else {
        s->hpd_f[i] = NAN;
    }
    /* TARP: normalise, draw a reference, count samples closer than the truth */
    ref = (double *)ppd_malloc(&s->allocator, sizeof(double) * 3 * (size_t)D);
    if (!ref) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_add: out of memory at case %d", i);
    scale = ref + D; shift = ref + 2 * D;
    for (j = 0; j < D; j++) {
        if (s->has_box) {
            shift[j] = s->box_lo[j];
            scale[j] = 1.0 / (s->box_hi[j] - s->box_lo[j]);
            ref[j] = ppd_rng_uniform(&s->rng);
        } else {
            /* per-case standardisation by the samples; reference uniform in +-3 sd */
            double m = 0.0, v = 0.0;
            for (n = 0; n < N; n++) m += samples[(size_t)n * (size_t)D + (size_t)j];
            m /= (double)N;
            for (n = 0; n < N; n++) {
                double dd = samples[(size_t)n * (size_t)D + (size_t)j] - m;
                v += dd * dd;
            }
            v = N > 1 ? v / (double)(N - 1) : 0.0;
            shift[j] = m;
            scale[j] = v > 0.0 ? 1.0 / sqrt(v) : 1.0;
            ref[j] = -3.0 + 6.0 * ppd_rng_uniform(&s->rng);
        }
        {
            double dd = (theta_true[j] - shift[j]) * scale[j] - ref[j];
            dstar += dd * dd;
        }
    }
    for (n = 0; n < N; n++) {
        double dist = 0.0;
        for (j = 0; j < D; j++) {
            double dd = (samples[(size_t)n * (size_t)D + (size_t)j] - shift[j]) * scale[j] - ref[j];
            dist += dd * dd;
        }
        closer += dist < dstar;
    }
    s->tarp_f[i] = (double)closer / (double)N;
    ppd_free(&s->allocator, ref);
    s->M++;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_coverage(const ppd_sbc *s, int j, double level, double *ecp, ppd_err *err) {
    int i, c = 0, m = 0;
    if (!s || !ecp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: NULL argument");
    if (j < -1 || j >= s->D) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: j=%d, want -1..%d", j, s->D - 1);
    if (!(level >= 0.0 && level <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: level=%g, want in [0,1]", level);
    if (s->M < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_coverage: no cases added");
    for (i = 0; i < s->M; i++) {
        if (j >= 0) {
            /* inside the central interval iff |2 r/N - 1| <= level */
            double f = (double)s->ranks[(size_t)i * (size_t)s->D + (size_t)j] / (double)s->N;
            c += fabs(2.0 * f - 1.0) <= level + 1e-12;
            m++;
        } else if (s->hpd_f[i] == s->hpd_f[i]) {
            c += s->hpd_f[i] >= 1.0 - level - 1e-12;
            m++;
        }
    }
    *ecp = m ? (double)c / (double)m : (double)NAN;
    return PPD_OK;
}

static int ppd__sbc_bin(double x, double lo, double w, int B) {
    int b = (int)((x - lo) / w * (double)B);
    return b < 0 ? 0 : (b >= B ? B - 1 : b);   /* the maximum sits on the last edge */
}

/* Histograms of parameter j of the truths and of the first samples on common
   equal bins over both, so that the two can be overlaid and compared. */
static void ppd__sbc_dap_hist(ppd_sbc *s, int j) {
    const int B = PPD_SBC_DAP_BINS;
    size_t D = (size_t)s->D;
    double lo = INFINITY, hi = -INFINITY, w, *e = s->dap_edges + (size_t)j * (size_t)(B + 1);
    int *hp = s->prior_hist + (size_t)j * (size_t)B, *hd = s->dap_hist + (size_t)j * (size_t)B, i, k;
    for (i = 0; i < s->M; i++) {
        double t = s->truth[(size_t)i * D + (size_t)j], d = s->dap[(size_t)i * D + (size_t)j];
        lo = PPD__MIN(lo, PPD__MIN(t, d));
        hi = PPD__MAX(hi, PPD__MAX(t, d));
    }
    /* (nearly) one value: widen so that the edges stay distinct when printed */
    if (!(hi - lo > 1e-6 * (fabs(lo) + fabs(hi)))) {
        double pad = PPD__MAX(fabs(lo), fabs(hi));
        pad = pad > 0.0 ? 1e-3 * pad : 0.5;
        lo -= pad; hi += pad;
    }
    w = hi - lo;
    for (k = 0; k < B; k++) e[k] = lo + w * (double)k / (double)B;
    e[B] = hi;
    for (i = 0; i < s->M; i++) {
        hp[ppd__sbc_bin(s->truth[(size_t)i * D + (size_t)j], lo, w, B)]++;
        hd[ppd__sbc_bin(s->dap[(size_t)i * D + (size_t)j], lo, w, B)]++;
    }
}

PPD_API ppd_status ppd_sbc_finish(ppd_sbc *s, ppd_err *err) {
    int D, M, B, j, i, b, k;
    size_t nb;
    double *tmp = NULL, *tmp2 = NULL;
    const ppd_allocator *a;
    if (!s || !s->levels) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_finish: not initialised");
    if (s->M < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_finish: %d cases, want >= 2", s->M);
    ppd__sbc_free_summaries(s);
    a = &s->allocator;
    D = s->D; M = s->M;
    B = s->B;
    if (B == 0) { B = 20; while (B > 2 && M / B < 5) B--; }
    if (B > s->N + 1) B = s->N + 1;
    if (B < 2) B = 2;
    s->B = B;
    nb = (size_t)D * (size_t)B;
    s->hist_expect = (double *)ppd_calloc(a, (size_t)B, sizeof(double));
    s->hist = (int *)ppd_calloc(a, nb, sizeof(int));
#define PPD__SBC_ALLOC(field, count) s->field = (double *)ppd_calloc(a, (count), sizeof(double));
    PPD__SBC_ALLOC(chi2, (size_t)D) PPD__SBC_ALLOC(chi2_p, (size_t)D) PPD__SBC_ALLOC(ks, (size_t)D)
    PPD__SBC_ALLOC(ks_p, (size_t)D) PPD__SBC_ALLOC(bias, (size_t)D) PPD__SBC_ALLOC(disp, (size_t)D)
    PPD__SBC_ALLOC(cov_marg, (size_t)D * (size_t)s->n_levels) PPD__SBC_ALLOC(cov_hpd, (size_t)s->n_levels)
    PPD__SBC_ALLOC(tarp_alpha, (size_t)s->n_tarp + 1) PPD__SBC_ALLOC(tarp_ecp, (size_t)s->n_tarp + 1)
    PPD__SBC_ALLOC(dap_mean, (size_t)D) PPD__SBC_ALLOC(dap_std, (size_t)D)
    PPD__SBC_ALLOC(prior_mean, (size_t)D) PPD__SBC_ALLOC(prior_std, (size_t)D) PPD__SBC_ALLOC(dap_ks_p, (size_t)D)
#undef PPD__SBC_ALLOC
    s->dap_edges = (double *)ppd_calloc(a, (size_t)D * (PPD_SBC_DAP_BINS + 1), sizeof(double));
    s->prior_hist = (int *)ppd_calloc(a, (size_t)D * PPD_SBC_DAP_BINS, sizeof(int));
    s->dap_hist = (int *)ppd_calloc(a, (size_t)D * PPD_SBC_DAP_BINS, sizeof(int));
    tmp = (double *)ppd_malloc(a, sizeof(double) * (size_t)M);
    tmp2 = (double *)ppd_malloc(a, sizeof(double) * (size_t)M);
    if (!s->hist_expect || !s->hist || !s->chi2 || !s->chi2_p || !s->ks || !s->ks_p || !s->bias || !s->disp ||
        !s->cov_marg || !s->cov_hpd || !s->tarp_alpha || !s->tarp_ecp || !s->dap_mean || !s->dap_std ||
        !s->prior_mean || !s->prior_std || !s->dap_ks_p || !s->dap_edges || !s->prior_hist || !s->dap_hist ||
        !tmp || !tmp2) {
        ppd_free(a, tmp); ppd_free(a, tmp2);
        ppd__sbc_free_summaries(s);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_finish: out of memory");
    }
    /* expected count per bin: rank values r in 0..N land in bin r*B/(N+1) */
    for (k = 0; k <= s->N; k++) s->hist_expect[(size_t)k * (size_t)B / (size_t)(s->N + 1)] += 1.0;
    for (b = 0; b < B; b++) s->hist_expect[b] *= (double)M / (double)(s->N + 1);
    s->band_lo = ppd_sbc_binom_quantile(M, 1.0 / (double)B, 0.005);
    s->band_hi = ppd_sbc_binom_quantile(M, 1.0 / (double)B, 0.995);
    s->min_p = 1.0;
    for (j = 0; j < D; j++) {
        double c2 = 0.0, mu = 0.0, var = 0.0, pm = 0.0, pv = 0.0, dm = 0.0, dv = 0.0, dks;
        int *h = s->hist + (size_t)j * (size_t)B;
        for (i = 0; i < M; i++) {
            int r = s->ranks[(size_t)i * (size_t)D + (size_t)j];
            h[(size_t)r * (size_t)B / (size_t)(s->N + 1)]++;
        }
        for (b = 0; b < B; b++) {
            double dd = (double)h[b] - s->hist_expect[b];
            c2 += dd * dd / s->hist_expect[b];
        }
        s->chi2[j] = c2;
        s->chi2_p[j] = ppd_sbc_chi2_sf(c2, (double)(B - 1));
        for (i = 0; i < M; i++) tmp[i] = s->pit[(size_t)i * (size_t)D + (size_t)j];
        for (i = 0; i < M; i++) mu += tmp[i];
        mu /= (double)M;
        for (i = 0; i < M; i++) var += (tmp[i] - mu) * (tmp[i] - mu);
        var /= (double)(M - 1);
        s->bias[j] = mu - 0.5;
        s->disp[j] = 12.0 * var;
        s->ks[j] = ppd_sbc_ks_uniform(tmp, (size_t)M);
        s->ks_p[j] = ppd_sbc_ks_pvalue(s->ks[j], (double)M);
        if (s->chi2_p[j] < s->min_p) s->min_p = s->chi2_p[j];
        if (s->ks_p[j] < s->min_p) s->min_p = s->ks_p[j];
        for (k = 0; k < s->n_levels; k++) {
            double e;
            ppd_sbc_coverage(s, j, s->levels[k], &e, NULL);
            s->cov_marg[(size_t)j * (size_t)s->n_levels + (size_t)k] = e;
        }
        /* data-averaged posterior vs prior (the truths) */
        for (i = 0; i < M; i++) {
            tmp[i] = s->dap[(size_t)i * (size_t)D + (size_t)j];
            tmp2[i] = s->truth[(size_t)i * (size_t)D + (size_t)j];
            dm += tmp[i]; pm += tmp2[i];
        }
        dm /= (double)M; pm /= (double)M;
        for (i = 0; i < M; i++) { dv += (tmp[i] - dm) * (tmp[i] - dm); pv += (tmp2[i] - pm) * (tmp2[i] - pm); }
        s->dap_mean[j] = dm; s->prior_mean[j] = pm;
        s->dap_std[j] = sqrt(dv / (double)(M - 1)); s->prior_std[j] = sqrt(pv / (double)(M - 1));
        dks = ppd_sbc_ks_2samp(tmp, (size_t)M, tmp2, (size_t)M);
        s->dap_ks_p[j] = ppd_sbc_ks_pvalue(dks, 0.5 * (double)M);
        ppd__sbc_dap_hist(s, j);
    }
    for (k = 0; k < s->n_levels; k++) {
        double e = NAN;
        if (s->n_hpd > 0) ppd_sbc_coverage(s, -1, s->levels[k], &e, NULL);
        s->cov_hpd[k] = e;
    }
    /* TARP ECP on alpha = k / n_tarp; ATC over alpha > 1/2 */
    s->tarp_atc = 0.0;
    for (k = 0; k <= s->n_tarp; k++) {
        double al = (double)k / (double)s->n_tarp;
        int c = 0;
        for (i = 0; i < M; i++) c += s->tarp_f[i] < al;
        s->tarp_alpha[k] = al;
        s->tarp_ecp[k] = k == s->n_tarp ? 1.0 : (double)c / (double)M;
        if (al > 0.5) s->tarp_atc += (s->tarp_ecp[k] - al) / (double)s->n_tarp;
    }
    for (i = 0; i < M; i++) tmp[i] = s->tarp_f[i];
    /* f takes values on the 1/N grid: jitter inside the cell so KS has exact size */
    {
        ppd_rng r2;
        ppd_rng_seed(&r2, s->rng.s[0], 0x7a49);
        for (i = 0; i < M; i++) tmp[i] = (tmp[i] * (double)s->N + ppd_rng_uniform(&r2)) / (double)(s->N + 1);
    }
    s->tarp_ks = ppd_sbc_ks_uniform(tmp, (size_t)M);
    s->tarp_ks_p = ppd_sbc_ks_pvalue(s->tarp_ks, (double)M);
    ppd_free(a, tmp); ppd_free(a, tmp2);
    s->finished = 1;
    return PPD_OK;
}

/* ---- JSON --------------------------------------------------------------- */



/* The JSON text goes into a ppd_buf (>>io's text builder). */
typedef ppd_buf ppd__sbc_sb;
#define ppd__sbc_puts(b, str, n) ((void)ppd_buf_puts((b), (str), (n)))
#define ppd__sbc_printf (void)ppd_buf_printf

/* JSON number: NaN/Inf become null. */
static void ppd__sbc_num(ppd__sbc_sb *b, double v) {
    if (isfinite(v)) ppd__sbc_printf(b, "%.10g", v);
    else ppd__sbc_puts(b, "null", 4);
}

static void ppd__sbc_str(ppd__sbc_sb *b, const char *str) {
    const char *c;
    ppd__sbc_puts(b, "\"", 1);
    for (c = str; *c; c++) {
        unsigned char u = (unsigned char)*c;
        if (u == '"' || u == '\\') { char e[2]; e[0] = '\\'; e[1] = (char)u; ppd__sbc_puts(b, e, 2); }
        else if (u < 0x20) ppd__sbc_printf(b, "\\u%04x", (unsigned)u);
        else ppd__sbc_puts(b, c, 1);
    }
    ppd__sbc_puts(b, "\"", 1);
}

static void ppd__sbc_arr(ppd__sbc_sb *b, const double *v, size_t n, size_t stride) {
    size_t i;
    ppd__sbc_puts(b, "[", 1);
    for (i = 0; i < n; i++) {
        if (i) ppd__sbc_puts(b, ",", 1);
        ppd__sbc_num(b, v[i * stride]);
    }
    ppd__sbc_puts(b, "]", 1);
}

static void ppd__sbc_iarr(ppd__sbc_sb *b, const int *v, size_t n, size_t stride) {
    size_t i;
    ppd__sbc_puts(b, "[", 1);
    for (i = 0; i < n; i++) ppd__sbc_printf(b, i ? ",%d" : "%d", v[i * stride]);
    ppd__sbc_puts(b, "]", 1);
}

PPD_API ppd_status ppd_sbc_json(const ppd_sbc *s, const char *const *names, char **json, size_t *len,
                                ppd_err *err) {
    ppd__sbc_sb b;
    int j, k, D;
    if (!s || !json) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_json: NULL argument");
    if (!s->finished) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_json: call ppd_sbc_finish first");
    memset(&b, 0, sizeof b);
    b.allocator = s->allocator;
    D = s->D;
    ppd__sbc_printf(&b, "{\n  \"format\": \"ppdsbi-sbc\", \"version\": 1, \"library\": \"%s\",\n",
                    ppd_version_string());
    ppd__sbc_printf(&b, "  \"n_cases\": %d, \"n_samples\": %d, \"n_params\": %d, \"n_bins\": %d, \"n_hpd\": %d,\n",
                    s->M, s->N, D, s->B, s->n_hpd);
    ppd__sbc_puts(&b, "  \"names\": [", 12);
    for (j = 0; j < D; j++) {
        char tmp[32];
        if (j) ppd__sbc_puts(&b, ",", 1);
        if (names && names[j]) ppd__sbc_str(&b, names[j]);
        else { snprintf(tmp, sizeof tmp, "theta%d", j); ppd__sbc_str(&b, tmp); }
    }
    ppd__sbc_puts(&b, "],\n  \"min_p\": ", 14);
    ppd__sbc_num(&b, s->min_p);
    ppd__sbc_puts(&b, ",\n  \"params\": [\n", 15);
    for (j = 0; j < D; j++) {
        double c68 = NAN, c95 = NAN;
        ppd_sbc_coverage(s, j, 0.68, &c68, NULL);
        ppd_sbc_coverage(s, j, 0.95, &c95, NULL);
        ppd__sbc_puts(&b, "    {\"name\": ", 13);
        if (names && names[j]) ppd__sbc_str(&b, names[j]); else ppd__sbc_printf(&b, "\"theta%d\"", j);
        ppd__sbc_puts(&b, ", \"chi2\": ", 10); ppd__sbc_num(&b, s->chi2[j]);
        ppd__sbc_puts(&b, ", \"chi2_p\": ", 12); ppd__sbc_num(&b, s->chi2_p[j]);
        ppd__sbc_puts(&b, ", \"ks\": ", 8); ppd__sbc_num(&b, s->ks[j]);
        ppd__sbc_puts(&b, ", \"ks_p\": ", 10); ppd__sbc_num(&b, s->ks_p[j]);
        ppd__sbc_puts(&b, ", \"bias\": ", 10); ppd__sbc_num(&b, s->bias[j]);
        ppd__sbc_puts(&b, ", \"dispersion\": ", 16); ppd__sbc_num(&b, s->disp[j]);
        ppd__sbc_puts(&b, ", \"coverage_68\": ", 17); ppd__sbc_num(&b, c68);
        ppd__sbc_puts(&b, ", \"coverage_95\": ", 17); ppd__sbc_num(&b, c95);
        ppd__sbc_puts(&b, ",\n     \"dap_mean\": ", 19); ppd__sbc_num(&b, s->dap_mean[j]);
        ppd__sbc_puts(&b, ", \"dap_std\": ", 13); ppd__sbc_num(&b, s->dap_std[j]);
        ppd__sbc_puts(&b, ", \"prior_mean\": ", 16); ppd__sbc_num(&b, s->prior_mean[j]);
        ppd__sbc_puts(&b, ", \"prior_std\": ", 15); ppd__sbc_num(&b, s->prior_std[j]);
        ppd__sbc_puts(&b, ", \"dap_ks_p\": ", 14); ppd__sbc_num(&b, s->dap_ks_p[j]);
        ppd__sbc_puts(&b, ",\n     \"dap_edges\": ", 20);
        ppd__sbc_arr(&b, s->dap_edges + (size_t)j * (PPD_SBC_DAP_BINS + 1), PPD_SBC_DAP_BINS + 1, 1);
        ppd__sbc_puts(&b, ",\n     \"prior_hist\": ", 21);
        ppd__sbc_iarr(&b, s->prior_hist + (size_t)j * PPD_SBC_DAP_BINS, PPD_SBC_DAP_BINS, 1);
        ppd__sbc_puts(&b, ", \"dap_hist\": ", 14);
        ppd__sbc_iarr(&b, s->dap_hist + (size_t)j * PPD_SBC_DAP_BINS, PPD_SBC_DAP_BINS, 1);
        ppd__sbc_puts(&b, ",\n     \"hist\": ", 15);
        ppd__sbc_iarr(&b, s->hist + (size_t)j * (size_t)s->B, (size_t)s->B, 1);
        ppd__sbc_puts(&b, ",\n     \"coverage\": ", 19);
        ppd__sbc_arr(&b, s->cov_marg + (size_t)j * (size_t)s->n_levels, (size_t)s->n_levels, 1);
        ppd__sbc_puts(&b, j + 1 < D ? "},\n" : "}\n", j + 1 < D ? 3 : 2);
    }
    ppd__sbc_puts(&b, "  ],\n  \"hist_expect\": ", 22);
    ppd__sbc_arr(&b, s->hist_expect, (size_t)s->B, 1);
    ppd__sbc_puts(&b, ",\n  \"hist_band99\": [", 20);
    ppd__sbc_num(&b, s->band_lo); ppd__sbc_puts(&b, ",", 1); ppd__sbc_num(&b, s->band_hi);
    ppd__sbc_puts(&b, "],\n  \"levels\": ", 15);
    ppd__sbc_arr(&b, s->levels, (size_t)s->n_levels, 1);
    ppd__sbc_puts(&b, ",\n  \"coverage_hpd\": ", 20);
    ppd__sbc_arr(&b, s->cov_hpd, (size_t)s->n_levels, 1);
    ppd__sbc_puts(&b, ",\n  \"tarp\": {\"atc\": ", 20); ppd__sbc_num(&b, s->tarp_atc);
    ppd__sbc_puts(&b, ", \"ks\": ", 8); ppd__sbc_num(&b, s->tarp_ks);
    ppd__sbc_puts(&b, ", \"ks_p\": ", 10); ppd__sbc_num(&b, s->tarp_ks_p);
    ppd__sbc_printf(&b, ", \"box\": \"%s\",\n    \"alpha\": ", s->has_box ? "given" : "per-case");
    ppd__sbc_arr(&b, s->tarp_alpha, (size_t)s->n_tarp + 1, 1);
    ppd__sbc_puts(&b, ",\n    \"ecp\": ", 13);
    ppd__sbc_arr(&b, s->tarp_ecp, (size_t)s->n_tarp + 1, 1);
    ppd__sbc_puts(&b, "},\n  \"ranks\": [\n", 16);
    for (k = 0; k < s->M; k++) {
        ppd__sbc_puts(&b, "    ", 4);
        ppd__sbc_iarr(&b, s->ranks + (size_t)k * (size_t)D, (size_t)D, 1);
        ppd__sbc_puts(&b, k + 1 < s->M ? ",\n" : "\n", k + 1 < s->M ? 2 : 1);
    }
    ppd__sbc_puts(&b, "  ]\n}\n", 6);
    if (b.failed) {
        ppd_buf_free(&b);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_json: out of memory");
    }
    *json = (char *)b.data;
    if (len) *len = b.len;
    return PPD_OK;
}

PPD_API ppd_status ppd_sbc_write_json(const ppd_sbc *s, const char *const *names, const char *path,
                                      ppd_err *err) {
    char *json = NULL;
    size_t n = 0;
    ppd_status st;
    if (!path) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_write_json: path is NULL");
    PPD__TRY(ppd_sbc_json(s, names, &json, &n, err));
    st = ppd_io_write_atomic(path, json, n, err);
    ppd_free(&s->allocator, json);
    return st;
}

/* ---- >>sbc / mcmc: affine-invariant ensemble sampler -------------------- */

/* In-place iterative radix-2 FFT of (re, im), n a power of two; inverse
   without the 1/n factor. twc/tws (n/2): cos/sin(2 pi k / n). */
static void ppd__fft(double *re, double *im, size_t n, int inverse, const double *twc, const double *tws) {
    size_t i, j, len;
    for (i = 1, j = 0; i < n; i++) {
        size_t bit = n >> 1;
        for (; j & bit; bit >>= 1) j ^= bit;
        j ^= bit;
        if (i < j) { double t = re[i]; re[i] = re[j]; re[j] = t; t = im[i]; im[i] = im[j]; im[j] = t; }
    }
    for (len = 2; len <= n; len <<= 1) {
        size_t half = len >> 1, k, stride = n / len;
        for (i = 0; i < n; i += len)
            for (k = 0; k < half; k++) {
                double wr = twc[k * stride], wi = inverse ? tws[k * stride] : -tws[k * stride];
                double ur = re[i + k], ui = im[i + k];
                double vr = re[i + k + half] * wr - im[i + k + half] * wi;
                double vi = re[i + k + half] * wi + im[i + k + half] * wr;
                re[i + k] = ur + vr; im[i + k] = ui + vi;
                re[i + k + half] = ur - vr; im[i + k + half] = ui - vi;
            }
    }
}

PPD_API ppd_status ppd_mcmc_autocorr_time(const double *chain, long n, int W, int d, int j, double c,
                                          double *tau, const ppd_allocator *alloc, ppd_err *err) {
    size_t nf = 1, t, k;
    double *re, *im, *f, *tw, sum;
    long m, win;
    if (!chain || !tau || n < 2 || W < 1 || d < 1 || j < 0 || j >= d)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc autocorr: need chain, n >= 2 (got %ld), W >= 1, 0 <= j < d",
                           n);
    if (c <= 0.0) c = 5.0;
    while (nf < (size_t)n) nf <<= 1;
    nf <<= 1;
    re = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    im = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    f = (double *)ppd_calloc(alloc, (size_t)n, sizeof(double));
    tw = (double *)ppd_malloc(alloc, sizeof(double) * nf);
    if (!re || !im || !f || !tw) {
        ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "mcmc autocorr: %lu-point FFT", (unsigned long)nf);
    }
    for (t = 0; t < nf / 2; t++) {
        tw[t] = cos(2.0 * PPD__PI * (double)t / (double)nf);
        tw[nf / 2 + t] = sin(2.0 * PPD__PI * (double)t / (double)nf);
    }
    for (k = 0; k < (size_t)W; k++) {
        double mu = 0.0, a0;
        for (t = 0; t < (size_t)n; t++) mu += chain[(t * (size_t)W + k) * (size_t)d + (size_t)j];
        mu /= (double)n;
        for (t = 0; t < nf; t++) {
            re[t] = t < (size_t)n ? chain[(t * (size_t)W + k) * (size_t)d + (size_t)j] - mu : 0.0;
            im[t] = 0.0;
        }
        ppd__fft(re, im, nf, 0, tw, tw + nf / 2);
        for (t = 0; t < nf; t++) { re[t] = re[t] * re[t] + im[t] * im[t]; im[t] = 0.0; }
        ppd__fft(re, im, nf, 1, tw, tw + nf / 2);
        a0 = re[0];
        if (!(a0 > 0.0) || !isfinite(a0)) {
            ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
            *tau = NAN;
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "mcmc autocorr: walker %lu is constant in parameter %d",
                               (unsigned long)k, j);
        }
        for (t = 0; t < (size_t)n; t++) f[t] += re[t] / a0 / (double)W;
    }
    /* tau(M) = 2 sum_{t=0..M} f(t) - 1; window: smallest M with M >= c tau(M) */
    sum = 0.0; win = n - 1;
    *tau = 0.0;
    for (m = 0; m < n; m++) {
        sum += f[m];
        *tau = 2.0 * sum - 1.0;
        if ((double)m >= c * *tau) { win = m; break; }
    }
    (void)win;
    ppd_free(alloc, re); ppd_free(alloc, im); ppd_free(alloc, f); ppd_free(alloc, tw);
    return PPD_OK;
}

PPD_API void ppd_mcmc_free(ppd_mcmc *ch) {
    if (!ch) return;
    ppd_free(&ch->allocator, ch->chain); ppd_free(&ch->allocator, ch->logp);
    ppd_free(&ch->allocator, ch->acc_walker); ppd_free(&ch->allocator, ch->tau);
    ppd_free(&ch->allocator, ch->n_eff); ppd_free(&ch->allocator, ch->mean);
    ppd_free(&ch->allocator, ch->std); ppd_free(&ch->allocator, ch->mcse);
    ppd_free(&ch->allocator, ch->cov);
    memset(ch, 0, sizeof *ch);
}

static ppd_status ppd__mcmc_eval(const ppd_mcmc_desc *md, void *user, const double *th, double *lp, ppd_err *e) {
    ppd_status s = md->logp(user, th, md->d, lp, e);
    if (s != PPD_OK) { if (e->status == PPD_OK) ppd_err_set(e, s, "mcmc: log density returned %s", ppd_status_str(s)); return s; }
    if (isnan(*lp) || *lp == (double)INFINITY) return ppd_err_set(e, PPD_ERR_NOT_FINITE, "mcmc: log density is %g", *lp);
    return PPD_OK;
}

/* Long because: the affine-invariant stretch move (Goodman & Weare 2010)
   updates the two half-ensembles in turn, each half in one parallel loop
   over walkers that share positions, log densities, per-walker RNG streams
   and per-walker errors; the checks before it and the autocorrelation
   summaries after it (tau, n_eff, MCSE) use the same arrays. */
PPD_API ppd_status ppd_mcmc_run(ppd_mcmc *ch, const ppd_mcmc_desc *desc, ppd_err *err) {
    ppd_mcmc_desc md;
    ppd_allocator *al;
    int W, D, nt, k, j, half, t;
    long step, total, kept = 0;
    double *pos = NULL, *lp = NULL, *prop = NULL;
    long *nacc = NULL, *nind = NULL;   /* nind: independence proposals, accepted (2 W) */
    ppd_rng *rngs = NULL;
    ppd_err *terr = NULL;
    ppd_status st = PPD_OK;
    if (!ch || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: NULL argument");
    memset(ch, 0, sizeof *ch);
    md = *desc;
    ch->allocator = md.allocator;
    al = &ch->allocator;
    D = md.d;
    if (D < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: d = %d must be >= 1", D);
    if (!md.logp || !md.init) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: logp and init are required");
    if (md.n_walkers == 0) { md.n_walkers = 2 * D + 2 > 32 ? 2 * D + 2 : 32; }
    W = md.n_walkers;
    if (W < 2 * D || W % 2 || W < 4)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: n_walkers = %d must be even, >= 4 and >= 2 d = %d", W, 2 * D);
    if (md.n_steps == 0) md.n_steps = 2000;
    if (md.n_burn == 0) md.n_burn = md.n_steps / 2;
    if (md.n_burn < 0) md.n_burn = 0;
    if (md.thin == 0) md.thin = 1;
    if (md.a == 0) md.a = 2.0;
    if (md.tau_factor == 0) md.tau_factor = 50.0;
    if (md.window_c == 0) md.window_c = 5.0;
    if (md.n_threads == 0) md.n_threads = 1;
    if (md.n_steps < 2 || md.thin < 1 || md.n_steps / md.thin < 2 || !(md.a > 1.0) || !isfinite(md.a) ||
        !(md.tau_factor > 0) || !(md.window_c > 0) || md.n_threads < 1 || md.n_threads > 1024)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "mcmc: want n_steps >= 2 thin (%ld, thin %d), a > 1 (%g), tau_factor > 0, window_c > 0, "
                           "1..1024 threads (%d)", md.n_steps, md.thin, md.a, md.n_threads);
    if (md.p_indep < 0.0 || !(md.p_indep < 1.0) || (md.p_indep > 0.0 && (!md.q_sample || !md.q_log_prob)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: p_indep = %g must be in [0, 1), and > 0 needs q_sample and q_log_prob",
                           md.p_indep);
    if (md.n_steps > 100000000L || md.n_burn > 100000000L ||
        (double)(md.n_steps / md.thin) * W * D > 1e9)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: chain of %ld x %d x %d too large", md.n_steps / md.thin, W, D);
    for (k = 0; k < W * D; k++)
        if (!isfinite(md.init[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: init of walker %d parameter %d is %g", k / D, k % D,
                               md.init[k]);
    nt = md.n_threads;
    (void)nt;   /* only the OpenMP pragmas read it */
    ch->d = D; ch->n_walkers = W; ch->thin = md.thin; ch->n_steps = md.n_steps; ch->n_burn = md.n_burn;
    ch->n_kept = md.n_steps / md.thin; ch->tau_factor = md.tau_factor;
    pos = (double *)ppd_malloc(al, sizeof(double) * (size_t)W * D);
    prop = (double *)ppd_malloc(al, sizeof(double) * (size_t)W * D);
    lp = (double *)ppd_malloc(al, sizeof(double) * (size_t)W);
    nacc = (long *)ppd_calloc(al, (size_t)W, sizeof(long));
    nind = (long *)ppd_calloc(al, (size_t)W * 2, sizeof(long));
    rngs = (ppd_rng *)ppd_malloc(al, sizeof(ppd_rng) * (size_t)W);
    terr = (ppd_err *)ppd_calloc(al, (size_t)W, sizeof(ppd_err));
    ch->chain = (double *)ppd_malloc(al, sizeof(double) * (size_t)ch->n_kept * W * D);
    ch->logp = (double *)ppd_malloc(al, sizeof(double) * (size_t)ch->n_kept * W);
    ch->acc_walker = (double *)ppd_calloc(al, (size_t)W, sizeof(double));
    ch->tau = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->n_eff = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->mean = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->std = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->mcse = (double *)ppd_calloc(al, (size_t)D, sizeof(double));
    ch->cov = (double *)ppd_calloc(al, (size_t)D * D, sizeof(double));
    if (!pos || !prop || !lp || !nacc || !nind || !rngs || !terr || !ch->chain || !ch->logp || !ch->acc_walker || !ch->tau ||
        !ch->n_eff || !ch->mean || !ch->std || !ch->mcse || !ch->cov) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "mcmc: cannot allocate a %ld x %d x %d chain", ch->n_kept, W, D);
        goto fail;
    }
    memcpy(pos, md.init, sizeof(double) * (size_t)W * D);
    for (k = 0; k < W; k++) ppd_rng_seed(&rngs[k], md.seed, (uint64_t)k);
    /* initial log densities */
    PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 1) if (nt > 1))
    for (k = 0; k < W; k++) {
        int tid = PPD__THREAD_ID();
        void *u = md.user_per_thread ? md.user_per_thread[tid] : md.user;
        ppd__mcmc_eval(&md, u, pos + (size_t)k * D, &lp[k], &terr[k]);
    }
    for (k = 0; k < W; k++) {
        if (terr[k].status != PPD_OK) { st = ppd_err_set(err, terr[k].status, "mcmc: walker %d start: %s", k, terr[k].msg); goto fail; }
        if (!(lp[k] > -(double)INFINITY)) {
            st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "mcmc: walker %d starts where log p = -inf (outside the support)", k);
            goto fail;
        }
    }
    ch->n_evals = W;
    total = md.n_burn + md.n_steps;
    half = W / 2;
    for (step = 0; step < total; step++) {
        for (t = 0; t < 2; t++) {
            int lo = t * half, other = (1 - t) * half;
            /* proposals first (serial per walker stream; cheap) */
            PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 1) if (nt > 1))
            for (k = lo; k < lo + half; k++) {
                int tid = PPD__THREAD_ID(), jj;
                void *u = md.user_per_thread ? md.user_per_thread[tid] : md.user;
                ppd_rng *r = &rngs[k];
                double *y = prop + (size_t)k * D, lnew = -INFINITY, lacc, lhast = 0.0;
                int indep = md.p_indep > 0.0 && ppd_rng_uniform(r) < md.p_indep;
                if (indep) {   /* y ~ q; log Hastings ratio log q(x) - log q(y) */
                    double lqy = 0.0, lqx = 0.0;
                    ppd_status qs = md.q_sample(md.q_user, r, y, D, &lqy);
                    if (qs == PPD_OK) qs = md.q_log_prob(md.q_user, pos + (size_t)k * D, D, &lqx);
                    if (qs != PPD_OK && terr[k].status == PPD_OK) ppd_err_set(&terr[k], qs, "mcmc: the independence proposal returned %s", ppd_status_str(qs));
                    else if (!(lqy > -(double)INFINITY) || !isfinite(lqy) || isnan(lqx))
                        ppd_err_set(&terr[k], PPD_ERR_NOT_FINITE, "mcmc: log q = %g at the proposal, %g at the walker", lqy, lqx);
                    lhast = lqx - lqy;   /* lqx = -inf: the walker sits where q = 0, never left by this kernel */
                    if (step >= md.n_burn) nind[2 * k]++;
                } else {
                    int pj = other + (int)ppd_rng_below(r, (uint64_t)half);
                    double uu = ppd_rng_uniform(r), zz = ((md.a - 1.0) * uu + 1.0);
                    zz = zz * zz / md.a;
                    for (jj = 0; jj < D; jj++)
                        y[jj] = pos[(size_t)pj * D + jj] + zz * (pos[(size_t)k * D + jj] - pos[(size_t)pj * D + jj]);
                    lhast = (double)(D - 1) * log(zz);
                }
                lacc = log(ppd_rng_uniform(r));
                if (terr[k].status == PPD_OK && ppd__mcmc_eval(&md, u, y, &lnew, &terr[k]) == PPD_OK &&
                    lnew > -(double)INFINITY && lhast + lnew - lp[k] > lacc) {
                    memcpy(pos + (size_t)k * D, y, sizeof(double) * (size_t)D);
                    lp[k] = lnew;
                    if (step >= md.n_burn) { nacc[k]++; if (indep) nind[2 * k + 1]++; }
                }
            }
            for (k = lo; k < lo + half; k++)
                if (terr[k].status != PPD_OK) {
                    st = ppd_err_set(err, terr[k].status, "mcmc: step %ld walker %d: %s", step, k, terr[k].msg);
                    goto fail;
                }
        }
        ch->n_evals += W;
        if (step >= md.n_burn && (step - md.n_burn) % md.thin == md.thin - 1 && kept < ch->n_kept) {
            memcpy(ch->chain + (size_t)kept * W * D, pos, sizeof(double) * (size_t)W * D);
            memcpy(ch->logp + (size_t)kept * W, lp, sizeof(double) * (size_t)W);
            kept++;
        }
        if (md.logger.progress && ((step + 1) % 10 == 0 || step + 1 == total)) {
            long a = 0, done = step + 1 - md.n_burn;
            for (k = 0; k < W; k++) a += nacc[k];
            ppd_log_progress(&md.logger, "mcmc", step + 1, total, "%s acceptance %.3f",
                             step < md.n_burn ? "burn-in" : "sampling",
                             done > 0 ? (double)a / ((double)done * W) : 0.0);
        }
    }
    /* summaries */
    {
        double acc = 0.0, n = (double)ch->n_kept * W;
        size_t r, nrow = (size_t)ch->n_kept * W;
        int i2;
        long ni = 0, na = 0;
        for (k = 0; k < W; k++) { ch->acc_walker[k] = (double)nacc[k] / (double)md.n_steps; acc += ch->acc_walker[k]; }
        ch->acceptance = acc / W;
        for (k = 0; k < W; k++) { ni += nind[2 * k]; na += nind[2 * k + 1]; }
        ch->n_indep = ni;
        ch->acceptance_indep = ni > 0 ? (double)na / (double)ni : (double)NAN;
        for (r = 0; r < nrow; r++) for (j = 0; j < D; j++) ch->mean[j] += ch->chain[r * D + j];
        for (j = 0; j < D; j++) ch->mean[j] /= n;
        for (r = 0; r < nrow; r++)
            for (j = 0; j < D; j++)
                for (i2 = 0; i2 <= j; i2++)
                    ch->cov[j * D + i2] += (ch->chain[r * D + j] - ch->mean[j]) * (ch->chain[r * D + i2] - ch->mean[i2]);
        for (j = 0; j < D; j++)
            for (i2 = 0; i2 <= j; i2++) { ch->cov[j * D + i2] /= (n - 1.0); ch->cov[i2 * D + j] = ch->cov[j * D + i2]; }
        ch->tau_max = 0.0;
        ch->converged = 1;
        for (j = 0; j < D; j++) {
            ppd_err e2;
            double tj;
            ch->std[j] = sqrt(ch->cov[j * D + j]);
            if (ppd_mcmc_autocorr_time(ch->chain, ch->n_kept, W, D, j, md.window_c, &tj, al, &e2) != PPD_OK) {
                if (e2.status == PPD_ERR_OUT_OF_MEMORY) { st = ppd_err_set(err, e2.status, "%s", e2.msg); goto fail; }
                tj = NAN;       /* a stuck (constant) walker: infinite tau */
            }
            ch->tau[j] = tj * md.thin;
            if (!(tj > 0.0) || !isfinite(tj)) { ch->converged = 0; ch->n_eff[j] = 0; ch->mcse[j] = NAN; ch->tau_max = INFINITY; continue; }
            if (ch->tau[j] < (double)md.thin) ch->tau[j] = (double)md.thin;   /* thinned: no finer than one row */
            ch->n_eff[j] = (double)W * (double)md.n_steps / ch->tau[j];
            ch->mcse[j] = ch->std[j] / sqrt(ch->n_eff[j]);
            if (ch->tau[j] > ch->tau_max) ch->tau_max = ch->tau[j];
        }
        if (!((double)md.n_steps >= md.tau_factor * ch->tau_max)) ch->converged = 0;
    }
    ppd_free(al, pos); ppd_free(al, prop); ppd_free(al, lp); ppd_free(al, nacc); ppd_free(al, nind); ppd_free(al, rngs); ppd_free(al, terr);
    ppd_err_clear(err);
    return PPD_OK;
fail:
    ppd_free(al, pos); ppd_free(al, prop); ppd_free(al, lp); ppd_free(al, nacc); ppd_free(al, nind); ppd_free(al, rngs); ppd_free(al, terr);
    ppd_mcmc_free(ch);
    return st;
}

/* ---- >>sbc / c2st: classifier two-sample test ---------------------------- */

/* Forward pass of the C2ST MLP on rows X (n, d): logits (n) in *z.
   params [W1 (H,d) | b1 (H) | W2 (H,H) | b2 (H) | W3 (1,H) | b3 (1)]. */
static ppd_status ppd__c2st_forward(ppd_ad_tape *tp, float *p, float *g, float *X, int n, int d, int H,
                                    ppd_tensor **z) {
    ppd_tensor *x, *w1, *b1, *w2, *b2, *w3, *b3, *h1, *a1, *h2, *a2;
    int sx[2], sw1[2], sh[1], sw2[2], sw3[2], s1[1];
    float *o = p;
    sx[0] = n; sx[1] = d; sw1[0] = H; sw1[1] = d; sh[0] = H; sw2[0] = H; sw2[1] = H; sw3[0] = 1; sw3[1] = H; s1[0] = 1;
#define PPD__C2ST_G(off) (g ? g + (off) : NULL)
    ppd_ad_leaf(tp, X, NULL, 2, sx, &x);
    ppd_ad_leaf(tp, o, PPD__C2ST_G(0), 2, sw1, &w1);
    ppd_ad_leaf(tp, o + H * d, PPD__C2ST_G(H * d), 1, sh, &b1);
    ppd_ad_leaf(tp, o + H * d + H, PPD__C2ST_G(H * d + H), 2, sw2, &w2);
    ppd_ad_leaf(tp, o + H * d + H + H * H, PPD__C2ST_G(H * d + H + H * H), 1, sh, &b2);
    ppd_ad_leaf(tp, o + H * d + 2 * H + H * H, PPD__C2ST_G(H * d + 2 * H + H * H), 2, sw3, &w3);
    ppd_ad_leaf(tp, o + H * d + 3 * H + H * H, PPD__C2ST_G(H * d + 3 * H + H * H), 1, s1, &b3);
#undef PPD__C2ST_G
    ppd_ad_linear(tp, x, w1, b1, &h1);
    ppd_ad_relu(tp, h1, &a1);
    ppd_ad_linear(tp, a1, w2, b2, &h2);
    ppd_ad_relu(tp, h2, &a2);
    return ppd_ad_linear(tp, a2, w3, b3, z);
}

/* Long because: k-fold cross-validation of one small MLP classifier on the
   tape, with sklearn's defaults spelled out in place (z-scoring by the
   reference set, Glorot init, Adam, the tol/patience stopping rule, chunked
   no-grad evaluation of the test fold); the fold loop shares the tape, the
   weights and the Adam moments across folds so nothing is reallocated. */
PPD_API ppd_status ppd_c2st(const float *a, long na, const float *b, long nb, int d, const ppd_c2st_desc *desc,
                            double *acc, double *fold_acc, ppd_err *err) {
    ppd_c2st_desc cd;
    const ppd_allocator *al;
    long n, i;
    int H, K, f, j, np;
    float *X = NULL, *Y = NULL, *p = NULL, *g = NULL, *m = NULL, *v = NULL, *bx = NULL, *by = NULL;
    int *perm = NULL, *tr = NULL;
    double *mu = NULL, *sd = NULL, total = 0.0;
    ppd_ad_tape tp;
    ppd_ad_desc ad;
    ppd_rng rng;
    ppd_status st = PPD_OK;
    memset(&tp, 0, sizeof tp);
    if (!a || !b || !acc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "c2st: NULL argument");
    if (desc) cd = *desc; else memset(&cd, 0, sizeof cd);
    al = &cd.allocator;
    if (cd.n_folds == 0) cd.n_folds = 5;
    if (cd.n_hidden == 0) cd.n_hidden = 10 * d;
    if (cd.max_epochs == 0) cd.max_epochs = 1000;
    if (cd.batch == 0) cd.batch = 200;
    if (cd.lr == 0.0f) cd.lr = 1e-3f;
    if (cd.tol == 0.0) cd.tol = 1e-4;
    if (cd.patience == 0) cd.patience = 10;
    if (cd.n_threads == 0) cd.n_threads = 1;
    K = cd.n_folds; H = cd.n_hidden;
    if (d < 1 || d > 10000 || K < 2 || K > 100 || H < 1 || H > 4096 || cd.max_epochs < 1 || cd.batch < 1 ||
        !(cd.lr > 0.0f) || !(cd.tol >= 0.0) || cd.patience < 1 || cd.n_threads < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "c2st: want d >= 1 (%d), 2 <= n_folds <= 100 (%d), n_hidden 1..4096 (%d), max_epochs, batch, "
                           "patience >= 1, lr > 0", d, K, H);
    if (na < K || nb < K || na > 100000000L || nb > 100000000L)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "c2st: samples of %ld and %ld rows; want at least n_folds = %d each",
                           na, nb, K);
    for (i = 0; i < na * d; i++)
        if (!isfinite(a[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "c2st: sample a row %ld column %d is %g",
                                                i / d, (int)(i % d), (double)a[i]);
    for (i = 0; i < nb * d; i++)
        if (!isfinite(b[i])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "c2st: sample b row %ld column %d is %g",
                                                i / d, (int)(i % d), (double)b[i]);
    n = na + nb;
    np = H * d + H + H * H + H + H + 1;
    X = (float *)ppd_malloc(al, sizeof(float) * (size_t)n * d);
    Y = (float *)ppd_malloc(al, sizeof(float) * (size_t)n);
    perm = (int *)ppd_malloc(al, sizeof(int) * (size_t)n);
    tr = (int *)ppd_malloc(al, sizeof(int) * (size_t)n);
    p = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    g = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    m = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    v = (float *)ppd_malloc(al, sizeof(float) * (size_t)np);
    bx = (float *)ppd_malloc(al, sizeof(float) * (size_t)(cd.batch > 1024 ? cd.batch : 1024) * d);
    by = (float *)ppd_malloc(al, sizeof(float) * (size_t)cd.batch);
    mu = (double *)ppd_calloc(al, (size_t)d, sizeof(double));
    sd = (double *)ppd_calloc(al, (size_t)d, sizeof(double));
    if (!X || !Y || !perm || !tr || !p || !g || !m || !v || !bx || !by || !mu || !sd) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "c2st: %ld rows x %d", n, d);
        goto done;
    }
    /* z-score by sample a (the reference), as the sbi benchmark does */
    for (j = 0; j < d; j++) {
        double s = 0.0, s2 = 0.0;
        for (i = 0; i < na; i++) s += (double)a[i * d + j];
        s /= (double)na;
        for (i = 0; i < na; i++) s2 += ((double)a[i * d + j] - s) * ((double)a[i * d + j] - s);
        mu[j] = cd.no_zscore ? 0.0 : s;
        sd[j] = cd.no_zscore ? 1.0 : sqrt(s2 / (double)(na > 1 ? na - 1 : 1));
        if (!(sd[j] > 0.0)) sd[j] = 1.0;    /* a constant column: centred only */
    }
    for (i = 0; i < n; i++) {
        const float *src = i < na ? a + i * d : b + (i - na) * d;
        for (j = 0; j < d; j++) X[i * d + j] = (float)(((double)src[j] - mu[j]) / sd[j]);
        Y[i] = i < na ? 0.0f : 1.0f;
        perm[i] = (int)i;
    }
    ppd_rng_seed(&rng, cd.seed, 0);
    ppd_rng_shuffle(&rng, perm, (size_t)n);
    memset(&ad, 0, sizeof ad);
    ad.n_threads = cd.n_threads;
    ad.arena_bytes = (size_t)(cd.batch > 1024 ? cd.batch : 1024) * (size_t)(d + 4 * H + 8) * sizeof(float) * 6 +
                     ((size_t)np * sizeof(float)) * 2 + ((size_t)1 << 20);
    ad.allocator = cd.allocator;
    if (ppd_ad_tape_create(&tp, &ad) != PPD_OK) { st = ppd_err_set(err, tp.err.status, "c2st: %s", tp.err.msg); goto done; }
    for (f = 0; f < K; f++) {
        long t0 = n * f / K, t1 = n * (f + 1) / K, ntr = 0, correct = 0, bstart;
        int epoch, stall = 0;
        double best = INFINITY;
        ppd_adam opt;
        ppd_adam_desc od;
        ppd_rng fr;
        ppd_rng_seed(&fr, cd.seed, 1000 + (uint64_t)f);
        for (i = 0; i < n; i++) if (i < t0 || i >= t1) tr[ntr++] = perm[i];
        /* Glorot-uniform weights, zero biases (sklearn's MLP initialisation) */
        {
            int off = 0, L, fan[3][2];
            fan[0][0] = d; fan[0][1] = H; fan[1][0] = H; fan[1][1] = H; fan[2][0] = H; fan[2][1] = 1;
            for (L = 0; L < 3; L++) {
                int nw = fan[L][0] * fan[L][1], q;
                double bound = sqrt(6.0 / (double)(fan[L][0] + fan[L][1]));
                for (q = 0; q < nw; q++) p[off + q] = (float)((2.0 * ppd_rng_uniform(&fr) - 1.0) * bound);
                off += nw;
                for (q = 0; q < fan[L][1]; q++) p[off + q] = 0.0f;
                off += fan[L][1];
            }
        }
        memset(&od, 0, sizeof od);
        od.lr = cd.lr;
        if (ppd_adam_init(&opt, &od, (size_t)np, m, v) != PPD_OK) { st = ppd_err_set(err, opt.err.status, "c2st: %s", opt.err.msg); goto done; }
        for (epoch = 0; epoch < cd.max_epochs; epoch++) {
            double loss_sum = 0.0;
            ppd_rng_shuffle(&fr, tr, (size_t)ntr);
            for (bstart = 0; bstart < ntr; bstart += cd.batch) {
                int bn = (int)(ntr - bstart < cd.batch ? ntr - bstart : cd.batch), q, sb[2];
                ppd_tensor *z, *sp, *yt, *zy, *l, *loss;
                for (q = 0; q < bn; q++) {
                    memcpy(bx + (size_t)q * d, X + (size_t)tr[bstart + q] * d, sizeof(float) * (size_t)d);
                    by[q] = Y[tr[bstart + q]];
                }
                ppd_ad_tape_reset(&tp);
                memset(g, 0, sizeof(float) * (size_t)np);
                sb[0] = bn; sb[1] = 1;
                ppd__c2st_forward(&tp, p, g, bx, bn, d, H, &z);
                /* logistic loss with logits: softplus(z) - y z */
                ppd_ad_softplus(&tp, z, &sp);
                ppd_ad_leaf(&tp, by, NULL, 2, sb, &yt);
                ppd_ad_mul(&tp, z, yt, &zy);
                ppd_ad_sub(&tp, sp, zy, &l);
                ppd_ad_mean(&tp, l, &loss);
                if (ppd_ad_backward(&tp, loss) != PPD_OK) {
                    st = ppd_err_set(err, tp.err.status, "c2st: fold %d epoch %d: %s", f, epoch, tp.err.msg); goto done;
                }
                loss_sum += (double)loss->data[0] * bn;
                if (ppd_adam_step(&opt, p, g, cd.lr, opt.d.beta1) != PPD_OK) {
                    st = ppd_err_set(err, opt.err.status, "c2st: fold %d epoch %d: %s", f, epoch, opt.err.msg); goto done;
                }
            }
            loss_sum /= (double)ntr;
            /* sklearn's stopping rule: no improvement by tol for patience epochs */
            if (loss_sum > best - cd.tol) { if (++stall >= cd.patience) break; }
            else stall = 0;
            if (loss_sum < best) best = loss_sum;
        }
        /* test fold, no grad, in chunks */
        ppd_ad_set_no_grad(&tp, 1);
        for (bstart = t0; bstart < t1; bstart += 1024) {
            int bn = (int)(t1 - bstart < 1024 ? t1 - bstart : 1024), q;
            ppd_tensor *z;
            for (q = 0; q < bn; q++) memcpy(bx + (size_t)q * d, X + (size_t)perm[bstart + q] * d, sizeof(float) * (size_t)d);
            ppd_ad_tape_reset(&tp);
            if (ppd__c2st_forward(&tp, p, NULL, bx, bn, d, H, &z) != PPD_OK) {
                st = ppd_err_set(err, tp.err.status, "c2st: fold %d predict: %s", f, tp.err.msg); goto done;
            }
            for (q = 0; q < bn; q++) correct += ((z->data[q] > 0.0f) == (Y[perm[bstart + q]] > 0.5f));
        }
        ppd_ad_set_no_grad(&tp, 0);
        if (fold_acc) fold_acc[f] = (double)correct / (double)(t1 - t0);
        total += (double)correct / (double)(t1 - t0);
        ppd_log_progress(&cd.logger, "c2st", f + 1, K, "fold %d: %d epochs, accuracy %.4f", f, epoch,
                         (double)correct / (double)(t1 - t0));
    }
    *acc = total / K;
    ppd_err_clear(err);
done:
    ppd_ad_tape_destroy(&tp);
    ppd_free(al, X); ppd_free(al, Y); ppd_free(al, perm); ppd_free(al, tr); ppd_free(al, p); ppd_free(al, g);
    ppd_free(al, m); ppd_free(al, v); ppd_free(al, bx); ppd_free(al, by); ppd_free(al, mu); ppd_free(al, sd);
    return st;
}

PPD_API ppd_status ppd_spec_log_post(void *user, const double *theta, int d, double *lp, ppd_err *err) {
    ppd_spec_post *sp = (ppd_spec_post *)user;
    double lpr, chi2 = 0.0;
    ppd_err e2;
    int L, k;
    if (!sp || !sp->model || !sp->work || !sp->x || !sp->xs || !lp || d != PPD_NPARAM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_log_post: NULL field or d = %d != %d", d, PPD_NPARAM);
    if (!sp->sigma && !(sp->sigma0 > 0.0 && isfinite(sp->sigma0)))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_log_post: sigma0 = %g must be > 0", sp->sigma0);
    sp->n_calls++;
    *lp = -INFINITY;
    for (k = 0; k < d; k++) {
        if (isnan(theta[k])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_log_post: theta[%d] is NaN", k);
        if ((sp->lo && theta[k] < sp->lo[k]) || (sp->hi && theta[k] > sp->hi[k])) return PPD_OK;
    }
    if (ppd_prior_log_prob(theta, &lpr, &e2) != PPD_OK || !(lpr > -(double)INFINITY)) return PPD_OK;
    if (ppd_simulate(sp->model, theta, sp->xs, sp->work, NULL, &e2) != PPD_OK) { sp->n_fail++; return PPD_OK; }
    L = ppd_model_nx(sp->model);
    for (k = 0; k < L; k++) {
        double s = sp->sigma ? sp->sigma[k] : sp->sigma0, r = ((double)sp->x[k] - (double)sp->xs[k]) / s;
        chi2 += r * r;
    }
    if (!isfinite(chi2)) { sp->n_fail++; return PPD_OK; }
    *lp = lpr - 0.5 * chi2;
    return PPD_OK;
}

PPD_API ppd_status ppd_spec_model_from_meta(const char *meta, ppd_model *m, double *lo, double *hi, ppd_err *err) {
    double b[2][PPD_NPARAM], vg[2];
    const char *key[2] = { "lo", "hi" };
    int n, j, q, nv;
    ppd_status st;
    if (!meta || !m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_model_from_meta: NULL argument");
    if (!strstr(meta, "\"ppdsbi-dataset\"")) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: not a ppdsbi dataset meta.json");
    if (strstr(meta, "\"observation\":"))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: the dataset has an observation model (LSF, pixel grid, nuisances): "
                           "the exact posterior here covers the built-in simulator on its own grid (d = %d)", PPD_NPARAM);
    if ((st = ppd_model_from_meta_json(meta, m, err)) != PPD_OK) return st;
    for (q = 0; q < 2; q++) {
        if ((st = ppd_io_json_nums(meta, key[q], b[q], PPD_NPARAM, &n, err)) != PPD_OK) return st;
        if (n != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: needs %d \"%s\" bounds, has %d", PPD_NPARAM, key[q], n);
    }
    for (j = 0; j < PPD_NPARAM; j++)
        if (!(b[1][j] > b[0][j]) || !isfinite(b[0][j]) || !isfinite(b[1][j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: bound %d (%s) has hi %g <= lo %g", j, ppd_param(j)->name, b[1][j], b[0][j]);
    if ((st = ppd_io_json_nums(meta, "velocity_kms", vg, 2, &nv, err)) != PPD_OK) return st;
    if (nv >= 0) {   /* the rebuilt grid must be the dataset's */
        int L = ppd_model_nx(m);
        if (nv != L || nv < 2 || fabs(vg[0] - ppd_model_vbin(m, 0)) > 1e-4 || fabs(vg[1] - ppd_model_vbin(m, 1)) > 1e-4)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta: velocity grid (%d bins from %g) does not match the rebuilt model "
                               "(%d from %g)", nv, nv > 0 ? vg[0] : 0.0, L, ppd_model_vbin(m, 0));
    }
    if (lo) memcpy(lo, b[0], sizeof b[0]);
    if (hi) memcpy(hi, b[1], sizeof b[1]);
    return PPD_OK;
}

PPD_API ppd_status ppd_spec_mcmc(ppd_mcmc *ch, const ppd_model *m, const float *x, const double *sigma, const double *lo,
                                 const double *hi, const ppd_spec_mcmc_desc *desc, ppd_spec_mcmc_info *info, ppd_err *err) {
    ppd_spec_mcmc_desc d;
    ppd_spec_mcmc_info inf;
    ppd_mcmc_desc md;
    ppd_sim_work *works = NULL;
    ppd_spec_post *sps = NULL;
    void **users = NULL;
    double *init = NULL, *cand = NULL, *cand_lp = NULL, width[PPD_NPARAM];
    float *xs = NULL;
    int L, k, j, nt, nw = 0;
    long i, best = -1;
    ppd_status st = PPD_OK;
    if (!ch || !m || !x || !sigma || !desc) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: NULL argument");
    memset(ch, 0, sizeof *ch);
    memset(&inf, 0, sizeof inf);
    inf.start_draw = -1;
    d = *desc;
    if (d.n_walkers == 0) d.n_walkers = 36;
    if (d.n_steps == 0) d.n_steps = 2000;
    if (d.n_burn == 0) d.n_burn = d.n_steps / 2;
    if (d.thin == 0) d.thin = 1;
    if (d.init_draws == 0) d.init_draws = 1000;
    if (d.n_threads == 0) d.n_threads = 1;
    if (d.n_walkers < 2 * PPD_NPARAM || d.n_walkers % 2 || d.n_walkers > 10000 || d.n_steps < 2 || d.n_steps > 10000000L ||
        d.n_burn < -1 || d.n_burn > 10000000L || d.thin < 1 || d.n_steps / d.thin < 2 || d.init_draws < 1 ||
        d.init_draws > 10000000L || d.n_threads < 1 || d.n_threads > 256)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: want walkers even 18..10000 (%d), n_steps 2..1e7 (%ld), n_burn "
                           "-1..1e7 (%ld), thin >= 1 with n_steps/thin >= 2 (%d), init_draws 1..1e7 (%ld), threads 1..256 (%d)",
                           d.n_walkers, d.n_steps, d.n_burn, d.thin, d.init_draws, d.n_threads);
    L = ppd_model_nx(m);
    for (k = 0; k < L; k++) {
        if (!isfinite(x[k])) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_mcmc: x bin %d is %g, not finite", k, (double)x[k]);
        if (!(sigma[k] > 0) || !isfinite(sigma[k]))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "spec_mcmc: bin %d has noise sd %g; want finite > 0", k, sigma[k]);
    }
    for (j = 0; j < PPD_NPARAM; j++) {
        width[j] = lo && hi ? hi[j] - lo[j] : ppd_param(j)->hi - ppd_param(j)->lo;
        if (!(width[j] > 0) || !isfinite(width[j]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_mcmc: box %d (%s) has hi <= lo", j, ppd_param(j)->name);
    }
    nt = d.n_threads;
    works = (ppd_sim_work *)ppd_calloc(NULL, (size_t)nt, sizeof *works);
    sps = (ppd_spec_post *)ppd_calloc(NULL, (size_t)nt, sizeof *sps);
    users = (void **)ppd_calloc(NULL, (size_t)nt, sizeof *users);
    xs = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)L * nt);
    init = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.n_walkers * PPD_NPARAM);
    cand = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.init_draws * PPD_NPARAM);
    cand_lp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d.init_draws);
    if (!works || !sps || !users || !xs || !init || !cand || !cand_lp) {
        st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "spec_mcmc: %ld start draws, %d walkers", d.init_draws, d.n_walkers);
        goto done;
    }
    for (nw = 0; nw < nt; nw++) {
        if ((st = ppd_sim_work_create(&works[nw], m, err)) != PPD_OK) goto done;
        sps[nw].model = m; sps[nw].work = &works[nw]; sps[nw].x = x; sps[nw].sigma = sigma;
        sps[nw].lo = lo; sps[nw].hi = hi; sps[nw].xs = xs + (size_t)nw * L;
        users[nw] = &sps[nw];
    }
    /* 1. the start: the best of init_draws prior draws (one stream per draw) */
    PPD__OMP(omp parallel for num_threads(nt) schedule(dynamic, 4) if (nt > 1))
    for (i = 0; i < d.init_draws; i++) {
        int tid = PPD__THREAD_ID();
        ppd_rng r;
        ppd_err e2;
        ppd_rng_seed(&r, d.seed, 1000000000ULL + (uint64_t)i);
        ppd_prior_sample(&r, cand + i * PPD_NPARAM);
        if (ppd_spec_log_post(&sps[tid], cand + i * PPD_NPARAM, PPD_NPARAM, &cand_lp[i], &e2) != PPD_OK) cand_lp[i] = -INFINITY;
        if (tid == 0 && i % 16 == 0) ppd_log_progress(&d.logger, "mcmc start", i, d.init_draws, "");
    }
    ppd_log_progress(&d.logger, "mcmc start", d.init_draws, d.init_draws, "");
    for (i = 0; i < d.init_draws; i++) if (cand_lp[i] > -(double)INFINITY && (best < 0 || cand_lp[i] > cand_lp[best])) best = i;
    if (best < 0) {
        st = ppd_err_set(err, PPD_ERR_NO_SOLUTION, "spec_mcmc: none of %ld prior draws gives a spectrum (all outside the box or no "
                         "solution)", d.init_draws);
        goto done;
    }
    inf.start_draw = best;
    inf.start_logp = cand_lp[best];
    {   /* 2. the walkers: a small ball around it */
        ppd_rng r;
        ppd_rng_seed(&r, d.seed, 2000000000ULL);
        for (k = 0; k < d.n_walkers; k++) {
            int tries = 0;
            double lpk = -INFINITY;
            ppd_err e2;
            double *w = init + (size_t)k * PPD_NPARAM;
            do {
                for (j = 0; j < PPD_NPARAM; j++) w[j] = cand[best * PPD_NPARAM + j] + 1e-3 * width[j] * ppd_rng_normal(&r);
                if (ppd_spec_log_post(&sps[0], w, PPD_NPARAM, &lpk, &e2) != PPD_OK) lpk = -INFINITY;
            } while (!(lpk > -(double)INFINITY) && ++tries < 100);
            if (!(lpk > -(double)INFINITY)) memcpy(w, cand + best * PPD_NPARAM, sizeof(double) * PPD_NPARAM);
        }
    }
    /* 3. the chain */
    memset(&md, 0, sizeof md);
    md.d = PPD_NPARAM; md.n_walkers = d.n_walkers; md.n_steps = d.n_steps; md.n_burn = d.n_burn; md.thin = d.thin;
    md.init = init; md.logp = ppd_spec_log_post; md.user_per_thread = users; md.n_threads = nt;
    md.seed = d.seed; md.logger = d.logger;
    st = ppd_mcmc_run(ch, &md, err);
done:
    for (k = 0; k < nw; k++) { inf.n_calls += sps[k].n_calls; inf.n_fail += sps[k].n_fail; ppd_sim_work_destroy(&works[k]); }
    if (info) *info = inf;
    ppd_free(NULL, works); ppd_free(NULL, sps); ppd_free(NULL, users); ppd_free(NULL, xs);
    ppd_free(NULL, init); ppd_free(NULL, cand); ppd_free(NULL, cand_lp);
    return st;
}
