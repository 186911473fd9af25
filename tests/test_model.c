/* Tests of >>model: parameter table, prior, forward model, batch driver. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>

static void theta_mid(double *th) {
    /* a typical, emitting parameter set (model coordinates) */
    th[0] = log10(0.2); th[1] = 7.0; th[2] = 45.0; th[3] = log10(0.06); th[4] = 0.0;
    th[5] = 31.5; th[6] = 41.5; th[7] = 30.3; th[8] = 30.0;
}

static void test_param_table(pt *t) {
    int i;
    double th[PPD_NPARAM], ph[PPD_NPARAM];
    for (i = 0; i < PPD_NPARAM; i++) {
        const ppd_param_info *p = ppd_param(i);
        PT_CHECK(t, p != NULL && p->name && p->unit && p->scale && p->lo < p->hi);
    }
    PT_CHECK(t, ppd_param(9) == NULL && ppd_param(-1) == NULL);
    PT_CHECK(t, !strcmp(ppd_param(0)->name, "v_A") && !strcmp(ppd_param(8)->name, "inc"));
    PT_NEAR(t, ppd_param(2)->lo, 20.0, 0, 0); PT_NEAR(t, ppd_param(2)->hi, 70.0, 0, 0);
    theta_mid(th);
    ppd_param_physical(th, ph);
    PT_NEAR(t, ph[0], 0.2, 1e-12, 0); PT_NEAR(t, ph[6], 10.0 * 3.16227766e40, 1e-8, 0); PT_NEAR(t, ph[8], 30.0, 0, 0);
    /* c_s box = 5000..10000 K at mu = 1.27 */
    PT_NEAR(t, 1.27 * PPD_LINE_MH * pow(ppd_param(1)->lo * 1e5, 2) / PPD_LINE_KB, 5000.0, 1e-9, 0);
    PT_NEAR(t, 1.27 * PPD_LINE_MH * pow(ppd_param(1)->hi * 1e5, 2) / PPD_LINE_KB, 10000.0, 1e-9, 0);
}

/* empirical prior fractions vs the integrated log density, per coordinate */
static void test_prior(pt *t) {
    int n = pt_quick ? 4000 : 40000, i, k, j;
    double th[PPD_NPARAM], ref[PPD_NPARAM], lp, lpref;
    ppd_rng r;
    ppd_err e;
    long below[PPD_NPARAM];
    memset(below, 0, sizeof below);
    ppd_rng_seed(&r, 11, 0);
    theta_mid(ref);
    for (i = 0; i < n; i++) {
        PT_OK(t, ppd_prior_sample(&r, th));
        for (k = 0; k < PPD_NPARAM; k++) {
            const ppd_param_info *p = ppd_param(k);
            if (!(th[k] >= p->lo && th[k] <= p->hi)) { PT_CHECK(t, 0); break; }
            if (th[k] < ref[k]) below[k]++;
        }
        if (i < 200) { PT_OK(t, ppd_prior_log_prob(th, &lp, NULL)); PT_CHECK(t, isfinite(lp)); }
    }
    PT_OK(t, ppd_prior_log_prob(ref, &lpref, NULL));
    /* marginal k: integrate exp(lp) over theta_k with the others at ref (independent
       components -> the fraction below ref[k] is the ratio of two integrals) */
    for (k = 0; k < PPD_NPARAM; k++) {
        const ppd_param_info *p = ppd_param(k);
        int m = 20000;
        double tot = 0, lo = 0, h = (p->hi - p->lo) / m, frac, se;
        for (j = 0; j < m; j++) {
            double v = p->lo + (j + 0.5) * h, q;
            memcpy(th, ref, sizeof th);
            th[k] = v;
            ppd_prior_log_prob(th, &lp, NULL);
            q = exp(lp - lpref) * h;
            tot += q;
            if (v < ref[k]) lo += q;
        }
        frac = (double)below[k] / n;
        se = sqrt(frac * (1 - frac) / n) + 1e-4;
        PT_NEAR(t, frac, lo / tot, 0.0, 5.0 * se + 2.0 * h);
    }
    {   /* normalisation: with independent components, the integral over theta_k (others
           at ref) is exp(lpref) / p_k(ref_k); the product of the p_k must be exp(lpref) */
        double lsum = 0;
        for (k = 0; k < PPD_NPARAM; k++) {
            const ppd_param_info *p = ppd_param(k);
            int m = 20000;
            double tot = 0, h = (p->hi - p->lo) / m;
            for (j = 0; j < m; j++) {
                memcpy(th, ref, sizeof th);
                th[k] = p->lo + (j + 0.5) * h;
                ppd_prior_log_prob(th, &lp, NULL);
                tot += exp(lp - lpref) * h;
            }
            lsum += -log(tot);   /* log p_k(ref_k) */
        }
        PT_NEAR(t, lsum, lpref, 0.0, 1e-5);
    }
    /* support checks */
    memcpy(th, ref, sizeof th);
    th[2] = 75.0;
    PT_EQ_STATUS(t, ppd_prior_log_prob(th, &lp, &e), PPD_ERR_OUT_OF_PRIOR);
    PT_CHECK(t, isinf(lp) && lp < 0 && strstr(e.msg, "theta_B") != NULL);
    th[2] = NAN;
    PT_EQ_STATUS(t, ppd_prior_log_prob(th, &lp, &e), PPD_ERR_INVALID_ARG);
}

