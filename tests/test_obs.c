/* Tests of >>obs: observation model, wavelength conversions, rebinning, the
   text reader, the reduction of an observed spectrum (injection round trip)
   and the `ppdsbi observe` / `ppdsbi ppc` command lines on bad input. */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200809L
#endif
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>
#include <stdio.h>
#if !defined(_WIN32)
#include <unistd.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <dirent.h>
#define OBS_POSIX 1
#endif

static void obs_theta_mid(double *th) {
    th[0] = log10(0.2); th[1] = 7.0; th[2] = 45.0; th[3] = log10(0.06); th[4] = 0.0;
    th[5] = 31.5; th[6] = 41.5; th[7] = 30.3; th[8] = 30.0;
}

/* NIST: [O I] 6300.304 A air = 6302.046 A vacuum; round trip exact to 1e-9 A */
static void test_air_vacuum(pt *t) {
    double lv = ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR), l;
    PT_NEAR(t, lv, 6302.046, 0, 2e-3);
    for (l = 3000.0; l < 10000.0; l += 777.7) PT_NEAR(t, ppd_obs_vac_to_air(ppd_obs_air_to_vac(l)), l, 0, 1e-9);
    /* Morton 2000 Table: n - 1 at 5000 A vacuum = 2.7896e-4 (eq. 8 evaluated by hand: s^2 = 4) */
    PT_NEAR(t, 5000.0 / ppd_obs_vac_to_air(5000.0) - 1.0,
            8.34254e-5 + 2.406147e-2 / 126.0 + 1.5998e-4 / 34.9, 1e-12, 0);
    /* relativistic Doppler: lam = lam0 sqrt((1+b)/(1-b)) */
    {
        double b = 100.0 / PPD_LINE_CLIGHT_KMS, lam = 6302.0 * sqrt((1 + b) / (1 - b));
        PT_NEAR(t, ppd_obs_doppler(lam, 6302.0), 100.0, 1e-12, 0);
    }
}

static void test_rebin(pt *t) {
    /* a linear function, bins of 0.3 onto bins of 1.0: the mean over a bin is exact;
       integrals are conserved; variance of a mean of k equal bins is var/k */
    double ei[41], vi[40], var[40], eo[11], vo[10], varo[10];
    unsigned char bi[40], bo[10];
    int i;
    ppd_err e;
    for (i = 0; i <= 40; i++) ei[i] = -1.0 + 0.3 * i;
    for (i = 0; i < 40; i++) { double c = 0.5 * (ei[i] + ei[i + 1]); vi[i] = 2.0 + 3.0 * c; var[i] = 0.09; bi[i] = 0; }
    /* aligned: 3 input bins per output bin -> the mean of 3 samples of a line = its centre value, var / 3 */
    for (i = 0; i <= 10; i++) eo[i] = -1.0 + 0.9 * i;
    PT_OK(t, ppd_obs_rebin(ei, vi, var, bi, 40, eo, 10, vo, varo, bo, &e));
    for (i = 0; i < 10; i++) {
        PT_NEAR(t, vo[i], 2.0 + 3.0 * (-1.0 + 0.9 * i + 0.45), 1e-12, 1e-12);
        PT_NEAR(t, varo[i], 0.03, 1e-12, 0);
        PT_CHECK(t, bo[i] == 0);
    }
    /* unaligned: the integral of the step function over [0.5, 10.5] (midpoint sums, 1e5 points) */
    for (i = 0; i <= 10; i++) eo[i] = 0.5 + 1.0 * i;
    PT_OK(t, ppd_obs_rebin(ei, vi, var, bi, 40, eo, 10, vo, varo, bo, &e));
    {
        double want = 0.0, got = 0.0;
        int q;
        for (q = 0; q < 100000; q++) {
            double v = 0.5 + (q + 0.5) * 1e-4;
            want += vi[(int)floor((v + 1.0) / 0.3)] * 1e-4;
        }
        for (i = 0; i < 10; i++) {
            got += vo[i];
            PT_CHECK(t, bo[i] == 0);
            /* overlaps (a, 0.3, 0.3, b), a + b = 0.4, or (a, 0.3, 0.3, 0.3, b), a + b = 0.1: sum w^2 in [0.26, 0.28] */
            PT_CHECK(t, varo[i] >= 0.09 * 0.26 - 1e-12 && varo[i] <= 0.09 * 0.28 + 1e-12);
        }
        PT_NEAR(t, got, want, 1e-6, 0);
    }
    /* a bad input bin poisons exactly the output bins it overlaps; beyond the input: bad */
    bi[10] = 1;   /* [2.0, 2.3) -> output bin [1.5, 2.5) = index 1 */
    eo[10] = 11.7;
    PT_OK(t, ppd_obs_rebin(ei, vi, var, bi, 40, eo, 10, vo, varo, bo, &e));
    PT_CHECK(t, bo[0] == 0 && bo[1] == 1 && bo[2] == 0 && bo[9] == 1);
    /* non-increasing edges -> error */
    ei[5] = ei[4];
    PT_EQ_STATUS(t, ppd_obs_rebin(ei, vi, NULL, NULL, 40, eo, 10, vo, NULL, NULL, &e), PPD_ERR_INVALID_ARG);
}

static void test_reader(pt *t) {
    const char *ok = "# comment\n\n6299.0, 1.0, 0.1\n6299.1 2.0 0.2 # tail\n6299.2\t3.0,0.3\r\n6299.3 nan 0.1\n"
                     "6299.4 5 0.1\n6299.5 6 0.1\n6299.6 7 0.1\n6299.7 8 0.1\n";
    ppd_obs_spectrum sp;
    ppd_err e;
    PT_OK(t, ppd_obs_read_text(ok, strlen(ok), 3, &sp, &e));
    PT_CHECK(t, sp.n == 8 && sp.n_cols == 3 && sp.has_err);
    PT_NEAR(t, sp.wave[2], 6299.2, 0, 1e-12); PT_NEAR(t, sp.flux[2], 3.0, 0, 0); PT_NEAR(t, sp.err[2], 0.3, 0, 1e-15);
    PT_CHECK(t, isnan(sp.flux[3]));
    ppd_obs_spectrum_free(&sp);
    PT_OK(t, ppd_obs_read_text(ok, strlen(ok), 0, &sp, &e));
    PT_CHECK(t, !sp.has_err);
    ppd_obs_spectrum_free(&sp);
    {
        static const char *bad[] = {
            "6299.0 1.0\n6299.1 x\n6299.2 1\n6299.3 1\n6299.4 1\n6299.5 1\n6299.6 1\n6299.7 1\n",   /* non-numeric */
            "6299.0 1.0\n6299.1 1 2\n6299.2 1\n6299.3 1\n6299.4 1\n6299.5 1\n6299.6 1\n6299.7 1\n", /* column count */
            "6299.0\n6299.1\n6299.2\n6299.3\n6299.4\n6299.5\n6299.6\n6299.7\n",                       /* one column */
            "6299.0 1\n6299.1 1\n",                                                                     /* too few rows */
            "6299.0 1.0\n6299.1 1\n6299.2 1\n6299.3 1\n6299.4 1\n6299.5 1\n6299.6 1\n6299.7 1e\n",   /* malformed */
        };
        size_t c;
        for (c = 0; c < sizeof bad / sizeof bad[0]; c++) {
            PT_EQ_STATUS(t, ppd_obs_read_text(bad[c], strlen(bad[c]), 0, &sp, &e), PPD_ERR_FORMAT);
            PT_CHECK(t, e.msg[0] != 0 && sp.wave == NULL);
        }
        /* error column beyond the file's columns */
        PT_EQ_STATUS(t, ppd_obs_read_text(ok, strlen(ok), 4, &sp, &e), PPD_ERR_FORMAT);
        PT_EQ_STATUS(t, ppd_obs_read_text(ok, strlen(ok), 2, &sp, &e), PPD_ERR_INVALID_ARG);
    }
}

/* second moment of (y - 1) on a uniform grid */
static void obs_moments(const float *y, int n, double v0, double dv, double *mean, double *var) {
    double s0 = 0, s1 = 0, s2 = 0;
    int k;
    for (k = 0; k < n; k++) {
        double v = v0 + (k + 0.5) * dv, f = (double)y[k] - 1.0;
        s0 += f; s1 += f * v; s2 += f * v * v;
    }
    *mean = s1 / s0;
    *var = s2 / s0 - *mean * *mean;
}

