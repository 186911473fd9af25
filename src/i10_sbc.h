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
    if (x <= 0.0) return x == 0.0 ? 1.0 : NAN;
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

PPD_API void ppd_sbc_free(ppd_sbc *s) {
    const ppd_allocator *a;
    if (!s) return;
    a = &s->allocator;
    ppd__sbc_free_summaries(s);
    ppd_free(a, s->levels); ppd_free(a, s->box_lo); ppd_free(a, s->box_hi);
    ppd_free(a, s->ranks); ppd_free(a, s->pit); ppd_free(a, s->truth); ppd_free(a, s->dap);
    ppd_free(a, s->hpd_f); ppd_free(a, s->tarp_f);
    memset(s, 0, sizeof *s);
}

PPD_API ppd_status ppd_sbc_init(ppd_sbc *s, const ppd_sbc_desc *desc, int D, int N, ppd_err *err) {
    ppd_sbc_desc d;
    int i;
    if (!s) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: s is NULL");
    memset(s, 0, sizeof *s);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    if (D < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: D=%d, want >= 1", D);
    if (N < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: N=%d samples, want >= 1", N);
    if (d.n_bins < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: n_bins=%d, want >= 0", d.n_bins);
    if (d.n_tarp < 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: n_tarp=%d, want >= 0", d.n_tarp);
    if (d.levels && d.n_levels < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: levels given with n_levels=%d", d.n_levels);
    if (d.levels)
        for (i = 0; i < d.n_levels; i++)
            if (!(d.levels[i] > 0.0 && d.levels[i] < 1.0))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: levels[%d]=%g, want in (0,1)",
                                   i, d.levels[i]);
    if ((d.box_lo == NULL) != (d.box_hi == NULL))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: give both box_lo and box_hi or neither");
    if (d.box_lo)
        for (i = 0; i < D; i++)
            if (!(d.box_hi[i] > d.box_lo[i]) || !isfinite(d.box_lo[i]) || !isfinite(d.box_hi[i]))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sbc_init: box[%d] = [%g, %g], want lo < hi",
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
    ppd_sbc_free(s);
    return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sbc_init: out of memory");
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
    *ecp = m ? (double)c / (double)m : NAN;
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