static void test_simulate_basic(pt *t) {
    ppd_model m;
    ppd_sim_work w;
    ppd_sim_info info;
    ppd_spec_stats st;
    ppd_err e;
    double th[PPD_NPARAM];
    float *x;
    int nb, k, okall = 1;
    PT_OK(t, ppd_model_init(&m, NULL, NULL));
    PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
    nb = ppd_model_nx(&m);
    PT_CHECK(t, nb == 4000);
    x = (float *)malloc(sizeof(float) * (size_t)nb);
    theta_mid(th);
    PT_OK(t, ppd_simulate(&m, th, x, &w, &info, &e));
    for (k = 0; k < nb; k++) if (!isfinite(x[k]) || x[k] < 1.0f - 1e-6f) okall = 0;
    PT_CHECK(t, okall);
    PT_CHECK(t, info.L6300 > 1e-7 && info.L6300 < 1e-3);
    PT_OK(t, ppd_spec_stats_compute(&m, x, &st, NULL));
    PT_MSG(t, "mid theta: L6300 %.3g L_sun, 5577/6300 %.3f, EW %.3f A, FWHM %.1f, centroid %.2f km/s, %d peaks, lost %.1e",
           info.L6300, info.L5577 / info.L6300, info.EW, st.fwhm, st.centroid, st.n_peaks, info.lost);
    PT_CHECK(t, st.centroid < 0.0);   /* outflow, far side occulted */
    /* outside the support */
    th[3] = 1.0;
    PT_EQ_STATUS(t, ppd_simulate(&m, th, x, &w, &info, &e), PPD_ERR_OUT_OF_PRIOR);
    PT_CHECK(t, strstr(e.msg, "R_in") != NULL);
    {   /* a workspace made for another grid is refused, not overrun */
        ppd_model m2;
        ppd_model_desc md2;
        memset(&md2, 0, sizeof md2);
        md2.line.n_bins = 8000;
        PT_OK(t, ppd_model_init(&m2, &md2, NULL));
        theta_mid(th);
        PT_EQ_STATUS(t, ppd_simulate(&m2, th, x, &w, &info, &e), PPD_ERR_INVALID_ARG);
    }
    /* no allocation in the hot path: the wind's arrays fit the arena */
    PT_CHECK(t, w.arena_fallbacks == 0);
    free(x);
    ppd_sim_work_destroy(&w);
}

/* spec_stats on an exact Gaussian: FWHM = 2 sqrt(2 ln 2) sigma */
static void test_spec_stats(pt *t) {
    ppd_model m;
    ppd_model_desc md;
    float *x;
    ppd_spec_stats st;
    int k, nb;
    memset(&md, 0, sizeof md);
    md.norm = PPD_NORM_AREA;
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    nb = ppd_model_nx(&m);
    x = (float *)malloc(sizeof(float) * (size_t)nb);
    for (k = 0; k < nb; k++) { double v = ppd_model_vbin(&m, k) + 5.0; x[k] = (float)exp(-0.5 * v * v / 100.0); }
    PT_OK(t, ppd_spec_stats_compute(&m, x, &st, NULL));
    PT_NEAR(t, st.fwhm, 2.0 * sqrt(2.0 * log(2.0)) * 10.0, 1e-3, 0.0);
    PT_NEAR(t, st.centroid, -5.0, 0.0, 1e-3);
    PT_CHECK(t, st.n_peaks == 1 && !st.double_peaked);
    for (k = 0; k < nb; k++) {
        double v = ppd_model_vbin(&m, k), a = v - 40, b = v + 40;
        x[k] = (float)(exp(-0.5 * a * a / 100.0) + exp(-0.5 * b * b / 100.0));
    }
    PT_OK(t, ppd_spec_stats_compute(&m, x, &st, NULL));
    PT_CHECK(t, st.n_peaks == 2 && st.double_peaked);
    free(x);
}