static void test_forward(pt *t) {
    /* LSF: a Gaussian adds sigma^2 (+ h^2/12 of the bin-integrated kernel) to the
       line's variance; dv_sys shifts the centroid by itself; veiling scales the
       line by 1/(1+r); cont/slope multiply; noise has sigma 1/SNR. */
    ppd_model_desc md;
    ppd_obs_desc od;
    ppd_obs_model om0, om;
    ppd_obs_work w0, w;
    double th[PPD_NPARAM + 5], m0, v0, m1, v1, h;
    float *y0, *y1, *c1;
    int k, n;
    ppd_err e;
    ppd_rng r;
    memset(&md, 0, sizeof md);
    md.line.n_bins = 2000; md.line.no_instrument = 1;
    h = 0.25;
    PT_OK(t, ppd_obs_create(&om0, &md, NULL, &e));
    PT_CHECK(t, !om0.active && om0.d_theta == 9 && om0.n_pix == 2000);
    md.line.no_instrument = 0;
    memset(&od, 0, sizeof od);
    od.lsf_sigma_lo = 5.0;
    od.rv_lo = -5; od.rv_hi = 5; od.veil_lo = 0; od.veil_hi = 2;
    PT_OK(t, ppd_obs_create(&om, &md, &od, &e));
    PT_CHECK(t, om.active && om.d_theta == 11 && om.n_pix == 2000 && om.model.d.line.no_instrument == 1);
    PT_CHECK(t, !strcmp(ppd_obs_param(&om, 9)->name, "dv_sys") && !strcmp(ppd_obs_param(&om, 10)->name, "veil"));
    PT_OK(t, ppd_obs_work_create(&w0, &om0, &e));
    PT_OK(t, ppd_obs_work_create(&w, &om, &e));
    n = 2000;
    y0 = (float *)malloc(sizeof(float) * (size_t)n);
    y1 = (float *)malloc(sizeof(float) * (size_t)n);
    c1 = (float *)malloc(sizeof(float) * (size_t)n);
    obs_theta_mid(th);
    PT_OK(t, ppd_obs_simulate(&om0, th, y0, NULL, NULL, &w0, NULL, &e));
    th[9] = 0.0; th[10] = 0.0;
    PT_OK(t, ppd_obs_simulate(&om, th, y1, NULL, NULL, &w, NULL, &e));
    obs_moments(y0, n, -250, h, &m0, &v0);
    obs_moments(y1, n, -250, h, &m1, &v1);
    PT_NEAR(t, m1, m0, 0, 0.02);
    PT_NEAR(t, v1 - v0, 25.0 + h * h / 12.0, 0, 0.05);
    th[9] = 3.7; th[10] = 1.0;
    PT_OK(t, ppd_obs_simulate(&om, th, c1, NULL, NULL, &w, NULL, &e));
    obs_moments(c1, n, -250, h, &m1, &v1);
    PT_NEAR(t, m1, m0 + 3.7, 0, 0.02);
    {   /* veil 1 halves the line: integrated (y-1) halves */
        double a = 0, b = 0;
        for (k = 0; k < n; k++) { a += (double)y1[k] - 1.0; b += (double)c1[k] - 1.0; }
        PT_NEAR(t, b / a, 0.5, 1e-3, 0);
    }
    /* out-of-range nuisance */
    th[10] = 2.5;
    PT_EQ_STATUS(t, ppd_obs_simulate(&om, th, c1, NULL, NULL, &w, NULL, &e), PPD_ERR_OUT_OF_PRIOR);
    ppd_obs_work_destroy(&w); ppd_obs_destroy(&om);
    /* noise and continuum on a coarser grid */
    memset(&od, 0, sizeof od);
    od.lsf_R_lo = 40000; od.v_lo = -200; od.v_hi = 200; od.dv = 2.0; od.snr_lo = 40; od.cont_lo = 1.2;
    od.slope_lo = 0.05; od.slope_hi = 0.05;
    PT_OK(t, ppd_obs_create(&om, &md, &od, &e));
    PT_CHECK(t, om.n_pix == 200 && om.d_theta == 9);
    PT_OK(t, ppd_obs_work_create(&w, &om, &e));
    ppd_rng_seed(&r, 5, 0);
    PT_OK(t, ppd_obs_simulate(&om, th, y1, c1, &r, &w, NULL, &e));
    {
        double s2 = 0;
        for (k = 0; k < 200; k++) s2 += (double)((y1[k] - c1[k]) * (y1[k] - c1[k]));
        PT_NEAR(t, sqrt(s2 / 200) * 40.0, 1.0, 0.15, 0);
        PT_NEAR(t, c1[0], 1.2 * (1 + 0.05 * ppd_obs_vpix(&om, 0) / 100.0), 1e-5, 1e-6);   /* line-free edge */
    }
    /* bad descs */
    {
        ppd_obs_desc b = od;
        b.lsf_sigma_lo = 3.0;
        PT_EQ_STATUS(t, ppd_obs_create(&om0, &md, &b, &e), PPD_ERR_INVALID_ARG);       /* sigma and R */
        b = od; b.dv = 0.1;
        PT_EQ_STATUS(t, ppd_obs_create(&om0, &md, &b, &e), PPD_ERR_INVALID_ARG);       /* finer than the model */
        b = od; b.v_hi = 260; b.v_lo = -260;
        PT_EQ_STATUS(t, ppd_obs_create(&om0, &md, &b, &e), PPD_ERR_INVALID_ARG);       /* outside the model */
        b = od; b.veil_lo = -1;
        PT_EQ_STATUS(t, ppd_obs_create(&om0, &md, &b, &e), PPD_ERR_INVALID_ARG);
        b = od; b.v_hi = 199.0; b.dv = 2.0;
        PT_EQ_STATUS(t, ppd_obs_create(&om0, &md, &b, &e), PPD_ERR_INVALID_ARG);       /* not whole pixels */
    }
    ppd_obs_work_destroy(&w); ppd_obs_destroy(&om);
    ppd_obs_work_destroy(&w0); ppd_obs_destroy(&om0);
    free(y0); free(y1); free(c1);
}

static void test_dataset_meta(pt *t) {
    /* deterministic per seed and thread count; meta round trip; nuisances in range */
    ppd_model_desc md, md2;
    ppd_obs_desc od, od2;
    ppd_obs_model om;
    float *t1, *x1, *t2, *x2;
    char *meta;
    int N = pt_quick ? 6 : 12, i, j;
    ppd_err e;
    memset(&md, 0, sizeof md); md.line.n_bins = 1000; md.line.n_rays = 24; md.line.n_r = 48;
    memset(&od, 0, sizeof od);
    od.lsf_R_lo = 20000; od.lsf_R_hi = 40000; od.v_lo = -150; od.v_hi = 150; od.dv = 3.0;
    od.snr_lo = 20; od.snr_hi = 100; od.rv_lo = -8; od.rv_hi = 8; od.cont_lo = 0.9; od.cont_hi = 1.1;
    od.slope_lo = -0.01; od.slope_hi = 0.01; od.veil_lo = 0; od.veil_hi = 2;
    PT_OK(t, ppd_obs_create(&om, &md, &od, &e));
    PT_CHECK(t, om.d_theta == 14 && om.n_pix == 100);
    t1 = (float *)malloc(sizeof(float) * (size_t)N * 14); t2 = (float *)malloc(sizeof(float) * (size_t)N * 14);
    x1 = (float *)malloc(sizeof(float) * (size_t)N * 100); x2 = (float *)malloc(sizeof(float) * (size_t)N * 100);
    meta = (char *)malloc(1 << 17);
    PT_OK(t, ppd_obs_simulate_dataset(&om, 9, 0, N, 1, t1, x1, NULL, NULL, &e));
    PT_OK(t, ppd_obs_simulate_dataset(&om, 9, 0, N, 2, t2, x2, NULL, NULL, &e));
    PT_CHECK(t, !memcmp(t1, t2, sizeof(float) * (size_t)N * 14) && !memcmp(x1, x2, sizeof(float) * (size_t)N * 100));
    for (i = 0; i < N; i++)
        for (j = 9; j < 14; j++) PT_CHECK(t, (double)t1[i * 14 + j] >= om.nuis_info[j - 9].lo - 1e-3 && (double)t1[i * 14 + j] <= om.nuis_info[j - 9].hi + 1e-3);
    PT_OK(t, ppd_obs_meta_json(&om, 9, N, 0, NULL, NULL, meta, 1 << 17, &e));
    PT_CHECK(t, strstr(meta, "\"d\": 14,") && strstr(meta, "\"l\": 100,") && strstr(meta, "\"veil\"]") && strstr(meta, "\"observation\""));
    PT_OK(t, ppd_obs_desc_from_meta(meta, &md2, &od2, NULL, &e));
    PT_CHECK(t, md2.line.n_bins == 1000 && md2.line.n_rays == 24 && md2.line.n_r == 48);
    PT_CHECK(t, od2.lsf_R_lo == 20000 && od2.lsf_R_hi == 40000 && od2.v_lo == -150 && od2.dv == 3.0 && od2.v_hi == 150);
    PT_CHECK(t, od2.snr_hi == 100 && od2.rv_lo == -8 && od2.cont_hi == 1.1 && od2.slope_lo == -0.01 && od2.veil_hi == 2 && !od2.shape);
    /* the zero desc writes the plain meta (no observation block) */
    {
        ppd_obs_model o0;
        PT_OK(t, ppd_obs_create(&o0, &md, NULL, &e));
        PT_OK(t, ppd_obs_meta_json(&o0, 9, N, 0, NULL, NULL, meta, 1 << 17, &e));
        PT_CHECK(t, !strstr(meta, "observation") && strstr(meta, "\"d\": 9,"));
        ppd_obs_destroy(&o0);
    }
    ppd_obs_destroy(&om);
    free(t1); free(t2); free(x1); free(x2); free(meta);
}

