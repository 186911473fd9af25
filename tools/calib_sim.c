/* calib_sim - compare prior-predictive [O I] statistics of the forward model
   with observed low-velocity-component (LVC) ranges, for calibrating the free
   constants n_ref and the temperature law (docs/calibration.md).
   Build: cc -std=c99 -O2 -fopenmp -o build/calib_sim tools/calib_sim.c -lm
   Usage: build/calib_sim [-n 2000] [--seed 1] [--law balance|prescribed] [--nref X] [--tslope X]
          [--tmax X] [--tfloor X] [--nresp 300] [--csv FILE] [--svg DIR] [--r2 N]
          [--flow-work local|isothermal|none] [--xray-h AU] [--fs-escape]
          (--xray-h: X-ray source height, ppd_line_desc.xray_h_au; --fs-escape: O I fine-structure lines
          trapped, LVG escape probability, ppd_line_desc.fs_escape)
          (SVG histograms DIR/calib_*.svg; tools/calib_out/ holds the default law, prescribed, at its top and
          the thermal balance with each --flow-work in balance/, balance_isothermal/, balance_static/, and
          balance_static_xray/: --flow-work none --xray-h 0.05 --fs-escape --nref 4e9)
   --r2 N: instead, the encoder R^2 per parameter on held-out spectra: N
   noise-free spectra x 1000 bins from ppd_simulate_dataset (seed --seed),
   85% train (32/64/128 filters, 30 epochs, batch 128, as enc/r2_simulated
   in test-long), 15% test; 1 thread.
   Prints: percentiles of L_6300, L_5577/L_6300, FWHM, centroid, EW and the
   wind mass-loss rate, the fraction of draws inside each observed range
   (Simon et al. 2016; Rigliaco et al. 2013; Fang et al. 2018), Spearman rank
   correlations of L_6300 (and 5577/6300) with every parameter, and the
   response of L_6300 to L_Xray, L_FUV, L_EUV moved +-1.5 dex from the prior
   centre with the other parameters of the first --nresp draws. */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static int cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : (x > y ? 1 : 0);
}
static double pct(const double *s, int n, double p) {
    double u = p * (n - 1);
    int i = (int)u;
    if (i >= n - 1) return s[n - 1];
    return s[i] + (u - i) * (s[i + 1] - s[i]);
}
/* one SVG histogram of v (optionally log10) with the observed range [olo, ohi] shaded */
static void svg_hist(const char *path, const char *title, const double *v, int n, int logx, double lo, double hi,
                     double olo, double ohi) {
    enum { NB = 40 };
    int c[NB], i, cmax = 1;
    double W = 480, H = 300, x0 = 50, y0 = 260, pw = 410, ph = 220;
    FILE *f = fopen(path, "w");
    if (!f) return;
    memset(c, 0, sizeof c);
    for (i = 0; i < n; i++) {
        double u = logx ? log10(v[i] > 0 ? v[i] : 1e-300) : v[i];
        int b = (int)floor((u - lo) / (hi - lo) * NB);
        if (b < 0) b = 0;
        if (b >= NB) b = NB - 1;
        c[b]++;
    }
    for (i = 0; i < NB; i++) if (c[i] > cmax) cmax = c[i];
    if (logx) { olo = log10(olo); ohi = log10(ohi); }
    fprintf(f, "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%g\" height=\"%g\" font-family=\"sans-serif\" font-size=\"12\">\n", W, H);
    fprintf(f, "<rect x=\"%g\" y=\"%g\" width=\"%g\" height=\"%g\" fill=\"#dde8f5\"/>\n", x0 + pw * (PPD__MAX(olo, lo) - lo) / (hi - lo),
            y0 - ph, pw * (PPD__MIN(ohi, hi) - PPD__MAX(olo, lo)) / (hi - lo), ph);
    for (i = 0; i < NB; i++)
        fprintf(f, "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" fill=\"#3366aa\"/>\n", x0 + pw * i / NB,
                y0 - ph * c[i] / cmax, pw / NB - 1, ph * c[i] / cmax);
    fprintf(f, "<line x1=\"%g\" y1=\"%g\" x2=\"%g\" y2=\"%g\" stroke=\"black\"/>\n", x0, y0, x0 + pw, y0);
    for (i = 0; i <= 4; i++)
        fprintf(f, "<text x=\"%g\" y=\"%g\" text-anchor=\"middle\">%.3g</text>\n", x0 + pw * i / 4, y0 + 16, lo + (hi - lo) * i / 4);
    fprintf(f, "<text x=\"%g\" y=\"20\" text-anchor=\"middle\">%s (%d draws; shaded: observed LVC range)</text>\n</svg>\n",
            W / 2, title, n);
    fclose(f);
}