/* every prior draw: finite spectrum or a named failure */
static void test_prior_draws_finite(pt *t) {
    ppd_model m;
    ppd_sim_work w;
    ppd_err e;
    int n = pt_quick ? 20 : 300, i, k, nok = 0, nbad = 0;
    long by[PPD_STATUS_COUNT];
    float *x;
    memset(by, 0, sizeof by);
    PT_OK(t, ppd_model_init(&m, NULL, NULL));
    PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
    x = (float *)malloc(sizeof(float) * 4000);
    for (i = 0; i < n; i++) {
        ppd_rng r;
        double th[PPD_NPARAM];
        ppd_status s;
        ppd_rng_seed(&r, 5, (uint64_t)i);
        ppd_prior_sample(&r, th);
        ppd_err_clear(&e);
        s = ppd_simulate(&m, th, x, &w, NULL, &e);
        if (s == PPD_OK) {
            for (k = 0; k < 4000; k++) if (!isfinite(x[k])) { nbad++; break; }
            nok++;
        } else {
            by[s]++;
            if (!(s == PPD_ERR_NO_SOLUTION || s == PPD_ERR_NO_CONVERGE) || e.msg[0] == 0) nbad++;
        }
    }
    PT_MSG(t, "%d draws: %d ok, %ld no solution (wind or no emission), %ld no converge, %d unnamed/non-finite",
           n, nok, by[PPD_ERR_NO_SOLUTION], by[PPD_ERR_NO_CONVERGE], nbad);
    PT_CHECK(t, nbad == 0);
    PT_CHECK(t, nok > n / 2);
    free(x);
    ppd_sim_work_destroy(&w);
}

/* all 512 corners of the prior box: finite spectrum or a named failure */
static void test_box_corners(pt *t) {
    ppd_model m;
    ppd_sim_work w;
    ppd_err e;
    float *x = (float *)malloc(sizeof(float) * 4000);
    int c, k, nok = 0, nf = 0, nbad = 0, step = pt_quick ? 7 : 1;
    double th[PPD_NPARAM];
    PT_OK(t, ppd_model_init(&m, NULL, NULL));
    PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
    for (c = 0; c < 512; c += step) {
        ppd_status s;
        for (k = 0; k < PPD_NPARAM; k++) th[k] = ((c >> k) & 1) ? ppd_param(k)->hi : ppd_param(k)->lo;
        ppd_err_clear(&e);
        s = ppd_simulate(&m, th, x, &w, NULL, &e);
        if (s == PPD_OK) { for (k = 0; k < 4000; k++) if (!isfinite(x[k])) { nbad++; break; } nok++; }
        else { nf++; if ((s != PPD_ERR_NO_SOLUTION && s != PPD_ERR_NO_CONVERGE) || !e.msg[0]) nbad++; }
    }
    PT_MSG(t, "box corners: %d ok, %d named failures, %d bad", nok, nf, nbad);
    PT_CHECK(t, nbad == 0 && nok > 0);
    PT_CHECK(t, w.arena_fallbacks == 0);
    free(x);
    ppd_sim_work_destroy(&w);
}