/* cont_fit: each spectrum is divided by a linear continuum fitted in the
   windows |v| >= cont_fit_v, as observe normalises a file. Checks: the
   divisor is a straight line in v (the ratio to the same draw without the
   fit is linear to float precision); that line is the least-squares line
   of the raw window pixels after 3 passes of 3-rms clipping (recomputed
   here in closed form); so the kept window pixels of a normalised spectrum
   average 1 and (y - 1) has zero first moment in v (to second order in
   the slope); a
   noise-free spectrum whose line ends inside the windows' edge is exactly 1
   there; meta round trip (an old meta without the key loads as no fit);
   observe's default windows; bad descs. The grid is wide enough (+-300,
   windows beyond 200 km/s) that this line (blue wing to -195 km/s with the
   LSF and dv_sys) puts no flux in the windows. */
static void test_cont_fit(pt *t) {
    ppd_model_desc md;
    ppd_obs_desc od, od2;
    ppd_obs_model om, omp;
    ppd_obs_work w, wp;
    ppd_obs_reduce_desc rd;
    double th[PPD_NPARAM + 2], a = 0, b = 0, maxdev = 0, m0 = 0, m1 = 0, rms = 0;
    float y[300], yp[300], cl[300];
    unsigned char keep[300];
    char *meta = (char *)malloc(1 << 17), *q;
    ppd_rng r1, r2;
    ppd_err e;
    int k, n = 0, c, it, nclip = 0, cases = pt_quick ? 2 : 4;
    memset(&md, 0, sizeof md); md.line.n_bins = 1600; md.line.v_max = 400; md.line.n_rays = 24; md.line.n_r = 48;
    memset(&od, 0, sizeof od);
    od.lsf_sigma_lo = 3.0; od.v_lo = -300; od.v_hi = 300; od.dv = 2.0; od.snr_lo = 30; od.rv_lo = -5; od.rv_hi = 5;
    od.veil_lo = 0; od.veil_hi = 1;
    PT_OK(t, ppd_obs_create(&omp, &md, &od, &e));
    od.cont_fit = 1;
    PT_OK(t, ppd_obs_create(&om, &md, &od, &e));
    PT_CHECK(t, om.d.cont_fit_v == 150.0 && om.d_theta == PPD_NPARAM + 2 && om.n_pix == 300);   /* the default */
    ppd_obs_destroy(&om);
    od.cont_fit_v = 200.0;
    PT_OK(t, ppd_obs_create(&om, &md, &od, &e));
    PT_OK(t, ppd_obs_work_create(&w, &om, &e));
    PT_OK(t, ppd_obs_work_create(&wp, &omp, &e));
    for (c = 0; c < cases; c++) {
        obs_theta_mid(th);
        th[PPD_NPARAM] = -3.0 + 2.0 * c; th[PPD_NPARAM + 1] = 0.3 * c;
        ppd_rng_seed(&r1, 5, (uint64_t)c); ppd_rng_seed(&r2, 5, (uint64_t)c);
        PT_OK(t, ppd_obs_simulate(&om, th, y, cl, &r1, &w, NULL, &e));
        PT_OK(t, ppd_obs_simulate(&omp, th, yp, NULL, &r2, &wp, NULL, &e));
        /* the least-squares line of the raw window pixels, 3 passes, each after
           the first keeping those within 3 rms of the previous pass's line */
        for (it = 0; it < 3; it++) {
            double S0 = 0, S1 = 0, S2 = 0, Sy = 0, Svy = 0, aa, bb, rr = 0;
            for (k = 0; k < 300; k++) {
                double v = ppd_obs_vpix(&om, k);
                keep[k] = (unsigned char)(fabs(v) >= 200.0 && (it == 0 || fabs((double)yp[k] - (a + b * v)) <= 3.0 * rms));
                if (!keep[k]) continue;
                S0 += 1; S1 += v; S2 += v * v; Sy += (double)yp[k]; Svy += v * (double)yp[k];
            }
            bb = (S0 * Svy - S1 * Sy) / (S0 * S2 - S1 * S1); aa = (Sy - bb * S1) / S0;
            for (k = 0; k < 300; k++) if (keep[k]) rr += ((double)yp[k] - (aa + bb * ppd_obs_vpix(&om, k))) * ((double)yp[k] - (aa + bb * ppd_obs_vpix(&om, k)));
            a = aa; b = bb; rms = sqrt(rr / (S0 - 2));
            if (it == 2) PT_CHECK(t, fabs(a - 1.0) < 5.0 / 30.0 / sqrt(S0));   /* the fitted level scatters by 1/(S/N sqrt n) */
        }
        for (k = 0; k < 300; k++) {
            double v = ppd_obs_vpix(&om, k), dev = fabs((double)yp[k] / (double)y[k] - (a + b * v));
            if (dev > maxdev) maxdev = dev;
        }
        m0 = m1 = 0; n = 0;
        for (k = 0; k < 300; k++) {
            double v = ppd_obs_vpix(&om, k);
            if (fabs(v) < 200.0) continue;
            if (!keep[k]) { nclip++; continue; }
            m0 += (double)y[k]; m1 += ((double)y[k] - 1.0) * v; n++;
        }
        PT_NEAR(t, m0 / n, 1.0, 0, 1e-5);
        PT_NEAR(t, m1 / n, 0.0, 0, 2e-3);
        PT_NEAR(t, cl[0], 1.0, 0, 1e-6);      /* noise-free far wing: exactly the continuum */
        PT_NEAR(t, cl[299], 1.0, 0, 1e-6);
    }
    PT_MSG(t, "cont_fit: divisor vs the closed-form window line: max |diff| %.2g over %d cases (%d window pixels clipped)",
           maxdev, cases, nclip);
    PT_CHECK(t, maxdev < 1e-5);
    /* meta: written, read back; without the key (an older file): no fit */
    PT_OK(t, ppd_obs_meta_json(&om, 9, 1, 0, NULL, NULL, meta, 1 << 17, &e));
    PT_CHECK(t, strstr(meta, "\"cont_fit_kms\": 200,") != NULL && strstr(meta, "\"nuisances\": [\"dv_sys\", \"veil\"]") != NULL);
    PT_OK(t, ppd_obs_desc_from_meta(meta, &md, &od2, NULL, &e));
    PT_CHECK(t, od2.cont_fit == 1 && od2.cont_fit_v == 200.0);
    q = strstr(meta, "\"cont_fit_kms\": 200, ");
    if (PT_CHECK(t, q != NULL)) memmove(q, q + 21, strlen(q + 21) + 1);
    PT_OK(t, ppd_obs_desc_from_meta(meta, &md, &od2, NULL, &e));
    PT_CHECK(t, od2.cont_fit == 0 && od2.cont_fit_v == 0.0);
    /* observe takes the model's windows */
    memset(&rd, 0, sizeof rd);
    PT_CHECK(t, ppd_obs_model_cont_windows(&om, &rd) == 1 && rd.n_cont == 2 && rd.cont_lo[0] == -300 && rd.cont_hi[0] == -200 &&
                rd.cont_lo[1] == 200 && rd.cont_hi[1] == 300);
    PT_CHECK(t, ppd_obs_model_cont_windows(&omp, &rd) == 0);
    /* bad descs */
    od2 = od; od2.cont_lo = 0.9; od2.cont_hi = 1.1;
    PT_EQ_STATUS(t, ppd_obs_create(&omp, &md, &od2, &e), PPD_ERR_INVALID_ARG);       /* cont with the fit */
    PT_CHECK(t, strstr(e.msg, "cont_fit") != NULL);
    od2 = od; od2.cont_fit_v = 290;
    PT_EQ_STATUS(t, ppd_obs_create(&omp, &md, &od2, &e), PPD_ERR_INVALID_ARG);       /* 5 pixels beyond 290 */
    od2 = od; od2.cont_fit = 0; od2.cont_fit_v = 100;
    PT_EQ_STATUS(t, ppd_obs_create(&omp, &md, &od2, &e), PPD_ERR_INVALID_ARG);
    od2 = od; od2.cont_fit_v = -1;
    PT_EQ_STATUS(t, ppd_obs_create(&omp, &md, &od2, &e), PPD_ERR_INVALID_ARG);
    ppd_obs_work_destroy(&w); ppd_obs_work_destroy(&wp);
    ppd_obs_destroy(&om); ppd_obs_destroy(&omp);
    free(meta);
}