static void row(const char *name, double *v, int n, double lo, double hi, const char *obs) {
    int i, in = 0;
    for (i = 0; i < n; i++) in += (v[i] >= lo && v[i] <= hi);
    qsort(v, (size_t)n, sizeof *v, cmpd);
    printf("| %-18s | %9.3g | %9.3g | %9.3g | %9.3g | %9.3g | %-26s | %5.1f%% |\n", name, pct(v, n, 0.05), pct(v, n, 0.25),
           pct(v, n, 0.5), pct(v, n, 0.75), pct(v, n, 0.95), obs, 100.0 * in / n);
}

/* Spearman rank correlation of a and b (n values; ties are rare here: average ranks not needed) */
static int cmpi_key(const void *a, const void *b) {
    const double *x = *(const double *const *)a, *y = *(const double *const *)b;
    return *x < *y ? -1 : (*x > *y ? 1 : 0);
}
static void ranks(const double *v, int n, double *rk, const double **tmp) {
    int i;
    for (i = 0; i < n; i++) tmp[i] = &v[i];
    qsort((void *)tmp, (size_t)n, sizeof *tmp, cmpi_key);
    for (i = 0; i < n; i++) rk[tmp[i] - v] = i;
}
static double spearman(const double *a, const double *b, int n, double *ra, double *rb, const double **tmp) {
    double ma = 0, mb = 0, sab = 0, saa = 0, sbb = 0;
    int i;
    ranks(a, n, ra, tmp); ranks(b, n, rb, tmp);
    for (i = 0; i < n; i++) { ma += ra[i]; mb += rb[i]; }
    ma /= n; mb /= n;
    for (i = 0; i < n; i++) { sab += (ra[i] - ma) * (rb[i] - mb); saa += (ra[i] - ma) * (ra[i] - ma); sbb += (rb[i] - mb) * (rb[i] - mb); }
    return sab / sqrt(saa * sbb);
}
/* L_6300-weighted quantile p of key over the emitting cells (kw sorted in place) */
typedef struct { double k, w; } kw_t;
static int cmp_kw(const void *a, const void *b) {
    double x = ((const kw_t *)a)->k, y = ((const kw_t *)b)->k;
    return x < y ? -1 : (x > y ? 1 : 0);
}
static double wquant(const kw_t *a, int n, double tot, double p) {
    double c = 0.0;
    int i;
    for (i = 0; i < n; i++) { c += a[i].w; if (c >= p * tot) return a[i].k; }
    return n ? a[n - 1].k : 0.0;
}
static const char *flow_name(int f) { return f == PPD_FLOW_WORK_NONE ? "none" : (f == PPD_FLOW_WORK_ISOTHERMAL ? "isothermal" : "local"); }
/* encoder R^2 on the last 15% of n spectra (the enc/r2_simulated recipe) */
static int r2_run(ppd_model_desc md, int n, unsigned long long seed) {
    ppd_model m;
    ppd_enc e; ppd_enc_ws ws; ppd_rng r; ppd_err err;
    ppd_enc_desc d;
    ppd_enc_train_desc td;
    ppd_enc_train_result res;
    ppd_batch_info bi;
    double r2[PPD_NPARAM];
    int nte = (int)(0.15 * n), ntr = n - nte, L, k;
    float *x, *th;
    md.line.n_bins = 1000;
    if (ppd_model_init(&m, &md, &err)) { fprintf(stderr, "%s\n", err.msg); return 2; }
    L = ppd_model_nx(&m);
    x = (float *)malloc(sizeof(float) * (size_t)n * (size_t)L);
    th = (float *)malloc(sizeof(float) * (size_t)n * PPD_NPARAM);
    if (!x || !th) return 3;
    if (ppd_simulate_dataset(&m, seed, 0, n, 1, th, x, &bi, NULL, &err)) { fprintf(stderr, "%s\n", err.msg); return 2; }
    memset(&d, 0, sizeof d);
    d.n_in = L; d.n_latent = PPD_NPARAM;
    d.filters[0] = 32; d.filters[1] = 64; d.filters[2] = 128;
    ppd_rng_seed(&r, 42, 0);
    if (ppd_enc_create(&e, &d, &r, &err)) { fprintf(stderr, "%s\n", err.msg); return 2; }
    memset(&td, 0, sizeof td);
    td.epochs = 30; td.batch = 128; td.max_lr = 5e-3; td.sched_per_batch = 1; td.seed = 7; td.n_threads = 1;
    if (ppd_enc_train(&e, &td, x, th, ntr, &res, &err) || ppd_enc_ws_create(&ws, &e, 1, &err) ||
        ppd_enc_r2(&e, &ws, x + (size_t)ntr * L, th + (size_t)ntr * PPD_NPARAM, nte, r2, &err)) {
        fprintf(stderr, "%s\n", err.msg); return 2;
    }
    if (m.d.temp_law == PPD_TEMP_BALANCE) printf("flow work %s; ", flow_name(m.d.line.flow_work));
    printf("X-ray source height %g au; fine-structure escape %s; ", m.d.line.xray_h_au, m.d.line.fs_escape ? "LVG" : "thin");
    printf("encoder R^2, temperature law %s, n_ref %g: %d spectra x %d bins (seed %llu, %ld redraws), train %d, test %d, "
           "30 epochs (best val %.4f at epoch %d)\n|", m.d.temp_law == PPD_TEMP_BALANCE ? "balance" : "prescribed", m.d.n_ref,
           n, L, seed, bi.n_redraws, ntr, nte, res.best_val, res.best_epoch);
    for (k = 0; k < PPD_NPARAM; k++) printf(" %7s |", ppd_param(k)->name);
    printf("\n|");
    for (k = 0; k < PPD_NPARAM; k++) printf(" %7.3f |", r2[k]);
    printf("\n");
    ppd_enc_ws_destroy(&ws);
    ppd_enc_destroy(&e);
    free(x); free(th);
    return 0;
}
static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