/* each of the 9 parameters changes the spectrum (L_stell only through the continuum) */
static void test_every_parameter_matters(pt *t) {
    ppd_model mc, ml;
    ppd_model_desc md;
    ppd_sim_work wc, wl;
    float *x0, *x1, *y0, *y1;
    double th[PPD_NPARAM], alt[PPD_NPARAM];
    int k, j, nb;
    const double shift[PPD_NPARAM] = { 0.3, 0.6, 10.0, 0.3, 0.5, 1.5, 1.5, 1.0, 25.0 };
    memset(&md, 0, sizeof md);
    PT_OK(t, ppd_model_init(&mc, &md, NULL));
    md.norm = PPD_NORM_LUMINOSITY;
    PT_OK(t, ppd_model_init(&ml, &md, NULL));
    PT_OK(t, ppd_sim_work_create(&wc, &mc, NULL));
    PT_OK(t, ppd_sim_work_create(&wl, &ml, NULL));
    nb = ppd_model_nx(&mc);
    x0 = (float *)malloc(sizeof(float) * 4 * (size_t)nb);
    x1 = x0 + nb; y0 = x1 + nb; y1 = y0 + nb;
    theta_mid(th);
    PT_OK(t, ppd_simulate(&mc, th, x0, &wc, NULL, NULL));
    PT_OK(t, ppd_simulate(&ml, th, y0, &wl, NULL, NULL));
    for (k = 0; k < PPD_NPARAM; k++) {
        double dmax = 0, peak = 0, dl = 0, lpk = 0;
        /* the ionising luminosities matter most where the other electron sources are
           weak: probe L_FUV and L_EUV with a faint X-ray source (L_X = 1e28.2) */
        theta_mid(th);
        if (k == 5 || k == 6) { th[7] = 28.2; th[k] -= 0.5; }
        PT_OK(t, ppd_simulate(&mc, th, x0, &wc, NULL, NULL));
        PT_OK(t, ppd_simulate(&ml, th, y0, &wl, NULL, NULL));
        memcpy(alt, th, sizeof alt);
        alt[k] += shift[k];
        PT_OK(t, ppd_simulate(&mc, alt, x1, &wc, NULL, NULL));
        PT_OK(t, ppd_simulate(&ml, alt, y1, &wl, NULL, NULL));
        for (j = 0; j < nb; j++) {
            if (fabs(x1[j] - x0[j]) > dmax) dmax = fabs(x1[j] - x0[j]);
            if ((double)x0[j] - 1.0 > peak) peak = (double)x0[j] - 1.0;
            if (fabs(y1[j] - y0[j]) > dl) dl = fabs(y1[j] - y0[j]);
            if ((double)y0[j] > lpk) lpk = y0[j];
        }
        PT_MSG(t, "%-8s +%-5g: max |dx| / line peak = %.3g (continuum norm), %.3g (luminosity norm)",
               ppd_param(k)->name, shift[k], dmax / peak, dl / lpk);
        /* L_FUV and L_EUV act weakly (see the >>model header): > 1e-3 of the line peak,
           i.e. 1e4 times the float32 resolution of the spectrum; the others > 1% */
        PT_CHECK(t, dmax > (k == 5 || k == 6 ? 1e-3 : 1e-2) * peak);
        if (k == 4) PT_CHECK(t, dl == 0.0);   /* L_stell: inert in luminosity units by construction */
        else PT_CHECK(t, dl > (k == 5 || k == 6 ? 1e-3 : 1e-2) * lpk);
    }
    free(x0);
    ppd_sim_work_destroy(&wc);
    ppd_sim_work_destroy(&wl);
}

/* determinism: 1 vs 2 threads, sharded = unsharded */
static void test_determinism(pt *t) {
    ppd_model m;
    ppd_model_desc md;
    ppd_batch_info i1, i2;
    long n = pt_quick ? 6 : 16;
    float *ta, *xa, *tb, *xb;
    int nb;
    memset(&md, 0, sizeof md);
    md.line.n_bins = 1000;
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    nb = ppd_model_nx(&m);
    ta = (float *)malloc(sizeof(float) * (size_t)n * 9);
    tb = (float *)malloc(sizeof(float) * (size_t)n * 9);
    xa = (float *)malloc(sizeof(float) * (size_t)n * (size_t)nb);
    xb = (float *)malloc(sizeof(float) * (size_t)n * (size_t)nb);
    PT_OK(t, ppd_simulate_dataset(&m, 42, 0, n, 1, ta, xa, &i1, NULL, NULL));
    PT_OK(t, ppd_simulate_dataset(&m, 42, 0, n, 2, tb, xb, &i2, NULL, NULL));
    PT_CHECK(t, !memcmp(ta, tb, sizeof(float) * (size_t)n * 9));
    PT_CHECK(t, !memcmp(xa, xb, sizeof(float) * (size_t)n * (size_t)nb));
    PT_CHECK(t, i1.n_redraws == i2.n_redraws && i1.n_rows == n);
    /* shards [0, n/2) + [n/2, n) */
    memset(tb, 0, sizeof(float) * (size_t)n * 9);
    memset(xb, 0, sizeof(float) * (size_t)n * (size_t)nb);
    PT_OK(t, ppd_simulate_dataset(&m, 42, 0, n / 2, 2, tb, xb, NULL, NULL, NULL));
    PT_OK(t, ppd_simulate_dataset(&m, 42, n / 2, n, 1, tb + (n / 2) * 9, xb + (size_t)(n / 2) * (size_t)nb, NULL, NULL, NULL));
    PT_CHECK(t, !memcmp(ta, tb, sizeof(float) * (size_t)n * 9));
    PT_CHECK(t, !memcmp(xa, xb, sizeof(float) * (size_t)n * (size_t)nb));
    PT_MSG(t, "%ld rows, %ld redraws", n, i1.n_redraws);
    free(ta); free(tb); free(xa); free(xb);
}