/* Injection round trip: a model spectrum written as an "observed" text file on
   a foreign grid (air wavelengths, 0.8 km/s pixels, star RV +23.4 km/s,
   continuum 25 with a slope, S/N 50 per pixel) comes back through
   ppd_obs_reduce onto the model grid equal to the simulator's spectrum
   within the noise (chi^2/pixel ~ 1), with S/N measured right. */
static int obs_make_foreign(const float *fine, int nf, double vmax_f, double rv, double snr, uint64_t seed, char **text,
                            size_t *len) {
    double lam0v = ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR), step = 0.8 / PPD_LINE_CLIGHT_KMS;
    int np = 1500, k;   /* 1200 km/s */
    double *ef = (double *)malloc(sizeof(double) * (size_t)(nf + 1)), *vf = (double *)malloc(sizeof(double) * (size_t)nf);
    double *eo = (double *)malloc(sizeof(double) * (size_t)(np + 1)), *vo = (double *)malloc(sizeof(double) * (size_t)np);
    double lam_start, hf = 2.0 * vmax_f / nf;
    char *buf = (char *)malloc((size_t)np * 64 + 256);
    size_t o = 0;
    ppd_rng r;
    ppd_err e;
    if (!ef || !vf || !eo || !vo || !buf) return -1;
    for (k = 0; k <= nf; k++) ef[k] = -vmax_f + k * hf;
    for (k = 0; k < nf; k++) vf[k] = (double)fine[k] - 1.0;
    /* observed (file-frame) vacuum wavelengths: uniform in log lambda, 0.8 km/s */
    lam_start = lam0v * exp(-600.0 / PPD_LINE_CLIGHT_KMS);
    for (k = 0; k <= np; k++) {
        double lam_edge = lam_start * exp((k - 0.5) * step);
        eo[k] = ppd_obs_doppler(lam_edge, lam0v) - rv;   /* star frame */
    }
    /* the line beyond the fine grid is 0: clip the edges into it */
    for (k = 0; k <= np; k++) { if (eo[k] < -vmax_f) eo[k] = -vmax_f - 1e-9 * (np - k); if (eo[k] > vmax_f) eo[k] = vmax_f + 1e-9 * k; }
    {
        int k0, k1;
        double *tmp = (double *)malloc(sizeof(double) * (size_t)np);
        for (k = 0; k < np; k++) tmp[k] = 0.0;
        for (k0 = 0; k0 < np && eo[k0 + 1] <= -vmax_f + hf; k0++) {}
        for (k1 = np - 1; k1 > 0 && eo[k1] >= vmax_f - hf; k1--) {}
        if (ppd_obs_rebin(ef, vf, NULL, NULL, nf, eo + k0, k1 - k0 + 1, tmp + k0, NULL, NULL, &e) != PPD_OK) return -1;
        for (k = 0; k < np; k++) vo[k] = k >= k0 && k <= k1 ? tmp[k] : 0.0;
        free(tmp);
    }
    ppd_rng_seed(&r, seed, 77);
    o += (size_t)snprintf(buf + o, 200, "# injected: air wavelengths (A), flux, 0.8 km/s pixels\n");
    for (k = 0; k < np; k++) {
        double lam_vac = lam_start * exp(k * step), lam_air = ppd_obs_vac_to_air(lam_vac);
        double c = 25.0 * (1.0 + 0.03 * (lam_air - 6300.0) / 2.1), f = c * (1.0 + vo[k]) + (25.0 / snr) * ppd_rng_normal(&r);
        o += (size_t)snprintf(buf + o, 64, "%.6f, %.7e\n", lam_air, f);
    }
    *text = buf; *len = o;
    free(ef); free(vf); free(eo); free(vo);
    return 0;
}