enum { NBG = 11 };   /* budget rows */
/* A numeric option's value, all of it a finite number (else a message, 0). */
static int num_arg(const char *flag, const char *s, double *v) {
    char *end = NULL;
    double d = strtod(s, &end);
    if (end == s || *end != '\0' || !isfinite(d)) { fprintf(stderr, "calib_sim: %s %s: not a finite number\n", flag, s); return 0; }
    *v = d;
    return 1;
}
static int int_arg(const char *flag, const char *s, int *v) {
    double d;
    if (!num_arg(flag, s, &d)) return 0;
    if (d != floor(d) || d < -1e9 || d > 1e9) { fprintf(stderr, "calib_sim: %s %s: not a whole number\n", flag, s); return 0; }
    *v = (int)d;
    return 1;
}

int main(int argc, char **argv) {
    int n = 2000, i, k, nok = 0, ndbl = 0, nb, nresp = 300, nr2 = 0;
    unsigned long long seed = 1;
    const char *csv = NULL, *svgdir = NULL;
    ppd_model_desc md;
    ppd_model m;
    ppd_err e;
    double *L, *R, *F, *C, *EW, *MD, *TH, *INC, *buf, *RK, *RS, *TL, *NE, *LX, *BG, t0, tsim;
    int ndbl3[3] = { 0, 0, 0 }, n3[3] = { 0, 0, 0 };
    kw_t *kw = NULL;
    float *x;
    long fails[PPD_STATUS_COUNT];
    FILE *fc = NULL;
    memset(&md, 0, sizeof md);
    memset(fails, 0, sizeof fails);
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-n") && i + 1 < argc) { if (!int_arg("-n", argv[++i], &n)) return 1; }
        else if (!strcmp(argv[i], "--seed") && i + 1 < argc) seed = strtoull(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--law") && i + 1 < argc) {
            const char *l = argv[++i];
            if (!strcmp(l, "balance")) md.temp_law = PPD_TEMP_BALANCE;
            else if (!strcmp(l, "prescribed")) md.temp_law = PPD_TEMP_PRESCRIBED;
            else { fprintf(stderr, "calib_sim: --law balance|prescribed\n"); return 1; }
        }
        else if (!strcmp(argv[i], "--nref") && i + 1 < argc) { if (!num_arg("--nref", argv[++i], &md.n_ref)) return 1; }
        else if (!strcmp(argv[i], "--tslope") && i + 1 < argc) { if (!num_arg("--tslope", argv[++i], &md.T_slope)) return 1; }
        else if (!strcmp(argv[i], "--tmax") && i + 1 < argc) { if (!num_arg("--tmax", argv[++i], &md.T_max)) return 1; }
        else if (!strcmp(argv[i], "--tfloor") && i + 1 < argc) { if (!num_arg("--tfloor", argv[++i], &md.T_floor)) return 1; }
        else if (!strcmp(argv[i], "--nresp") && i + 1 < argc) { if (!int_arg("--nresp", argv[++i], &nresp)) return 1; }
        else if (!strcmp(argv[i], "--csv") && i + 1 < argc) csv = argv[++i];
        else if (!strcmp(argv[i], "--svg") && i + 1 < argc) svgdir = argv[++i];
        else if (!strcmp(argv[i], "--r2") && i + 1 < argc) { if (!int_arg("--r2", argv[++i], &nr2)) return 1; }
        else if (!strcmp(argv[i], "--xray-h") && i + 1 < argc) { if (!num_arg("--xray-h", argv[++i], &md.line.xray_h_au)) return 1; }
        else if (!strcmp(argv[i], "--fs-escape")) md.line.fs_escape = 1;
        else if (!strcmp(argv[i], "--flow-work") && i + 1 < argc) {
            const char *l = argv[++i];
            if (!strcmp(l, "local")) md.line.flow_work = PPD_FLOW_WORK_LOCAL;
            else if (!strcmp(l, "isothermal")) md.line.flow_work = PPD_FLOW_WORK_ISOTHERMAL;
            else if (!strcmp(l, "none")) md.line.flow_work = PPD_FLOW_WORK_NONE;
            else { fprintf(stderr, "calib_sim: --flow-work local|isothermal|none\n"); return 1; }
        }
        else { fprintf(stderr, "usage: calib_sim [-n N] [--seed S] [--law balance|prescribed] [--nref X] [--tslope X] [--tmax X] [--tfloor X] [--nresp N] [--csv FILE] [--svg DIR] [--r2 N] [--flow-work local|isothermal|none] [--xray-h AU] [--fs-escape]\n"); return 1; }
    }
    if (nr2) {
        if (nr2 < 100) { fprintf(stderr, "calib_sim: --r2 N >= 100\n"); return 1; }
        return r2_run(md, nr2, seed);
    }
    if (n < 10 || nresp < 0) { fprintf(stderr, "calib_sim: -n >= 10, --nresp >= 0\n"); return 1; }
    if (ppd_model_init(&m, &md, &e)) { fprintf(stderr, "%s\n", e.msg); return 2; }
    nb = ppd_model_nx(&m);
    L = (double *)malloc(sizeof(double) * (13 + PPD_NPARAM + 3 + NBG) * (size_t)n);
    x = (float *)malloc(sizeof(float) * (size_t)nb);
    if (!L || !x) return 3;
    R = L + n; F = R + n; C = F + n; EW = C + n; MD = EW + n; INC = MD + n; TH = INC + n; RK = TH + (size_t)PPD_NPARAM * n;
    RS = RK + n; TL = RS + n; NE = TL + n; LX = NE + n; BG = LX + n; buf = BG + (size_t)NBG * n;
    if (csv) { fc = fopen(csv, "w"); if (fc) fprintf(fc, "i,v_A,c_s,theta_B,R_in,L_stell,L_FUV,L_EUV,L_Xray,inc,L6300,r5577,fwhm,centroid,n_peaks,EW,mdot\n"); }
    t0 = now_s();
    {
        ppd_sim_work w;
        if (ppd_sim_work_create(&w, &m, &e)) { fprintf(stderr, "%s\n", e.msg); return 2; }
        for (i = 0; i < n; i++) {
            ppd_rng r;
            double th[PPD_NPARAM];
            ppd_sim_info inf;
            ppd_spec_stats st;
            ppd_status s;
            ppd_rng_seed(&r, seed, (uint64_t)i);
            ppd_prior_sample(&r, th);
            s = ppd_simulate(&m, th, x, &w, &inf, &e);
            if ((i + 1) % 200 == 0) {
                double el = now_s() - t0;
                fprintf(stderr, "calib_sim: %d/%d draws, %.1f ms each, ETA %.0f s\n", i + 1, n, 1e3 * el / (i + 1), el / (i + 1) * (n - i - 1));
            }
            if (s != PPD_OK) { fails[s]++; continue; }
            if (ppd_spec_stats_compute(&m, x, &st, &e)) { fails[PPD_ERR_INVALID_ARG]++; continue; }
            L[nok] = inf.L6300; R[nok] = inf.L5577 / inf.L6300; F[nok] = st.fwhm; C[nok] = st.centroid;
            EW[nok] = inf.EW; MD[nok] = inf.mdot; INC[nok] = th[8];
            {   /* heating / cooling budget shares (thermal balance) */
                const ppd_thermal_rates *b = &inf.budget;
                double h = b->heat > 0 ? b->heat : 1.0, c = b->cool > 0 ? b->cool : 1.0;
                double v9[NBG];
                v9[0] = b->h_xray / h; v9[1] = b->h_euv / h; v9[2] = b->h_pe / h; v9[3] = b->h_comp / h;
                v9[4] = b->c_oi / c; v9[5] = b->c_oi6300 / c; v9[6] = b->c_cii / c;
                v9[7] = (b->c_lya + b->c_rec + b->c_cion + b->c_ff) / c; v9[8] = b->c_adiab / c;
                v9[9] = b->c_oi6300 / PPD__MAX(b->h_xray + b->h_pe, 1e-300);
                v9[10] = b->c_adiab / PPD__MAX(b->h_xray + b->h_pe, 1e-300);
                for (k = 0; k < NBG; k++) BG[(size_t)k * n + nok] = v9[k];
            }
            for (k = 0; k < PPD_NPARAM; k++) TH[(size_t)k * n + nok] = th[k];
            ndbl += st.double_peaked;
            {   /* where the 6300 comes from: Keplerian radius of each cell's rotation,
                   R_K = G M v_phi^-2 (the ring radius the profile sees), L-weighted */
                int nc = w.line.n_cells, b = th[8] < 30.0 ? 0 : (th[8] < 60.0 ? 1 : 2);
                double tot = 0.0, vk1 = PPD_LINE_VK_AU_KMS * sqrt(m.d.M_star), rin = pow(10.0, th[3]);
                if (!kw) kw = (kw_t *)malloc(sizeof *kw * (size_t)w.line.cap_cells);
                if (!kw) return 3;
                for (k = 0; k < nc; k++) {
                    double vphi = w.line.cells[k].v_phi;
                    kw[k].k = vphi > 0 ? vk1 * vk1 / (vphi * vphi) / rin : 1e30;
                    kw[k].w = w.line.cells[k].L;
                    tot += kw[k].w;
                }
                qsort(kw, (size_t)nc, sizeof *kw, cmp_kw);
                RK[nok] = wquant(kw, nc, tot, 0.5);
                RS[nok] = wquant(kw, nc, tot, 0.9) / wquant(kw, nc, tot, 0.1);
                TL[nok] = inf.lum_T; NE[nok] = inf.lum_ne; LX[nok] = inf.L6300 * PPD_LINE_LSUN / pow(10.0, th[7]);
                n3[b]++; ndbl3[b] += st.double_peaked;
            }
            if (fc) {
                fprintf(fc, "%d", i);
                for (k = 0; k < PPD_NPARAM; k++) fprintf(fc, ",%.6g", th[k]);
                fprintf(fc, ",%.6g,%.6g,%.4g,%.4g,%d,%.5g,%.4g\n", inf.L6300, R[nok], st.fwhm, st.centroid, st.n_peaks, inf.EW, inf.mdot);
            }
            nok++;
        }
        tsim = (now_s() - t0) / n;
        if (fc) fclose(fc);
        printf("calib_sim: %d prior draws (seed %llu), temperature law %s, n_ref = %g cm^-3", n, seed,
               m.d.temp_law == PPD_TEMP_BALANCE ? "balance (local thermal balance)" : "prescribed", m.d.n_ref);
        if (m.d.temp_law == PPD_TEMP_PRESCRIBED) printf(", T_slope = %g, T_max = %g K, T_floor = %g K", m.d.T_slope, m.d.T_max, m.d.T_floor);
        else printf(", flow work %s", flow_name(m.d.line.flow_work));
        printf(", X-ray source height %g au, fine-structure escape %s", m.d.line.xray_h_au, m.d.line.fs_escape ? "LVG" : "thin");
        printf(", norm %d; %.1f ms per draw (1 thread, shared 2-core AMD EPYC)\n", (int)m.d.norm, 1e3 * tsim);
        printf("failed draws (redrawn in datasets):");
        for (k = 1; k < PPD_STATUS_COUNT; k++) if (fails[k]) printf(" %s: %ld;", ppd_status_str((ppd_status)k), fails[k]);
        printf(" ok: %d\n\n", nok);
        if (nok < 10) return 4;
        {   /* rank correlations (before row() sorts the arrays) */
            double *ra = (double *)malloc(sizeof(double) * 2 * (size_t)nok), *lr = (double *)malloc(sizeof(double) * 2 * (size_t)nok);
            const double **tmp = (const double **)malloc(sizeof(double *) * (size_t)nok);
            if (!ra || !lr || !tmp) return 3;
            for (i = 0; i < nok; i++) { lr[i] = log10(L[i]); lr[nok + i] = log10(R[i]); }
            printf("Spearman rank correlation with the parameters (%d draws):\n| %-16s |", nok, "");
            for (k = 0; k < PPD_NPARAM; k++) printf(" %7s |", ppd_param(k)->name);
            printf("\n| %-16s |", "log L_6300");
            for (k = 0; k < PPD_NPARAM; k++) printf(" %7.3f |", spearman(lr, TH + (size_t)k * n, nok, ra, ra + nok, tmp));
            printf("\n| %-16s |", "log 5577/6300");
            for (k = 0; k < PPD_NPARAM; k++) printf(" %7.3f |", spearman(lr + nok, TH + (size_t)k * n, nok, ra, ra + nok, tmp));
            printf("\n| %-16s |", "FWHM");
            for (k = 0; k < PPD_NPARAM; k++) printf(" %7.3f |", spearman(F, TH + (size_t)k * n, nok, ra, ra + nok, tmp));
            printf("\n\n");
            free(ra); free(lr); free((void *)tmp);
        }
        if (nresp > 0) {   /* +-1.5 dex responses around the prior centre */
            static const int pk[3] = { 7, 5, 6 };
            static const double cen[3] = { 30.3, 31.5, 41.5 };
            int j, q, nr = nresp < nok ? nresp : nok;
            double *up = buf, *dn = buf + n, *in = buf + 2 * n;
            printf("L_6300 response to +-1.5 dex about the prior centre (other parameters from the first %d draws):\n", nr);
            printf("| parameter | centre | log10 L(+1.5)/L(0): p10 / p50 / p90 | log10 L(-1.5)/L(0): p10 / p50 / p90 | L(+1.5) > L(-1.5) |\n");
            printf("|-----------|--------|--------------------------------------|--------------------------------------|-------------------|\n");
            for (q = 0; q < 3; q++) {
                int nn = 0, nup = 0;
                for (j = 0; j < nr; j++) {
                    double th[PPD_NPARAM], l3[3];
                    int kk, okk = 1;
                    for (kk = 0; kk < PPD_NPARAM; kk++) th[kk] = TH[(size_t)kk * n + j];
                    for (kk = 0; kk < 3 && okk; kk++) {
                        ppd_sim_info inf;
                        th[pk[q]] = cen[q] + 1.5 * (kk - 1);
                        if (ppd_simulate(&m, th, x, &w, &inf, &e) != PPD_OK) okk = 0;
                        else l3[kk] = inf.L6300;
                    }
                    if (!okk) continue;
                    up[nn] = log10(l3[2] / l3[1]); dn[nn] = log10(l3[0] / l3[1]); in[nn] = l3[2] > l3[0];
                    nup += l3[2] > l3[0];
                    nn++;
                }
                if (nn == 0) continue;
                qsort(up, (size_t)nn, sizeof *up, cmpd); qsort(dn, (size_t)nn, sizeof *dn, cmpd);
                printf("| %-9s | %6.1f | %+10.3f / %+7.3f / %+7.3f      | %+10.3f / %+7.3f / %+7.3f      | %5.1f%% of %d     |\n",
                       ppd_param(pk[q])->name, cen[q], pct(up, nn, 0.1), pct(up, nn, 0.5), pct(up, nn, 0.9), pct(dn, nn, 0.1),
                       pct(dn, nn, 0.5), pct(dn, nn, 0.9), 100.0 * nup / nn, nn);
            }
            printf("\n");
        }
        ppd_sim_work_destroy(&w);
    }
    if (svgdir) {   /* before the table: row() sorts the arrays in place, which is harmless here */
        char pth[1024];
        snprintf(pth, sizeof pth, "%s/calib_L6300.svg", svgdir);
        svg_hist(pth, "log10 L_6300 [L_sun]", L, nok, 1, -9.0, -3.0, 1e-6, 1e-4);
        snprintf(pth, sizeof pth, "%s/calib_ratio.svg", svgdir);
        svg_hist(pth, "log10 L_5577/L_6300", R, nok, 1, -4.5, 0.5, 0.125, 1.0);
        snprintf(pth, sizeof pth, "%s/calib_fwhm.svg", svgdir);
        svg_hist(pth, "FWHM [km/s]", F, nok, 0, 0.0, 300.0, 10.0, 150.0);
        snprintf(pth, sizeof pth, "%s/calib_centroid.svg", svgdir);
        svg_hist(pth, "centroid [km/s]", C, nok, 0, -60.0, 10.0, -30.0, 0.0);
        snprintf(pth, sizeof pth, "%s/calib_mdot.svg", svgdir);
        svg_hist(pth, "log10 wind Mdot [M_sun/yr]", MD, nok, 1, -12.0, -5.0, 1e-9, 1e-7);
    }
    {   /* FWHM vs inclination: median FWHM in inclination thirds */
        int b;
        printf("FWHM vs inclination (median km/s): ");
        for (b = 0; b < 3; b++) {
            int nn = 0;
            for (i = 0; i < nok; i++) if (INC[i] >= 30.0 * b && INC[i] < 30.0 * (b + 1)) buf[nn++] = F[i];
            qsort(buf, (size_t)nn, sizeof *buf, cmpd);
            if (nn) printf("%s%d-%d deg %.1f (%d)", b ? ", " : "", 30 * b, 30 * (b + 1), pct(buf, nn, 0.5), nn);
        }
        printf("  (observed LVC FWHM rises with inclination, Simon et al. 2016; Banzatti et al. 2019)\n\n");
    }
    printf("| quantity           |       p05 |       p25 |       p50 |       p75 |       p95 | observed LVC range         | inside |\n");
    printf("|--------------------|-----------|-----------|-----------|-----------|-----------|----------------------------|--------|\n");
    row("L_6300 [L_sun]", L, nok, 1e-6, 1e-4, "1e-6..1e-4 (S16, F18)");
    row("L_5577/L_6300", R, nok, 0.125, 1.0, "0.125..1 (R13: 6300/5577 1-8)");
    row("FWHM [km/s]", F, nok, 10.0, 150.0, "10..150 (S16, R13)");
    row("centroid [km/s]", C, nok, -30.0, 0.5, "-30..0 (S16, F18, R13)");
    row("EW(6300) [A]", EW, nok, 0.01, 10.0, "~0.01..10 (not a target)");
    row("wind Mdot [Msun/yr]", MD, nok, 1e-9, 1e-7, "accretion 1e-9..1e-7 (H98)");
    printf("\nwhere the 6300 comes from (L_6300-weighted over the emitting cells; R_K = G M_star / v_phi^2):\n");
    printf("| quantity           |       p05 |       p25 |       p50 |       p75 |       p95 | observed / reference       | inside |\n");
    printf("|--------------------|-----------|-----------|-----------|-----------|-----------|----------------------------|--------|\n");
    row("median R_K / R_in", RK, nok, 0.0, 1e30, "-");
    row("R_K p90 / p10", RS, nok, 0.0, 1e30, "-");
    row("mean T [K]", TL, nok, 5000.0, 1e4, "5000..1e4 (F18)");
    row("mean n_e [cm^-3]", NE, nok, 1e7, 1e8, "1e7..1e8 (F18)");
    row("L_6300 / L_Xray", LX, nok, 0.0, 1e30, "-");
    if (m.d.temp_law == PPD_TEMP_BALANCE) {
        static const char *bn[NBG] = { "heat: X-rays", "heat: EUV", "heat: FUV grains", "heat: flow work", "cool: O I (all)",
                                       "cool: O I 6300", "cool: [C II]", "cool: H (Lya..ff)", "cool: P dV", "6300 / (X + FUV)",
                                       "P dV / (X + FUV)" };
        printf("\nheating and cooling budget of the wind (upper hemisphere, per draw: share of the total heating or cooling;\n"
               "last rows: L_6300 and the P dV loss over the X-ray + FUV heating, the power of the neutral gas):\n");
        printf("| term               |       p05 |       p25 |       p50 |       p75 |       p95 |                            |        |\n");
        printf("|--------------------|-----------|-----------|-----------|-----------|-----------|----------------------------|--------|\n");
        for (k = 0; k < NBG; k++) row(bn[k], BG + (size_t)k * n, nok, 0.0, 1e30, "-");
    }
    printf("\ndouble-peaked fraction: %.1f%%; by inclination 0-30 / 30-60 / 60-90 deg: %.1f%% / %.1f%% / %.1f%%\n"
           "(observed LVCs: mostly single-peaked; double peaks are rare, Simon+16)\n",
           100.0 * ndbl / nok, 100.0 * ndbl3[0] / PPD__MAX(n3[0], 1), 100.0 * ndbl3[1] / PPD__MAX(n3[1], 1),
           100.0 * ndbl3[2] / PPD__MAX(n3[2], 1));
    printf("wind Mdot: both hemispheres, launch flux of the R_in..4 au lines; T Tauri accretion rates are\n"
           "1e-9..1e-7 M_sun/yr, median ~1e-8 (Hartmann et al. 1998, ApJ 495, 385); the 'inside' column is that range.\n");
    free(L); free(x); free(kw);
    return 0;
}