/* a user simulator and prior through the same driver; failures are redrawn and counted */
static ppd_status toy_prior(void *user, ppd_rng *rng, double *th, int d) {
    int i;
    (void)user;
    for (i = 0; i < d; i++) th[i] = ppd_rng_uniform(rng);
    return PPD_OK;
}
static ppd_status toy_sim(void *user, const double *th, int d, float *x, int l, ppd_rng *rng, ppd_err *err) {
    int k;
    (void)user; (void)d;
    if (th[0] < 0.3) return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "toy: theta0 = %g < 0.3", th[0]);
    if (th[0] < 0.35) { x[0] = NAN; return PPD_OK; }   /* non-finite output: must be caught */
    for (k = 0; k < l; k++) x[k] = (float)(th[1] * k + 0.01 * ppd_rng_normal(rng));
    return PPD_OK;
}
static void test_batch_user_sim(pt *t) {
    ppd_batch_desc bd;
    ppd_batch_info info;
    float th[200 * 2], x[200 * 5];
    int i, ok = 1;
    memset(&bd, 0, sizeof bd);
    bd.sim = toy_sim; bd.prior = toy_prior; bd.d = 2; bd.l = 5; bd.seed = 3; bd.i0 = 100; bd.i1 = 300; bd.n_threads = 2;
    PT_OK(t, ppd_simulate_batch(&bd, th, x, &info, NULL));
    for (i = 0; i < 200; i++) if (!(th[2 * i] >= 0.35f) || !isfinite(x[5 * i])) ok = 0;
    PT_CHECK(t, ok);
    PT_CHECK(t, info.by_status[PPD_ERR_NO_SOLUTION] > 20 && info.nonfinite > 0);
    PT_CHECK(t, info.n_redraws == info.by_status[PPD_ERR_NO_SOLUTION] + info.nonfinite);
    PT_MSG(t, "toy: %ld redraws (%ld failed, %ld non-finite)", info.n_redraws, info.by_status[PPD_ERR_NO_SOLUTION], info.nonfinite);
    /* a simulator that always fails: named error, no hang */
    bd.max_redraws = 5; bd.i0 = 0; bd.i1 = 3;
    bd.prior = NULL; bd.d = 9;
    {
        ppd_err e;
        float th9[27];
        PT_EQ_STATUS(t, ppd_simulate_batch(&bd, th9, x, &info, &e), PPD_ERR_NO_SOLUTION);
        PT_CHECK(t, strstr(e.msg, "row 0") != NULL);
    }
}

static void test_meta_json(pt *t) {
    ppd_model m;
    ppd_batch_info info;
    char *buf = (char *)malloc(200000);
    memset(&info, 0, sizeof info);
    info.by_status[PPD_ERR_NO_SOLUTION] = 7;
    PT_OK(t, ppd_model_init(&m, NULL, NULL));
    PT_OK(t, ppd_model_meta_json(&m, 9, 100, 7, &info, "  \"shard\": [0, 1]", buf, 200000, NULL));
    PT_CHECK(t, strstr(buf, "\"names\": [\"v_A\", \"c_s\", \"theta_B\"") != NULL);
    PT_CHECK(t, strstr(buf, "\"n_redraws\": 7") != NULL && strstr(buf, "\"no physical solution\": 7") != NULL);
    PT_CHECK(t, strstr(buf, "\"shard\": [0, 1]") != NULL && strstr(buf, "\"velocity_kms\"") != NULL);
    PT_EQ_STATUS(t, ppd_model_meta_json(&m, 9, 100, 7, &info, NULL, buf, 100, NULL), PPD_ERR_INVALID_ARG);
    free(buf);
}


/* copy of meta text src with the value of "physics"."key" replaced by val (text up to the next ',' or '}') */
static int meta_set(const char *src, char *dst, size_t cap, const char *key, const char *val) {
    char pat[64];
    const char *p, *q;
    snprintf(pat, sizeof pat, "\"%s\": ", key);
    if (!(p = strstr(src, "\"physics\"")) || !(p = strstr(p, pat))) return 0;   /* the "physics" object's key */
    p += strlen(pat);
    q = p + strcspn(p, ",}");
    if ((size_t)(p - src) + strlen(val) + strlen(q) + 1 > cap) return 0;
    memcpy(dst, src, (size_t)(p - src));
    strcpy(dst + (p - src), val);
    strcat(dst, q);
    return 1;
}

/* meta.json holds every forward-model constant: rebuilding reproduces the
   model exactly (same meta text, bitwise-identical spectra), and datasets
   without the constants or from other physics are refused */