static void test_injection(pt *t) {
    ppd_model_desc md;
    ppd_obs_desc od;
    ppd_obs_model omf, omg;
    ppd_obs_work wf, wg;
    double th[PPD_NPARAM];
    float *fine, *want, *x, *sg;
    unsigned char *mk;
    char *text = NULL;
    size_t len = 0;
    int nf = 2000, np, k, cases = pt_quick ? 2 : 4, c;
    ppd_err e;
    memset(&md, 0, sizeof md); md.line.n_bins = nf;
    memset(&od, 0, sizeof od); od.lsf_sigma_lo = 3.0;   /* the fine model, its own grid */
    PT_OK(t, ppd_obs_create(&omf, &md, &od, &e));
    od.v_lo = -150; od.v_hi = 150; od.dv = 2.0;          /* the model grid: 150 pixels of 2 km/s */
    PT_OK(t, ppd_obs_create(&omg, &md, &od, &e));
    PT_OK(t, ppd_obs_work_create(&wf, &omf, &e));
    PT_OK(t, ppd_obs_work_create(&wg, &omg, &e));
    np = omg.n_pix;
    fine = (float *)malloc(sizeof(float) * (size_t)nf);
    want = (float *)malloc(sizeof(float) * (size_t)np);
    x = (float *)malloc(sizeof(float) * (size_t)np);
    sg = (float *)malloc(sizeof(float) * (size_t)np);
    mk = (unsigned char *)malloc((size_t)np);
    for (c = 0; c < cases; c++) {
        ppd_obs_spectrum sp;
        ppd_obs_reduce_desc rd;
        ppd_obs_reduce_info inf;
        double chi2 = 0, mres = 0, maxr = 0, rv = 23.4 - 11.0 * c;
        obs_theta_mid(th);
        th[8] = 10.0 + 25.0 * c; th[3] = log10(0.06 + 0.1 * c);
        PT_OK(t, ppd_obs_simulate(&omf, th, fine, NULL, NULL, &wf, NULL, &e));
        PT_OK(t, ppd_obs_simulate(&omg, th, want, NULL, NULL, &wg, NULL, &e));
        if (!PT_CHECK(t, obs_make_foreign(fine, nf, 250.0, rv, 50.0, 100 + (uint64_t)c, &text, &len) == 0)) break;
        PT_OK(t, ppd_obs_read_text(text, len, 0, &sp, &e));
        memset(&rd, 0, sizeof rd);
        rd.rv = rv;
        PT_OK(t, ppd_obs_reduce(&sp, &rd, np, omg.v_lo, omg.dv, x, sg, mk, &inf, &e));
        for (k = 0; k < np; k++) {
            double rr = (x[k] - want[k]) / sg[k];
            PT_CHECK(t, mk[k] == 0);
            chi2 += rr * rr; mres += rr;
            if (fabs(rr) > maxr) maxr = fabs(rr);
        }
        chi2 /= np; mres /= np;
        PT_MSG(t, "case %d (rv %.1f): chi2/pix %.3f, mean resid %.3f sigma, max %.2f sigma; S/N file %.1f (50), model pixel %.1f (%.1f); "
               "continuum %.3f slope %.4f/100 km/s; file pixel %.3f km/s", c, rv, chi2, mres, maxr, inf.snr_file, inf.snr_pix,
               50.0 * sqrt(2.0 / 0.8), inf.cont_level, inf.cont_slope, inf.file_dv_line);
        PT_CHECK(t, chi2 > 0.6 && chi2 < 1.5);
        PT_CHECK(t, fabs(mres) < 0.35);
        PT_CHECK(t, maxr < 5.0);
        PT_NEAR(t, inf.snr_file, 50.0, 0.12, 0);
        /* 2 km/s of 0.8 km/s pixels: sum w^2 / (sum w)^2 is 0.40 for equal weights, up to 0.36 for
           the partial-pixel patterns (0.4, 0.8, 0.8 and 0.8, 0.8, 0.4 / 2) -> S/N 79.1 .. 83.3 */
        PT_CHECK(t, inf.snr_pix > 50.0 / sqrt(0.40) * 0.95 && inf.snr_pix < 50.0 / sqrt(0.36) * 1.12);   /* + the MAD estimate's ~3% scatter */
        PT_NEAR(t, inf.file_dv_line, 0.8, 1e-3, 0);
        /* the test can fail: reading the air file as vacuum shifts it by 83 km/s */
        if (c == 0) {
            double chi2b = 0;
            rd.vacuum = 1;
            rd.n_cont = 2; rd.cont_lo[0] = -500; rd.cont_hi[0] = -250; rd.cont_lo[1] = 250; rd.cont_hi[1] = 500;
            PT_OK(t, ppd_obs_reduce(&sp, &rd, np, omg.v_lo, omg.dv, x, sg, mk, &inf, &e));
            for (k = 0; k < np; k++) chi2b += (double)((x[k] - want[k]) * (x[k] - want[k]) / (sg[k] * sg[k]));
            PT_CHECK(t, chi2b / np > 10.0);
            /* and a wrong RV sign */
            rd.vacuum = 0; rd.rv = -rv; chi2b = 0;
            PT_OK(t, ppd_obs_reduce(&sp, &rd, np, omg.v_lo, omg.dv, x, sg, mk, &inf, &e));
            for (k = 0; k < np; k++) chi2b += (double)((x[k] - want[k]) * (x[k] - want[k]) / (sg[k] * sg[k]));
            PT_CHECK(t, chi2b / np > 10.0);
            /* masks: a masked window is in-painted, flagged and counted */
            rd.rv = rv; rd.n_cont = 0; rd.n_mask = 1; rd.mask_lo[0] = -6; rd.mask_hi[0] = 4;
            PT_OK(t, ppd_obs_reduce(&sp, &rd, np, omg.v_lo, omg.dv, x, sg, mk, &inf, &e));
            PT_CHECK(t, inf.n_user_masked >= 12 && inf.n_user_masked <= 14 && inf.n_out_masked >= 5 && inf.n_out_masked <= 7);
            PT_CHECK(t, mk[72] == 1 && mk[70] == 0 && mk[78] == 0);
        }
        ppd_obs_spectrum_free(&sp);
        free(text); text = NULL;
    }
    /* bad inputs of the reduction */
    {
        ppd_obs_spectrum sp;
        ppd_obs_reduce_desc rd;
        ppd_obs_reduce_info inf;
        memset(&rd, 0, sizeof rd); rd.rv = 23.4;
        PT_CHECK(t, obs_make_foreign(fine, nf, 250.0, 23.4, 50.0, 1, &text, &len) == 0);
        PT_OK(t, ppd_obs_read_text(text, len, 0, &sp, &e));
        /* the model grid finer than the file's pixels */
        PT_EQ_STATUS(t, ppd_obs_reduce(&sp, &rd, 600, -150, 0.5, x, sg, mk, &inf, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "coarser") != NULL);
        /* the line outside the file */
        rd.rv = 900;
        PT_EQ_STATUS(t, ppd_obs_reduce(&sp, &rd, np, -150, 2.0, x, sg, mk, &inf, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "not inside the file") != NULL);
        rd.rv = 23.4;
        /* duplicate and non-monotonic wavelengths */
        sp.wave[10] = sp.wave[9];
        PT_EQ_STATUS(t, ppd_obs_reduce(&sp, &rd, np, -150, 2.0, x, sg, mk, &inf, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "same wavelength") != NULL);
        sp.wave[10] = sp.wave[8];
        PT_EQ_STATUS(t, ppd_obs_reduce(&sp, &rd, np, -150, 2.0, x, sg, mk, &inf, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "monotonic") != NULL);
        sp.wave[10] = 0.5 * (sp.wave[9] + sp.wave[11]);
        /* NaN pixels: masked and counted (in the continuum and in the line) */
        sp.flux[300] = NAN; sp.flux[750] = NAN;
        PT_OK(t, ppd_obs_reduce(&sp, &rd, np, -150, 2.0, x, sg, mk, &inf, &e));
        PT_CHECK(t, inf.n_nan == 2 && inf.n_out_masked == 1);
        ppd_obs_spectrum_free(&sp);
        free(text); text = NULL;
    }
    ppd_obs_work_destroy(&wf); ppd_obs_work_destroy(&wg);
    ppd_obs_destroy(&omf); ppd_obs_destroy(&omg);
    free(fine); free(want); free(x); free(sg); free(mk);
}

/* ------------------------------------------------------------ the CLI */
#ifdef OBS_POSIX
static void obs_rmtree(const char *dir) {
    DIR *d = opendir(dir);
    struct dirent *en;
    char p[1024];
    if (!d) return;
    while ((en = readdir(d)) != NULL) {
        struct stat st;
        if (!strcmp(en->d_name, ".") || !strcmp(en->d_name, "..")) continue;
        snprintf(p, sizeof p, "%s/%s", dir, en->d_name);
        if (stat(p, &st) == 0 && S_ISDIR(st.st_mode)) obs_rmtree(p);
        else remove(p);
    }
    closedir(d);
    rmdir(dir);
}
static int obs_run(const char *args, const char *dir, int quiet) {
    char cmd[4096], *o = cmd;
    const char *a;
    int st;
    o += snprintf(cmd, sizeof cmd, "./build/ppdsbi ");
    for (a = args; *a && o < cmd + sizeof cmd - 300; a++) {
        if (*a == '@') o += snprintf(o, 290, "%s", dir);
        else *o++ = *a;
    }
    snprintf(o, (size_t)(cmd + sizeof cmd - o), quiet ? " >/dev/null 2>&1" : " >/dev/null");
    st = system(cmd);
    if (st == -1) return -1;
    if (WIFEXITED(st)) return WEXITSTATUS(st);
    return 128 + (WIFSIGNALED(st) ? WTERMSIG(st) : 0);
}
static int obs_exists(const char *dir, const char *name) {
    char p[1024];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    return access(p, F_OK) == 0;
}
/* dir/to: a copy of dataset dir/from (theta.npy, x.npy) whose meta.json has
   the first occurrence of `was` replaced by `now` */
static int obs_edit_dataset(const char *dir, const char *from, const char *to, const char *was, const char *now) {
    static const char *const files[] = { "theta.npy", "x.npy", "meta.json" };
    char p[1024], q[1024];
    int k, ok = 1;
    snprintf(p, sizeof p, "%s/%s", dir, to);
    if (mkdir(p, 0700) != 0) return 0;
    for (k = 0; k < 3 && ok; k++) {
        void *d = NULL;
        size_t n = 0;
        ppd_err e;
        FILE *f;
        snprintf(p, sizeof p, "%s/%s/%s", dir, from, files[k]);
        snprintf(q, sizeof q, "%s/%s/%s", dir, to, files[k]);
        if (ppd_io_read_file(p, &d, &n, NULL, &e) != PPD_OK) return 0;
        f = fopen(q, "wb");
        if (!f) { free(d); return 0; }
        if (k == 2) {
            char *s = (char *)realloc(d, n + 1), *hit;
            if (!s) { free(d); fclose(f); return 0; }
            d = s; s[n] = 0;
            hit = strstr(s, was);
            ok = hit != NULL;
            if (ok) { fwrite(s, 1, (size_t)(hit - s), f); fputs(now, f); fputs(hit + strlen(was), f); }
        } else ok = fwrite(d, 1, n, f) == n;
        free(d);
        ok = (fclose(f) == 0) && ok;
    }
    return ok;
}
/* a synthetic observed spectrum: air wavelengths lam0..lam1 step dl (A), Gaussian
   line (FWHM 35 km/s, contrast 0.5) on a continuum of 25, S/N 40; kind selects a defect */
static int obs_write_spec(const char *dir, const char *name, double lam0, double lam1, double dl, int kind) {
    char p[1024];
    FILE *f;
    double l;
    int i = 0;
    ppd_rng r;
    snprintf(p, sizeof p, "%s/%s", dir, name);
    f = fopen(p, "w");
    if (!f) return 0;
    ppd_rng_seed(&r, 3, 1);
    fprintf(f, "# synthetic test spectrum\n# wave_air_A flux err\n");
    for (l = lam0; l < lam1; l += dl, i++) {
        double v = PPD_LINE_CLIGHT_KMS * (l / PPD_OBS_LAMBDA0_AIR - 1.0);
        double fl = 25.0 * (1.0 + 0.5 * exp(-0.5 * v * v / (15.0 * 15.0))) + 25.0 / 40.0 * ppd_rng_normal(&r);
        double lw = l;
        if (kind == 1 && i == 500) lw = l - 3 * dl;                 /* non-monotonic */
        if (kind == 2 && i == 500) lw = l - dl;                     /* duplicate of the previous row */
        if (kind == 3 && i % 97 == 5) { fprintf(f, "%.6f nan 0.6\n", lw); continue; }   /* NaN pixels */
        if (kind == 4 && i == 300) { fprintf(f, "%.6f %.6e\n", lw, fl); continue; }     /* 2 columns in a 3-column file */
        if (kind == 5 && i == 300) { fprintf(f, "%.6f flux 0.6\n", lw); continue; }     /* not a number */
        if (kind == 6) { fprintf(f, "%.6f\n", lw); continue; }                           /* one column */
        if (kind == 7) { fprintf(f, "%.6f nan 0.6\n", lw); continue; }                   /* all NaN */
        fprintf(f, "%.6f, %.6e, %.4f\n", lw, fl, 0.625);
    }
    return fclose(f) == 0;
}

