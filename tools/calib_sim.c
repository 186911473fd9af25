/* calib_sim - compare prior-predictive [O I] statistics of the forward model
   with observed low-velocity-component (LVC) ranges, for calibrating the free
   constants n_ref and the temperature law (docs/calibration.md).
   Build: cc -std=c99 -O2 -fopenmp -o build/calib_sim tools/calib_sim.c -lm
   Usage: build/calib_sim [-n 2000] [--seed 1] [--nref X] [--tslope X] [--tmax X] [--tfloor X]
          [--csv FILE] [--svg DIR]   (SVG histograms DIR/calib_*.svg; tools/calib_out/ holds a run)
   Prints one table: percentiles of L_6300, L_5577/L_6300, FWHM, centroid,
   the double-peaked fraction, and the fraction of draws inside each observed
   range (Simon et al. 2016; Rigliaco et al. 2013; Fang et al. 2018). */
#define _POSIX_C_SOURCE 200809L
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

int main(int argc, char **argv) {
    int n = 2000, i, k, nok = 0, ndbl = 0, nb;
    unsigned long long seed = 1;
    const char *csv = NULL, *svgdir = NULL;
    ppd_model_desc md;
    ppd_model m;
    ppd_err e;
    double *L, *R, *F, *C, *EW, *Lstat;
    float *x;
    long fails[PPD_STATUS_COUNT];
    FILE *fc = NULL;
    memset(&md, 0, sizeof md);
    memset(fails, 0, sizeof fails);
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "-n") && i + 1 < argc) n = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--seed") && i + 1 < argc) seed = strtoull(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "--nref") && i + 1 < argc) md.n_ref = atof(argv[++i]);
        else if (!strcmp(argv[i], "--tslope") && i + 1 < argc) md.T_slope = atof(argv[++i]);
        else if (!strcmp(argv[i], "--tmax") && i + 1 < argc) md.T_max = atof(argv[++i]);
        else if (!strcmp(argv[i], "--tfloor") && i + 1 < argc) md.T_floor = atof(argv[++i]);
        else if (!strcmp(argv[i], "--csv") && i + 1 < argc) csv = argv[++i];
        else if (!strcmp(argv[i], "--svg") && i + 1 < argc) svgdir = argv[++i];
        else { fprintf(stderr, "usage: calib_sim [-n N] [--seed S] [--nref X] [--tslope X] [--tmax X] [--tfloor X] [--csv FILE] [--svg DIR]\n"); return 1; }
    }
    if (ppd_model_init(&m, &md, &e)) { fprintf(stderr, "%s\n", e.msg); return 2; }
    nb = ppd_model_nx(&m);
    L = (double *)malloc(sizeof(double) * 6 * (size_t)n);
    x = (float *)malloc(sizeof(float) * (size_t)nb);
    if (!L || !x) return 3;
    R = L + n; F = R + n; C = F + n; EW = C + n; Lstat = EW + n;
    if (csv) { fc = fopen(csv, "w"); if (fc) fprintf(fc, "i,v_A,c_s,theta_B,R_in,L_stell,L_FUV,L_EUV,L_Xray,inc,L6300,r5577,fwhm,centroid,n_peaks,EW\n"); }
    {
        ppd_sim_work w;
        if (ppd_sim_work_init(&w, &m, &e)) { fprintf(stderr, "%s\n", e.msg); return 2; }
        for (i = 0; i < n; i++) {
            ppd_rng r;
            double th[PPD_NPARAM];
            ppd_sim_info inf;
            ppd_spec_stats st;
            ppd_status s;
            ppd_rng_seed(&r, seed, (uint64_t)i);
            ppd_prior_sample(&r, th);
            s = ppd_simulate(&m, th, x, &w, &inf, &e);
            if (s != PPD_OK) { fails[s]++; continue; }
            if (ppd_spec_stats_compute(&m, x, &st, &e)) { fails[PPD_ERR_INVALID_ARG]++; continue; }
            L[nok] = inf.L6300; R[nok] = inf.L5577 / inf.L6300; F[nok] = st.fwhm; C[nok] = st.centroid;
            EW[nok] = inf.EW; Lstat[nok] = th[4];
            ndbl += st.double_peaked;
            if (fc) {
                fprintf(fc, "%d", i);
                for (k = 0; k < PPD_NPARAM; k++) fprintf(fc, ",%.6g", th[k]);
                fprintf(fc, ",%.6g,%.6g,%.4g,%.4g,%d,%.5g\n", inf.L6300, R[nok], st.fwhm, st.centroid, st.n_peaks, inf.EW);
            }
            nok++;
        }
        ppd_sim_work_free(&w);
    }
    if (fc) fclose(fc);
    printf("calib_sim: %d prior draws (seed %llu), n_ref = %g cm^-3, T_slope = %g, T_max = %g K, T_floor = %g K, norm %d\n", n, seed,
           m.d.n_ref, m.d.T_slope, m.d.T_max, m.d.T_floor, (int)m.d.norm);
    printf("failed draws (redrawn in datasets):");
    for (k = 1; k < PPD_STATUS_COUNT; k++) if (fails[k]) printf(" %s: %ld;", ppd_status_str((ppd_status)k), fails[k]);
    printf(" ok: %d\n\n", nok);
    if (nok == 0) return 4;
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
    }
    printf("| quantity           |       p05 |       p25 |       p50 |       p75 |       p95 | observed LVC range         | inside |\n");
    printf("|--------------------|-----------|-----------|-----------|-----------|-----------|----------------------------|--------|\n");
    row("L_6300 [L_sun]", L, nok, 1e-6, 1e-4, "1e-6..1e-4 (S16, F18)");
    row("L_5577/L_6300", R, nok, 0.125, 1.0, "0.125..1 (R13: 6300/5577 1-8)");
    row("FWHM [km/s]", F, nok, 10.0, 150.0, "10..150 (S16, R13)");
    row("centroid [km/s]", C, nok, -30.0, 0.5, "-30..0 (S16, F18, R13)");
    row("EW(6300) [A]", EW, nok, 0.01, 10.0, "~0.01..10 (not a target)");
    printf("\ndouble-peaked fraction: %.1f%%  (observed LVCs: mostly single-peaked; double peaks are rare, Simon+16)\n",
           100.0 * ndbl / nok);
    free(L); free(x);
    (void)Lstat;
    return 0;
}