static void test_meta_rebuild(pt *t) {
    ppd_model m, m2;
    ppd_model_desc md;
    ppd_sim_work w, w2;
    char *b1 = (char *)malloc(200000), *b2 = (char *)malloc(200000), *p;
    double th[PPD_NPARAM] = { -0.5, 6.8, 45.0, -1.0, 0.0, 31.5, 41.5, 30.3, 40.0 };
    static float x1[800], x2[800];
    ppd_err e;
    int law, k, same = 1;
    for (law = 1; law <= 2; law++) {
        memset(&md, 0, sizeof md);
        md.temp_law = (ppd_temp_law)law;
        md.line.n_bins = 800; md.line.n_rays = 24; md.line.n_r = 40; md.line.v_max = 200.0;
        md.n_ref = 2.5e9; md.q = 0.4; md.T_floor = 3100.0; md.line.f_dust = 0.3; md.line.E_euv_exc = 2.0;
        md.line.flow_work = law == 2 ? PPD_FLOW_WORK_NONE : PPD_FLOW_WORK_ISOTHERMAL;
        md.line.xray_h_au = law == 2 ? 0.03 : 0.0;
        md.line.fs_escape = law == 2;
        md.norm = PPD_NORM_LUMINOSITY;
        PT_OK(t, ppd_model_init(&m, &md, NULL));
        PT_OK(t, ppd_model_meta_json(&m, 1, 10, 0, NULL, NULL, b1, 200000, NULL));
        PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e));
        PT_OK(t, ppd_model_meta_json(&m2, 1, 10, 0, NULL, NULL, b2, 200000, NULL));
        PT_CHECK(t, strcmp(b1, b2) == 0);
        PT_CHECK(t, m2.d.temp_law == md.temp_law && m2.d.n_ref == 2.5e9 && m2.d.line.n_rays == 24 && m2.d.norm == PPD_NORM_LUMINOSITY);
        PT_CHECK(t, m2.d.line.flow_work == md.line.flow_work);
        PT_CHECK(t, m2.d.line.xray_h_au == md.line.xray_h_au);
        PT_CHECK(t, m2.d.line.fs_escape == md.line.fs_escape);
        PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
        PT_OK(t, ppd_sim_work_create(&w2, &m2, NULL));
        PT_OK(t, ppd_simulate(&m, th, x1, &w, NULL, NULL));
        PT_OK(t, ppd_simulate(&m2, th, x2, &w2, NULL, NULL));
        for (k = 0; k < 800; k++) if (memcmp(&x1[k], &x2[k], sizeof(float))) same = 0;
        PT_CHECK(t, same);
        ppd_sim_work_destroy(&w); ppd_sim_work_destroy(&w2);
    }
    /* refusals */
    p = strstr(b1, "\"E_euv_exc\"");
    PT_CHECK(t, p != NULL);
    if (p) { p[1] = 'X'; PT_EQ_STATUS(t, ppd_model_from_meta_json(b1, &m2, &e), PPD_ERR_INVALID_ARG); PT_CHECK(t, strstr(e.msg, "E_euv_exc") != NULL); p[1] = 'E'; }
    p = strstr(b1, "\"flow_work\"");
    PT_CHECK(t, p != NULL);
    if (p) {   /* absent (a dataset from before the key): LOCAL, what those builds ran; present but not a number: refused */
        char *q = strchr(p + 11, ':'), keep;
        p[1] = 'X';
        if (PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e))) PT_CHECK(t, m2.d.line.flow_work == PPD_FLOW_WORK_LOCAL);
        p[1] = 'f';
        if (q) {
            keep = q[2]; q[2] = 'x';
            PT_EQ_STATUS(t, ppd_model_from_meta_json(b1, &m2, &e), PPD_ERR_INVALID_ARG);
            PT_CHECK(t, strstr(e.msg, "flow_work") != NULL);
            q[2] = keep;
        }
    }
    p = strstr(b1, "\"xray_h_au\"");
    PT_CHECK(t, p != NULL);
    if (p) {   /* absent: X-rays from the star (0), what builds without the key ran */
        p[1] = 'X';
        if (PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e))) PT_CHECK(t, m2.d.line.xray_h_au == 0.0);
        p[1] = 'x';
        if (PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e))) PT_CHECK(t, m2.d.line.xray_h_au == 0.03);
    }
    p = strstr(b1, "\"fs_escape\"");
    PT_CHECK(t, p != NULL);
    if (p) {   /* absent: thin lines (0), what builds without the key ran */
        p[1] = 'X';
        if (PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e))) PT_CHECK(t, m2.d.line.fs_escape == 0);
        p[1] = 'f';
        if (PT_OK(t, ppd_model_from_meta_json(b1, &m2, &e))) PT_CHECK(t, m2.d.line.fs_escape == 1);
    }
    {   /* malformed or wrong-type values of the switches are refused, never truncated or defaulted */
        static const char *const bad[][2] = {
            { "fs_escape", "1.5" }, { "fs_escape", "1e300" }, { "fs_escape", "\"1\"" }, { "fs_escape", "true" },
            { "fs_escape", "2" }, { "fs_escape", "-1" }, { "flow_work", "0.5" }, { "n_rays", "24.5" },
            { "xray_h_au", "-0.05" }, { "xray_h_au", "nan" }, { "xray_h_au", "\"0.05\"" }, { "xray_h_au", "2" } };
        int j;
        for (j = 0; j < (int)(sizeof bad / sizeof bad[0]); j++) {
            if (!PT_CHECK(t, meta_set(b1, b2, 200000, bad[j][0], bad[j][1]))) continue;
            PT_EQ_STATUS(t, ppd_model_from_meta_json(b2, &m2, &e), PPD_ERR_INVALID_ARG);
            PT_MSG(t, "%s = %s: %s", bad[j][0], bad[j][1], e.msg);
        }
        if (PT_CHECK(t, meta_set(b1, b2, 200000, "fs_escape", "1.0")))   /* integral spellings are fine */
            if (PT_OK(t, ppd_model_from_meta_json(b2, &m2, &e))) PT_CHECK(t, m2.d.line.fs_escape == 1);
    }
    p = strstr(b1, PPD_MODEL_PHYSICS_ID);
    if (p) { p[0] = 'q'; PT_EQ_STATUS(t, ppd_model_from_meta_json(b1, &m2, &e), PPD_ERR_INVALID_ARG); PT_CHECK(t, strstr(e.msg, "physics_id") != NULL); p[0] = 'p'; }
    PT_OK(t, ppd_model_from_meta_json(b1, &m2, NULL));
    p = strstr(b1, "\"physics\"");
    if (p) { p[1] = 'Q'; PT_EQ_STATUS(t, ppd_model_from_meta_json(b1, &m2, &e), PPD_ERR_INVALID_ARG); PT_CHECK(t, strstr(e.msg, "no \"physics\"") != NULL); }
    free(b1); free(b2);
}