static void test_cli(pt *t) {
    char dir[512], p[1024];
    const char *base = getenv("TMPDIR");
    static const struct { const char *args; int want; } bad[] = {
        { "observe --in @/nonmono.txt --grid @/g --out @/X.npy", 2 },
        { "observe --in @/dup.txt --grid @/g --out @/X.npy", 2 },
        { "observe --in @/far.txt --grid @/g --out @/X.npy", 2 },          /* the line outside the file */
        { "observe --in @/coarse.txt --grid @/g --out @/X.npy", 2 },       /* file pixels coarser than the grid */
        { "observe --in @/cols.txt --grid @/g --out @/X.npy", 2 },         /* wrong column count */
        { "observe --in @/word.txt --grid @/g --out @/X.npy", 2 },         /* non-numeric field */
        { "observe --in @/onecol.txt --grid @/g --out @/X.npy", 2 },       /* one column */
        { "observe --in @/allnan.txt --grid @/g --out @/X.npy", 2 },       /* every pixel NaN */
        { "observe --in @/empty.txt --grid @/g --out @/X.npy", 2 },
        { "observe --in @/good.txt --grid @/g --err-col 5 --out @/X.npy", 2 },   /* no 5th column */
        { "observe --in @/good.txt --grid @/g --err-col 2 --out @/X.npy", 1 },
        { "observe --in @/none.txt --grid @/g --out @/X.npy", 3 },
        { "observe --in @/good.txt --grid @/nogrid --out @/X.npy", 3 },
        { "observe --in @/good.txt --grid @/good.txt --out @/X.npy", 2 },   /* not a model/meta/dir */
        { "observe --in @/good.txt --grid @/g --out @/X.txt", 1 },
        { "observe --in @/good.txt --grid @/g --out @/nodir/X.npy", 3 },
        { "observe --in @/good.txt --grid @/g --mask 3 --out @/X.npy", 1 },
        { "observe --in @/good.txt --grid @/g --continuum 5:1 --out @/X.npy", 1 },
        { "observe --in @/good.txt --grid @/g --rv 2000 --out @/X.npy", 2 },
        { "observe --in @/good.txt --grid @/g --mask -200:200 --out @/X.npy", 2 },   /* everything masked */
        { "observe --in @/good.txt --out @/X.npy", 1 },
        { "ppc --model @/model.ppd --x @/Xo.npy --samples @/none.npy --out @/ppc.svg", 3 },
        { "ppc --model @/model.ppd --x @/Xo.npy --samples @/Xo.npy --out @/ppc.svg", 2 },   /* not samples */
        { "ppc --model @/model.ppd --x @/Xo.npy --samples @/S.npy --out @/ppc.svg -n 3", 1 },
        { "posterior --model @/model.ppd --x @/Xgrid.npy -n 50 --out @/S2.npy", 2 },   /* another grid */
        { "posterior --model @/model.ppd --x @/Xlsf.npy -n 50 --out @/S2.npy", 2 },    /* another LSF */
        { "ppc --model @/model.ppd --x @/Xgrid.npy --samples @/S.npy --out @/ppc.svg", 2 },
        { "map --model @/model.ppd --x @/Xgrid.npy -n 50 --refine 0 --out @/S2.npy", 2 },
        { "map --model @/model.ppd --x @/Xlsf.npy -n 50 --refine 0 --out @/S2.npy", 2 },
        /* spectra simulated for another grid / LSF (their dataset's meta.json) */
        { "posterior --model @/model.ppd --x @/g3/x.npy -n 5 --out @/S2.npy", 2 },
        { "posterior --model @/model.ppd --x @/g4/x.npy -n 5 --out @/S2.npy", 2 },
        { "map --model @/model.ppd --x @/g4/x.npy -n 5 --refine 0 --out @/S2.npy", 2 },
        /* a cont_fit model: an X whose continuum was fitted elsewhere, or a
           dataset without the fit */
        { "posterior --model @/model5.ppd --x @/X5w.npy -n 5 --out @/S2.npy", 2 },
        { "posterior --model @/model5.ppd --x @/Xo.npy -n 5 --out @/S2.npy", 2 },
        { "posterior --model @/model5.ppd --x @/g/x.npy -n 5 --out @/S2.npy", 2 },
        { "posterior --model @/model.ppd --x @/g5/x.npy -n 5 --out @/S2.npy", 2 },
        /* train: a meta.json whose observation block disagrees with the rest */
        { "train --data @/gb1 --no-encoder --max-epochs-flow 1 --hidden 8 --transforms 1 --out @/M2.ppd", 2 },   /* velocity_kms */
        { "train --data @/gb2 --no-encoder --max-epochs-flow 1 --hidden 8 --transforms 1 --out @/M2.ppd", 2 },   /* kernel vs LSF */
        { "train --data @/gb3 --no-encoder --max-epochs-flow 1 --hidden 8 --transforms 1 --out @/M2.ppd", 2 },   /* nuisance name */
    };
    size_t c;
    FILE *f;
    if (!PT_CHECK(t, access("./build/ppdsbi", X_OK) == 0)) { PT_MSG(t, "build/ppdsbi is missing: run make"); return; }
    if (!base || !base[0]) base = "/tmp";
    snprintf(dir, sizeof dir, "%s/ppdobs.XXXXXX", base);
    if (!PT_CHECK(t, mkdtemp(dir) != NULL)) return;
    /* a grid (dataset meta), a second grid, spectra */
    PT_CHECK(t, obs_run("simulate -n 60 --seed 2 --bins 1000 --rays 16 --nr 32 --lsf-sigma 3 --grid -150:150:2 --snr 20:100 "
                        "--rv -5:5 --out @/g", dir, 1) == 0);
    PT_CHECK(t, obs_run("simulate -n 2 --seed 2 --bins 1000 --rays 16 --nr 32 --lsf-sigma 3 --grid -140:160:2 --snr 20:100 --out @/g3", dir, 1) == 0);
    PT_CHECK(t, obs_run("simulate -n 2 --seed 2 --bins 1000 --rays 16 --nr 32 --lsf-sigma 6 --grid -150:150:2 --snr 20:100 --rv -5:5 --out @/g4", dir, 1) == 0);
    PT_CHECK(t, obs_run("simulate -n 60 --seed 2 --bins 1000 --rays 16 --nr 32 --lsf-sigma 3 --grid -150:150:2 --snr 20:100 --rv -5:5 "
                        "--cont-fit 100 --out @/g5", dir, 1) == 0);
    PT_CHECK(t, obs_edit_dataset(dir, "g", "gb1", "[-149.000000, -147.000000,", "[-149.000000, -146.000000,"));
    PT_CHECK(t, obs_edit_dataset(dir, "g", "gb2", "\"sigma_inst_kms\": 0,", "\"sigma_inst_kms\": 8,"));
    PT_CHECK(t, obs_edit_dataset(dir, "g", "gb3", "\"inc\", \"dv_sys\"]", "\"inc\", \"rv\"]"));
    PT_CHECK(t, obs_write_spec(dir, "good.txt", 6280.0, 6320.0, 0.0168, 0));
    PT_CHECK(t, obs_write_spec(dir, "nonmono.txt", 6280.0, 6320.0, 0.0168, 1));
    PT_CHECK(t, obs_write_spec(dir, "dup.txt", 6280.0, 6320.0, 0.0168, 2));
    PT_CHECK(t, obs_write_spec(dir, "nan.txt", 6280.0, 6320.0, 0.0168, 3));
    PT_CHECK(t, obs_write_spec(dir, "cols.txt", 6280.0, 6320.0, 0.0168, 4));
    PT_CHECK(t, obs_write_spec(dir, "word.txt", 6280.0, 6320.0, 0.0168, 5));
    PT_CHECK(t, obs_write_spec(dir, "onecol.txt", 6280.0, 6320.0, 0.0168, 6));
    PT_CHECK(t, obs_write_spec(dir, "allnan.txt", 6280.0, 6320.0, 0.0168, 7));
    PT_CHECK(t, obs_write_spec(dir, "far.txt", 6310.0, 6330.0, 0.0168, 0));
    PT_CHECK(t, obs_write_spec(dir, "coarse.txt", 6280.0, 6320.0, 0.2, 0));
    snprintf(p, sizeof p, "%s/empty.txt", dir);
    f = fopen(p, "w"); if (f) fclose(f);
    /* good runs: the control (outputs appear) and NaN pixels masked and counted */
    PT_CHECK(t, obs_run("observe --in @/good.txt --grid @/g --out @/Xo.npy --err-col 3 --lsf-sigma 3", dir, 1) == 0);
    PT_CHECK(t, obs_exists(dir, "Xo.npy") && obs_exists(dir, "Xo.json"));
    PT_CHECK(t, obs_run("observe --in @/nan.txt --grid @/g/meta.json --out @/Xn.npy", dir, 1) == 0);
    {
        char *js;
        snprintf(p, sizeof p, "%s/Xn.json", dir);
        js = NULL;
        {
            void *d = NULL; size_t n = 0; ppd_err e;
            if (ppd_io_read_file(p, &d, &n, NULL, &e) == PPD_OK) { js = (char *)realloc(d, n + 1); if (js) js[n] = 0; else free(d); }
        }
        PT_CHECK(t, js && strstr(js, "\"nan_pixels_masked\": 25,") != NULL);   /* 2381 rows, every 97th from 5 */
        free(js);
    }
    /* a tiny model on grid g (flow on x, 1 epoch: only its grid matters here) */
    PT_CHECK(t, obs_run("train --data @/g --no-encoder --max-epochs-flow 1 --hidden 8 --transforms 1 --out @/model.ppd", dir, 1) == 0);
    PT_CHECK(t, obs_run("posterior --model @/model.ppd --x @/Xo.npy -n 200 --out @/S.npy", dir, 1) == 0);
    PT_CHECK(t, obs_run("ppc --model @/model.ppd --x @/Xo.npy --samples @/S.npy -n 20 --out @/ppc.svg", dir, 1) == 0);
    PT_CHECK(t, obs_exists(dir, "ppc.svg") && obs_exists(dir, "ppc.json"));
    {   /* ppc.json: the per-pixel median and residuals; chi2 = the sum of the squared residuals */
        void *d = NULL;
        size_t dn = 0;
        ppd_err e;
        int nm = 0, nr = 0;
        double chi2 = -1, sum = 0;
        snprintf(p, sizeof p, "%s/ppc.json", dir);
        if (PT_OK(t, ppd_io_read_file(p, &d, &dn, NULL, &e))) {
            char *js = (char *)realloc(d, dn + 1);
            const char *q;
            if (js) {
                js[dn] = 0;
                PT_OK(t, ppd_io_json_nums(js, "median", NULL, 0, &nm, &e));
                q = ppd_io_json_find(js, "chi2");
                if (q) chi2 = strtod(q, NULL);
                q = ppd_io_json_find(js, "residual");
                if (q && *q == '[') {
                    for (q++; *q && *q != ']';) {
                        char *end;
                        double v;
                        while (*q == ' ' || *q == ',') q++;
                        if (!strncmp(q, "null", 4)) { q += 4; nr++; continue; }
                        v = strtod(q, &end);
                        if (end == q) break;
                        sum += v * v; nr++; q = end;
                    }
                }
                PT_CHECK(t, nm == 150 && nr == 150 && ppd_io_json_find(js, "chi2_per_continuum_pixel") != NULL);
                PT_NEAR(t, sum, chi2, 1e-3, 0);
                free(js);
            } else free(d);
        }
    }
    /* map forward-models its MAP (9 + the dv_sys nuisance) through the
       observation model: 150 pixels of the -150:150:2 grid, continuum 1
       far from the line */
    PT_CHECK(t, obs_run("map --model @/model.ppd --x @/Xo.npy -n 50 --refine 0 --out @/Xo_map.npy", dir, 1) == 0);
    {
        ppd_array a;
        ppd_err e;
        snprintf(p, sizeof p, "%s/Xo_map.npy", dir);
        if (PT_OK(t, ppd_npy_load(p, &a, NULL, &e))) {
            int ok = a.ndim == 1 && a.shape[0] == 150, k;
            for (k = 0; ok && k < 150; k++) ok = isfinite(a.data[k]) && (k >= 10 && k < 140 ? 1 : fabs((double)a.data[k] - 1.0) < 0.05);
            if (!PT_CHECK(t, ok)) PT_MSG(t, "map spectrum: %d-d, %lu pixels, first %g", a.ndim, (unsigned long)a.shape[0], a.size ? (double)a.data[0] : 0.0);
            ppd_array_free(&a, NULL);
        }
    }
    /* the model's own training spectra pass the dataset check; a cont_fit
       model takes an X that observe normalised in its windows */
    PT_CHECK(t, obs_run("posterior --model @/model.ppd --x @/g/x.npy -n 5 --out @/Sg.npy", dir, 1) == 0);
    PT_CHECK(t, obs_run("train --data @/g5 --no-encoder --max-epochs-flow 1 --hidden 8 --transforms 1 --out @/model5.ppd", dir, 1) == 0);
    PT_CHECK(t, obs_run("observe --in @/good.txt --grid @/model5.ppd --lsf-sigma 3 --out @/X5.npy", dir, 1) == 0);
    PT_CHECK(t, obs_run("posterior --model @/model5.ppd --x @/X5.npy -n 5 --out @/S5.npy", dir, 1) == 0);
    PT_CHECK(t, obs_run("observe --in @/good.txt --grid @/model5.ppd --lsf-sigma 3 --continuum -150:-110,110:150 --out @/X5w.npy", dir, 1) == 0);
    /* X-shooter-like 0.2 A (9.5 km/s) pixels: refused on the 1.5 km/s grid
       (in the table below), taken by a model on 10 km/s pixels */
    PT_CHECK(t, obs_run("simulate -n 2 --seed 2 --bins 1600 --vmax 400 --rays 16 --nr 32 --lsf-R 11000:18400 --grid -320:320:10 "
                        "--snr 5:200 --rv -15:15 --veil 0:2 --cont-fit 150 --out @/gxs", dir, 1) == 0);
    PT_CHECK(t, obs_run("observe --in @/coarse.txt --grid @/gxs --R 18400 --out @/Xxs.npy", dir, 1) == 0);
    {
        ppd_array a;
        ppd_err e;
        snprintf(p, sizeof p, "%s/Xxs.npy", dir);
        if (PT_OK(t, ppd_npy_load(p, &a, NULL, &e))) { PT_CHECK(t, a.ndim == 1 && a.shape[0] == 64); ppd_array_free(&a, NULL); }
    }
    PT_CHECK(t, obs_run("observe --in @/good.txt --grid @/g3 --out @/Xgrid.npy", dir, 1) == 0);
    PT_CHECK(t, obs_run("observe --in @/good.txt --grid @/g --R 20000 --out @/Xlsf.npy", dir, 1) == 0);
    remove(strcat(strcpy(p, dir), "/ppc.svg")); remove(strcat(strcpy(p, dir), "/ppc.json"));
    for (c = 0; c < sizeof bad / sizeof bad[0]; c++) {
        int got = obs_run(bad[c].args, dir, 1);
        if (!PT_CHECK(t, got == bad[c].want)) PT_MSG(t, "'%s': exit %d, want %d", bad[c].args, got, bad[c].want);
        if (!PT_CHECK(t, !obs_exists(dir, "X.npy") && !obs_exists(dir, "X.json") && !obs_exists(dir, "S2.npy") &&
                         !obs_exists(dir, "ppc.svg") && !obs_exists(dir, "ppc.json") && !obs_exists(dir, "M2.ppd")))
            PT_MSG(t, "'%s' left an output behind", bad[c].args);
    }
    PT_MSG(t, "%d bad-input cases of observe / posterior / map / ppc / train", (int)(sizeof bad / sizeof bad[0]));
    if (getenv("PPD_KEEP_TMP")) PT_MSG(t, "kept %s", dir);
    else obs_rmtree(dir);
}

/* ppd_obs_observe (reduce + the in-painting check + the report), the
   report's path and ppd_obs_save (both files or neither), the model's LSF
   range against its closed form c / (2 sqrt(2 ln 2) R), ppd_sbi_read_meta
   on a directory / a .json / a missing or foreign file, ppd_io_json_nums. */
static void test_observe_report(pt *t) {
    enum { NF = 2400 };
    ppd_obs_model om;
    ppd_obs_desc od;
    ppd_model_desc md;
    ppd_obs_observe_desc obd;
    ppd_obs_reduce_info inf, inf2;
    ppd_obs_spectrum sp;
    ppd_err e;
    ppd_rng r;
    double wave[NF], flux[NF], slo, shi, nums[2];
    float x[150], x2[150], sg[150], sg2[150];
    unsigned char mk[150], mk2[150];
    char dir[512], p[1024], jp[1100], *rep = NULL, *meta = NULL, *q;
    const char *base = getenv("TMPDIR");
    size_t rl = 0;
    void *d = NULL;
    size_t dn = 0;
    int k, n, ones = 0;
    FILE *f;
    memset(&md, 0, sizeof md); memset(&od, 0, sizeof od);
    md.line.n_bins = 1000; md.line.n_rays = 8; md.line.n_r = 16;
    od.lsf_R_lo = 40000; od.lsf_R_hi = 80000; od.v_lo = -150; od.v_hi = 150; od.dv = 2;
    if (!PT_OK(t, ppd_obs_create(&om, &md, &od, &e))) return;
    PT_OK(t, ppd_obs_model_lsf(&om, &slo, &shi, &e));
    PT_NEAR(t, slo, PPD_LINE_CLIGHT_KMS / (2.0 * sqrt(2.0 * log(2.0)) * 80000.0), 1e-12, 0);
    PT_NEAR(t, shi, PPD_LINE_CLIGHT_KMS / (2.0 * sqrt(2.0 * log(2.0)) * 40000.0), 1e-12, 0);
    /* air wavelengths 0.8 km/s apart over +-960 km/s: a Gaussian line on a continuum of 25 */
    ppd_rng_seed(&r, 4, 0);
    for (k = 0; k < NF; k++) {
        double v = -960.0 + 0.8 * k;
        wave[k] = PPD_OBS_LAMBDA0_AIR * (1.0 + v / PPD_LINE_CLIGHT_KMS);
        flux[k] = 25.0 * (1.0 + 0.5 * exp(-0.5 * v * v / 225.0)) + 0.5 * ppd_rng_normal(&r);
    }
    memset(&sp, 0, sizeof sp);
    sp.n = NF; sp.n_cols = 2; sp.wave = wave; sp.flux = flux;
    memset(&obd, 0, sizeof obd);
    obd.R = 60000; obd.input = "syn \"q\".txt"; obd.reduce.seed = 3;
    if (!PT_OK(t, ppd_obs_observe(&sp, &om, &obd, x, sg, mk, &inf, &rep, &rl, &e))) { ppd_obs_destroy(&om); return; }
    /* the same numbers as ppd_obs_reduce itself */
    PT_OK(t, ppd_obs_reduce(&sp, &obd.reduce, om.n_pix, om.v_lo, om.dv, x2, sg2, mk2, &inf2, &e));
    PT_CHECK(t, !memcmp(x, x2, sizeof x) && !memcmp(sg, sg2, sizeof sg) && !memcmp(mk, mk2, sizeof mk));
    PT_CHECK(t, rep && strlen(rep) == rl && strstr(rep, "\"format\": \"ppdsbi-observed\"") && strstr(rep, "\"n_pix\": 150,") &&
                strstr(rep, "\"input\": \"syn \\\"q\\\".txt\"") && strstr(rep, "\"instrument_R\": 60000,"));
    q = rep ? strstr(rep, "\"mask\": \"") : NULL;
    if (PT_CHECK(t, q != NULL)) {
        q += 9;
        for (k = 0; k < 150 && (q[k] == '0' || q[k] == '1'); k++) ones += (q[k] == '1') != (mk[k] != 0);
        PT_CHECK(t, k == 150 && q[150] == '"' && ones == 0);
    }
    PT_OK(t, ppd_io_json_nums(rep, "sigma", NULL, 0, &n, &e));
    PT_CHECK(t, n == 150);
    PT_OK(t, ppd_io_json_nums(rep, "model_lsf_sigma_kms", nums, 2, &n, &e));
    PT_CHECK(t, n == 2 && fabs(nums[0] - slo) < 1e-5 * slo && fabs(nums[1] - shi) < 1e-5 * shi);
    /* more than half of the grid masked -> refused; R and sigma both given -> refused */
    obd.reduce.n_mask = 1; obd.reduce.mask_lo[0] = -150; obd.reduce.mask_hi[0] = 10;
    { char *rep2 = rep; PT_CHECK(t, ppd_obs_observe(&sp, &om, &obd, x2, sg2, mk2, NULL, &rep2, NULL, &e) == PPD_ERR_INVALID_ARG && strstr(e.msg, "in-painted") && !rep2); }
    obd.reduce.n_mask = 0; obd.lsf_sigma = 3;
    PT_CHECK(t, ppd_obs_observe(&sp, &om, &obd, x2, sg2, mk2, NULL, NULL, NULL, &e) == PPD_ERR_INVALID_ARG);
    PT_OK(t, ppd_obs_report_path("a/X.npy", jp, sizeof jp, &e)); PT_CHECK(t, !strcmp(jp, "a/X.json"));
    PT_OK(t, ppd_obs_report_path("X.bin", jp, sizeof jp, &e)); PT_CHECK(t, !strcmp(jp, "X.bin.json"));
    PT_CHECK(t, ppd_obs_report_path("X.npy", jp, 4, &e) == PPD_ERR_INVALID_ARG);
    /* files */
    if (!base || !base[0]) base = "/tmp";
    snprintf(dir, sizeof dir, "%s/ppdobsr.XXXXXX", base);
    if (PT_CHECK(t, mkdtemp(dir) != NULL)) {
        snprintf(p, sizeof p, "%s/nodir/X.npy", dir);
        PT_CHECK(t, ppd_obs_save(p, x, 150, rep, rl, &e) == PPD_ERR_IO);
        snprintf(p, sizeof p, "%s/X.npy", dir);
        PT_OK(t, ppd_obs_save(p, x, 150, rep, rl, &e));
        snprintf(jp, sizeof jp, "%s/X.json", dir);
        PT_CHECK(t, access(p, F_OK) == 0);
        if (PT_OK(t, ppd_io_read_file(jp, &d, &dn, NULL, &e))) { PT_CHECK(t, dn == rl && !memcmp(d, rep, rl)); free(d); }
        /* a directory holding meta.json, the .json itself, a missing path, a foreign file */
        snprintf(p, sizeof p, "%s/meta.json", dir);
        f = fopen(p, "w");
        if (f) { fputs("{\"format\": \"ppdsbi-dataset\", \"lo\": [1, 2, 3]}\n", f); fclose(f); }
        PT_OK(t, ppd_sbi_read_meta(dir, &meta, &e));
        PT_CHECK(t, meta && strstr(meta, "\"lo\": [1, 2, 3]"));
        if (meta) {
            PT_OK(t, ppd_io_json_nums(meta, "lo", nums, 2, &n, &e));
            PT_CHECK(t, n == 3 && nums[0] == 1 && nums[1] == 2);
            PT_OK(t, ppd_io_json_nums(meta, "hi", nums, 2, &n, &e));
            PT_CHECK(t, n == -1);
            PT_CHECK(t, ppd_io_json_nums(meta, "format", nums, 2, &n, &e) == PPD_ERR_FORMAT && n == -1);
        }
        ppd_free(NULL, meta); meta = NULL;
        PT_OK(t, ppd_sbi_read_meta(p, &meta, &e));
        ppd_free(NULL, meta); meta = NULL;
        snprintf(p, sizeof p, "%s/none.ppd", dir);
        PT_CHECK(t, ppd_sbi_read_meta(p, &meta, &e) == PPD_ERR_IO && meta == NULL);
        snprintf(p, sizeof p, "%s/X.npy", dir);
        PT_CHECK(t, ppd_sbi_read_meta(p, &meta, &e) != PPD_OK && e.status != PPD_ERR_IO && strstr(e.msg, "neither") && meta == NULL);
        obs_rmtree(dir);
    }
    ppd_free(NULL, rep);
    ppd_obs_destroy(&om);
}
#endif

const pt_case pt_suite_obs[] = {
    { "air_vacuum", test_air_vacuum },
    { "rebin", test_rebin },
    { "reader", test_reader },
    { "forward", test_forward },
    { "dataset_meta", test_dataset_meta },
    { "cont_fit", test_cont_fit },
    { "injection", test_injection },
#ifdef OBS_POSIX
    { "cli", test_cli },
    { "observe_report", test_observe_report },
#endif
    { 0, 0 }
};