/* the temperature-law switch: the prescribed law keeps its calibration
   (T in [T_floor T_ref/7500, T_max]); the thermal balance makes L_6300 follow
   the X-ray and FUV heating (+1.5 dex each from the prior centre raises it) */
static void test_temp_law(pt *t) {
    ppd_model m;
    ppd_model_desc md;
    ppd_sim_work w;
    ppd_sim_info inf, i2;
    double th[PPD_NPARAM] = { -0.5, 6.8, 45.0, -0.9, 0.0, 31.5, 41.5, 30.3, 40.0 }, Tref, th2[PPD_NPARAM];
    static float x[4000];
    int k;
    memset(&md, 0, sizeof md);
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    PT_CHECK(t, m.d.temp_law == PPD_MODEL_TEMP_LAW && m.d.n_ref == (PPD_MODEL_TEMP_LAW == PPD_TEMP_BALANCE ? PPD_MODEL_NREF_BALANCE : PPD_MODEL_NREF));
    md.temp_law = PPD_TEMP_BALANCE;
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    PT_CHECK(t, m.d.n_ref == PPD_MODEL_NREF_BALANCE);
    md.temp_law = PPD_TEMP_PRESCRIBED;
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    PT_CHECK(t, m.d.n_ref == PPD_MODEL_NREF);
    PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
    PT_OK(t, ppd_simulate(&m, th, x, &w, &inf, NULL));
    Tref = 1.27 * PPD_LINE_MH * 6.8e5 * 6.8e5 / PPD_LINE_KB;
    PT_CHECK(t, inf.lum_T >= PPD_MODEL_TFLOOR * Tref / PPD_MODEL_TFLOOR_TREF - 1e-6 && inf.lum_T <= PPD_MODEL_TMAX);
    PT_CHECK(t, inf.n_teval == 0);
    ppd_sim_work_destroy(&w);
    md.temp_law = PPD_TEMP_BALANCE;
    PT_OK(t, ppd_model_init(&m, &md, NULL));
    PT_OK(t, ppd_sim_work_create(&w, &m, NULL));
    PT_OK(t, ppd_simulate(&m, th, x, &w, &inf, NULL));
    PT_CHECK(t, inf.n_tcell > 100 && inf.n_teval >= inf.n_tcell);
    /* the budget: every solved cell has heat = cool to 0.2% (cells pinned at
       the table ends aside), its 6300 term is the emitted L_6300 (same
       populations), and X-ray heating cannot exceed the absorbed X-ray power */
    {
        const ppd_thermal_rates *b = &inf.budget;
        double hsum = b->h_xray + b->h_euv + b->h_pe + b->h_comp;
        double csum = b->c_oi + b->c_cii + b->c_lya + b->c_rec + b->c_cion + b->c_ff + b->c_adiab;
        PT_MSG(t, "budget erg/s: heat %.3g (X %.2f EUV %.2f PE %.2f comp %.2f), cool %.3g (OI %.2f CII %.2f adiab %.2f), 6300 %.3g",
               b->heat, b->h_xray / b->heat, b->h_euv / b->heat, b->h_pe / b->heat, b->h_comp / b->heat, b->cool,
               b->c_oi / b->cool, b->c_cii / b->cool, b->c_adiab / b->cool, b->c_oi6300);
        PT_NEAR(t, hsum, b->heat, 1e-9, 0.0);
        PT_NEAR(t, csum, b->cool, 1e-9, 0.0);
        PT_NEAR(t, b->heat, b->cool, 0.02, 0.0);
        PT_NEAR(t, b->c_oi6300, inf.L6300 * PPD_LINE_LSUN, 1e-3, 0.0);
        PT_CHECK(t, b->h_xray > 0 && b->h_xray <= inf.xray_absorbed * (1.0 + 1e-12));
    }
    for (k = 0; k < 2; k++) {
        memcpy(th2, th, sizeof th);
        th2[k ? 5 : 7] += 1.5;
        PT_OK(t, ppd_simulate(&m, th2, x, &w, &i2, NULL));
        PT_MSG(t, "%s +1.5 dex: L_6300 x %.2f", k ? "L_FUV" : "L_Xray", i2.L6300 / inf.L6300);
        PT_CHECK(t, i2.L6300 > 1.5 * inf.L6300);
    }
    /* flow_work: removing the P dV sink (none) warms the gas, supplying the
       isothermal wind's work sits in between; their budgets show it */
    {
        ppd_model m3;
        ppd_sim_work w3;
        ppd_sim_info i3[2];
        int f;
        for (f = 0; f < 2; f++) {
            md.line.flow_work = f ? PPD_FLOW_WORK_NONE : PPD_FLOW_WORK_ISOTHERMAL;
            PT_OK(t, ppd_model_init(&m3, &md, NULL));
            PT_OK(t, ppd_sim_work_create(&w3, &m3, NULL));
            PT_OK(t, ppd_simulate(&m3, th, x, &w3, &i3[f], NULL));
            ppd_sim_work_destroy(&w3);
        }
        md.line.flow_work = PPD_FLOW_WORK_LOCAL;
        PT_MSG(t, "flow work local / isothermal / none: L_6300 %.3g / %.3g / %.3g L_sun, P dV %.3g / %.3g / 0 erg/s",
               inf.L6300, i3[0].L6300, i3[1].L6300, inf.budget.c_adiab, i3[0].budget.c_adiab);
        PT_CHECK(t, i3[1].budget.c_adiab == 0.0 && i3[1].budget.h_comp == 0.0);
        PT_CHECK(t, i3[0].budget.h_comp > 0.0);
        PT_CHECK(t, i3[1].L6300 > inf.L6300 && i3[0].L6300 > inf.L6300);
    }
    /* wind mass-loss rate: linear in n_ref (launch flux) */
    md.n_ref = 2.0 * PPD_MODEL_NREF_BALANCE;
    {
        ppd_model m2;
        ppd_sim_work w2;
        PT_OK(t, ppd_model_init(&m2, &md, NULL));
        PT_OK(t, ppd_sim_work_create(&w2, &m2, NULL));
        PT_OK(t, ppd_simulate(&m2, th, x, &w2, &i2, NULL));
        PT_NEAR(t, i2.mdot, 2.0 * inf.mdot, 1e-12, 0.0);
        PT_MSG(t, "Mdot %.3g M_sun/yr at n_ref %g (R_in %.3f au)", inf.mdot, PPD_MODEL_NREF_BALANCE, pow(10.0, th[3]));
        PT_CHECK(t, inf.mdot > 1e-11 && inf.mdot < 1e-6);
        ppd_sim_work_destroy(&w2);
    }
    md.temp_law = (ppd_temp_law)7;
    PT_EQ_STATUS(t, ppd_model_init(&m, &md, NULL), PPD_ERR_INVALID_ARG);
    ppd_sim_work_destroy(&w);
}

const pt_case pt_suite_model[] = {
    { "param_table", test_param_table },
    { "prior", test_prior },
    { "simulate_basic", test_simulate_basic },
    { "spec_stats", test_spec_stats },
    { "prior_draws_finite", test_prior_draws_finite },
    { "box_corners", test_box_corners },
    { "every_parameter_matters", test_every_parameter_matters },
    { "determinism", test_determinism },
    { "batch_user_sim", test_batch_user_sim },
    { "meta_json", test_meta_json },
    { "meta_rebuild", test_meta_rebuild },
    { "temp_law", test_temp_law },
    { 0, 0 }
};
