/* =========================================================================
   >>line (implementation)
   ========================================================================= */
/* ---- O I atomic data (see the >>line doc block for references) ---- */
static const double ppd__oi_E[5] = { 0.0, 158.265, 226.977, 15867.862, 33792.583 }; /* cm^-1 */
static const double ppd__oi_g[5] = { 5.0, 3.0, 1.0, 5.0, 1.0 };
#define PPD__C2 1.4387770          /* hc/k, cm K */
#define PPD__HC 1.98644586e-16     /* erg cm */
#define PPD__NPAIR 10
#define PPD__LINE_SIGX 2.27e-22   /* X-ray (1 keV effective) absorption cross-section per H, cm^2 (>>line doc) */
/* transition pairs (u, l), u > l */
static const int ppd__oi_pu[PPD__NPAIR] = { 1, 2, 2, 3, 3, 3, 4, 4, 4, 4 };
static const int ppd__oi_pl[PPD__NPAIR] = { 0, 0, 1, 0, 1, 2, 0, 1, 2, 3 };
/* A_ul, s^-1 (Stout o_1.tp, NIST 2014, M1+E2 summed); 5->3 (1S0->3P0) is J=0-0, zero */
static const double ppd__oi_Apair[PPD__NPAIR] = {
    8.91e-5, 1.34e-10, 1.75e-5, 5.651e-3, 1.823e-3, 8.60e-7, 2.42e-4, 7.54e-2, 0.0, 1.26 };
/* Bell, Berrington & Thomas 1998 (Stout o_1.coll), within 3P */
static const double ppd__ups_fs_T[10] = { 50, 100, 200, 500, 1000, 2000, 3000, 5000, 7000, 10000 };
static const double ppd__ups_fs[3][10] = {
    { 8.34e-4, 1.26e-3, 1.79e-3, 2.58e-3, 3.35e-3, 4.61e-3, 5.93e-3, 6.97e-3, 8.00e-3, 9.04e-3 },
    { 3.23e-4, 5.00e-4, 7.34e-4, 1.12e-3, 1.49e-3, 2.08e-3, 2.64e-3, 3.40e-3, 4.17e-3, 4.93e-3 },
    { 2.74e-7, 8.92e-7, 2.78e-6, 1.05e-5, 2.38e-5, 4.62e-5, 6.98e-5, 1.93e-4, 3.16e-4, 4.39e-4 } };
/* Barklem 2007 (Stout o_1.coll), to 1D2 and 1S0; pairs 3..9 in ppd__oi_pu/pl order */
static const double ppd__ups_b_T[7] = { 1000, 3000, 5000, 8000, 12000, 20000, 50000 };
static const double ppd__ups_b[7][7] = {
    { 8.61e-4, 1.91e-2, 5.44e-2, 1.12e-1, 1.83e-1, 3.03e-1, 5.54e-1 },
    { 5.16e-4, 1.14e-2, 3.26e-2, 6.69e-2, 1.10e-1, 1.82e-1, 3.33e-1 },
    { 1.72e-4, 3.82e-3, 1.09e-2, 2.23e-2, 3.67e-2, 6.06e-2, 1.11e-1 },
    { 1.22e-2, 1.48e-2, 2.10e-2, 3.03e-2, 4.01e-2, 5.44e-2, 8.05e-2 },
    { 7.35e-3, 8.90e-3, 1.26e-2, 1.82e-2, 2.41e-2, 3.26e-2, 4.83e-2 },
    { 2.45e-3, 2.97e-3, 4.20e-3, 6.05e-3, 8.03e-3, 1.09e-2, 1.61e-2 },
    { 5.55e-2, 7.16e-2, 8.83e-2, 1.07e-1, 1.26e-1, 1.53e-1, 2.28e-1 } };
/* H-atom de-excitation within 3P (Abrahamsson et al. 2007), cm^3/s */
static const double ppd__qh_fs_T[18] = { 20, 35, 50, 70, 100, 150, 200, 250, 300, 350, 400, 450, 500,
                                         600, 700, 800, 900, 1000 };
static const double ppd__qh_fs[3][18] = {
    { 2.60e-10, 2.80e-10, 3.00e-10, 3.20e-10, 3.60e-10, 4.20e-10, 4.70e-10, 5.20e-10, 5.60e-10,
      6.00e-10, 6.40e-10, 6.70e-10, 7.00e-10, 7.60e-10, 8.10e-10, 8.50e-10, 8.80e-10, 9.20e-10 },
    { 8.50e-11, 2.60e-10, 2.70e-10, 2.90e-10, 3.20e-10, 3.60e-10, 4.10e-10, 4.50e-10, 4.80e-10,
      5.10e-10, 5.40e-10, 5.70e-10, 5.90e-10, 6.40e-10, 6.80e-10, 7.10e-10, 7.40e-10, 7.60e-10 },
    { 1.80e-10, 2.10e-10, 2.40e-10, 3.30e-10, 4.40e-10, 5.80e-10, 6.80e-10, 7.60e-10, 8.20e-10,
      8.70e-10, 9.10e-10, 9.40e-10, 9.60e-10, 1.00e-09, 1.00e-09, 1.00e-09, 1.10e-09, 1.10e-09 } };
/* H-atom de-excitation 1D2 -> 3P2,1,0 (Krems, Jamieson & Dalgarno 2006), cm^3/s */
static const double ppd__qh_d_T[14] = { 100, 200, 300, 500, 700, 1000, 2000, 3000, 4000, 5000, 6000,
                                        7000, 8000, 10000 };
static const double ppd__qh_d[3][14] = {
    { 1.57e-13, 2.69e-13, 3.24e-13, 3.80e-13, 4.12e-13, 4.44e-13, 5.21e-13, 5.72e-13, 6.06e-13,
      6.22e-13, 6.28e-13, 6.22e-13, 6.11e-13, 5.83e-13 },
    { 9.43e-14, 1.62e-13, 1.95e-13, 2.28e-13, 2.47e-13, 2.67e-13, 3.13e-13, 3.43e-13, 3.63e-13,
      3.73e-13, 3.77e-13, 3.73e-13, 3.67e-13, 3.50e-13 },
    { 3.14e-14, 5.39e-14, 6.49e-14, 7.60e-14, 8.23e-14, 8.89e-14, 1.04e-13, 1.14e-13, 1.21e-13,
      1.24e-13, 1.26e-13, 1.24e-13, 1.22e-13, 1.17e-13 } };

/* log-log interpolation in a table, end values held */
static double ppd__line_loglog(const double *xt, const double *yt, int n, double x) {
    int lo = 0, hi = n - 1;
    double w;
    if (x <= xt[0]) return yt[0];
    if (x >= xt[n - 1]) return yt[n - 1];
    while (hi - lo > 1) { int mid = (lo + hi) / 2; if (xt[mid] <= x) lo = mid; else hi = mid; }
    if (yt[lo] <= 0.0 || yt[hi] <= 0.0) return yt[lo] + (yt[hi] - yt[lo]) * (x - xt[lo]) / (xt[hi] - xt[lo]);
    w = log(x / xt[lo]) / log(xt[hi] / xt[lo]);
    return exp((1.0 - w) * log(yt[lo]) + w * log(yt[hi]));
}

/* electron de-excitation q_ul for pair p: 8.629e-6 Ups/(g_u sqrt T) */
static double ppd__oi_qe_pair(int p, double T) {
    double ups;
    if (p < 3) ups = ppd__line_loglog(ppd__ups_fs_T, ppd__ups_fs[p], 10, T);
    else ups = ppd__line_loglog(ppd__ups_b_T, ppd__ups_b[p - 3], 7, T);
    return 8.629e-6 * ups / (ppd__oi_g[ppd__oi_pu[p]] * sqrt(T));
}
static double ppd__oi_qh_pair(int p, double T) {
    if (p < 3) return ppd__line_loglog(ppd__qh_fs_T, ppd__qh_fs[p], 18, T);
    if (p < 6) return ppd__line_loglog(ppd__qh_d_T, ppd__qh_d[p - 3], 14, T);
    return 0.0;
}
static int ppd__oi_pair(int u, int l) {
    int p;
    for (p = 0; p < PPD__NPAIR; p++) if (ppd__oi_pu[p] == u && ppd__oi_pl[p] == l) return p;
    return -1;
}

/* Solve statistical equilibrium given de-excitation rates qe[p], qh[p] and
   Boltzmann factors bz[i] = exp(-c2 E_i / T). */
static void ppd__oi_solve_A(const double *qe, const double *qh, const double *bz, double ne, double nh0,
                            const double *A, double pop[5]) {
    double R[5][5], M[5][6];
    int i, j, p, k;
    memset(R, 0, sizeof R);
    for (p = 0; p < PPD__NPAIR; p++) {
        int u = ppd__oi_pu[p], l = ppd__oi_pl[p];
        double c = ne * qe[p] + nh0 * qh[p];
        R[u][l] = A[p] + c;
        R[l][u] = c * (ppd__oi_g[u] / ppd__oi_g[l]) * (bz[u] / bz[l]);
    }
    for (i = 0; i < 5; i++) {
        double out = 0.0;
        for (j = 0; j < 5; j++) { M[i][j] = (j == i) ? 0.0 : R[j][i]; out += R[i][j]; }
        M[i][i] = -out;
        M[i][5] = 0.0;
    }
    for (j = 0; j < 5; j++) M[0][j] = 1.0;
    M[0][5] = 1.0;
    for (k = 0; k < 5; k++) {           /* Gaussian elimination, partial pivoting */
        int piv = k;
        for (i = k + 1; i < 5; i++) if (fabs(M[i][k]) > fabs(M[piv][k])) piv = i;
        if (piv != k) for (j = 0; j < 6; j++) { double t = M[k][j]; M[k][j] = M[piv][j]; M[piv][j] = t; }
        for (i = k + 1; i < 5; i++) {
            double f = M[i][k] / M[k][k];
            if (f == 0.0) continue;
            for (j = k; j < 6; j++) M[i][j] -= f * M[k][j];
        }
    }
    for (i = 4; i >= 0; i--) {
        double s = M[i][5];
        for (j = i + 1; j < 5; j++) s -= M[i][j] * pop[j];
        pop[i] = s / M[i][i];
        if (pop[i] < 0.0) pop[i] = 0.0;   /* rounding at e^-100 levels */
    }
}

static void ppd__oi_solve(const double *qe, const double *qh, const double *bz, double ne, double nh0,
                          double pop[5]) {
    ppd__oi_solve_A(qe, qh, bz, ne, nh0, ppd__oi_Apair, pop);
}
/* LVG (Sobolev) escape probability of a line of optical depth tau: (1 - e^-tau)/tau */
PPD_API double ppd_escape_beta(double tau) {
    if (isnan(tau)) return tau;   /* a broken optical depth stays visible, not "thin" */
    if (!(tau > 1e-6)) return tau > -1e-6 ? 1.0 - 0.5 * tau : 1.0;   /* thin (a maser, tau < 0, is not trapped) */
    return -expm1(-tau) / tau;
}
/* Sobolev optical depth of pair p: (A lambda^3 / 8 pi)((g_u/g_l) n_l - n_u) / |dv/dl|, i.e.
   (g_u/g_l) n_l (1 - g_l n_u / (g_u n_l)) with stimulated emission */
PPD_API double ppd_oi_sobolev_tau(int u, int l, double n_l, double n_u, double dvdl) {
    double lam, gu, gl;
    int p = ppd__oi_pair(u, l);
    if (isnan(dvdl) || isnan(n_l) || isnan(n_u)) return NAN;
    if (p < 0 || !(dvdl > 0)) return 0.0;
    lam = 1.0 / (ppd__oi_E[u] - ppd__oi_E[l]);
    gu = ppd__oi_g[u]; gl = ppd__oi_g[l];
    /* (g_u/g_l) n_l - n_u: an empty lower level gives -n_u (inverted, tau < 0) */
    return ppd__oi_Apair[p] * lam * lam * lam / (8.0 * PPD__PI) * ((gu / gl) * n_l - n_u) / dvdl;
}
/* Level populations with the fine-structure lines (pairs 0-2: 63, 44, 145 um)
   trapped: A -> beta A, beta from the Sobolev tau of the current populations,
   two fixed-point passes from the optically thin solution. nO: O0 density,
   cm^-3; dvdl <= 0: thin. beta[3] (may be NULL) gets the escape probabilities. */
static void ppd__oi_solve_trap(const double *qe, const double *qh, const double *bz, double ne, double nh0, double nO,
                               double dvdl, double pop[5], double *beta) {
    double A[PPD__NPAIR];
    int it, p;
    ppd__oi_solve(qe, qh, bz, ne, nh0, pop);
    if (beta) beta[0] = beta[1] = beta[2] = 1.0;
    if (!(dvdl > 0) || !(nO > 0)) return;
    memcpy(A, ppd__oi_Apair, sizeof A);
    for (it = 0; it < 2; it++) {
        for (p = 0; p < 3; p++) {
            int u = ppd__oi_pu[p], l = ppd__oi_pl[p];
            double b = ppd_escape_beta(pop[l] > 0 ? ppd_oi_sobolev_tau(u, l, nO * pop[l], nO * pop[u], dvdl) : 0.0);
            A[p] = ppd__oi_Apair[p] * b;
            if (beta) beta[p] = b;
        }
        ppd__oi_solve_A(qe, qh, bz, ne, nh0, A, pop);
    }
}

static void ppd__oi_bz(double T, double bz[5]) {
    int i;
    for (i = 0; i < 5; i++) bz[i] = exp(-PPD__C2 * ppd__oi_E[i] / T);
}

PPD_API double ppd_oi_A(int u, int l) {
    int p = ppd__oi_pair(u, l);
    return p < 0 ? 0.0 : ppd__oi_Apair[p];
}
PPD_API double ppd_oi_energy(int level) { return (level >= 0 && level < 5) ? ppd__oi_E[level] : 0.0; }
PPD_API double ppd_oi_qe(int u, int l, double T) {
    int p = ppd__oi_pair(u, l);
    return (p < 0 || !(T > 0)) ? 0.0 : ppd__oi_qe_pair(p, T);
}
PPD_API double ppd_oi_qh(int u, int l, double T) {
    int p = ppd__oi_pair(u, l);
    return (p < 0 || !(T > 0)) ? 0.0 : ppd__oi_qh_pair(p, T);
}
PPD_API void ppd_oi_lte(double T, double pop[5]) {
    double z = 0.0; int i;
    for (i = 0; i < 5; i++) { pop[i] = ppd__oi_g[i] * exp(-PPD__C2 * ppd__oi_E[i] / T); z += pop[i]; }
    for (i = 0; i < 5; i++) pop[i] /= z;
}
PPD_API double ppd_oi_ncrit(int level, double T) {
    double a = 0.0, q = 0.0; int p;
    if (level != 3 && level != 4) return NAN;
    for (p = 0; p < PPD__NPAIR; p++)
        if (ppd__oi_pu[p] == level) { a += ppd__oi_Apair[p]; q += ppd__oi_qe_pair(p, T); }
    return a / q;
}
PPD_API ppd_status ppd_oi_populations(double T, double n_e, double n_H0, double pop[5], ppd_err *err) {
    double qe[PPD__NPAIR], qh[PPD__NPAIR], bz[5];
    int p;
    if (!(T > 0) || !isfinite(T)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "oi: T = %g K, want > 0", T);
    if (!(n_e >= 0) || !(n_H0 >= 0) || !isfinite(n_e) || !isfinite(n_H0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "oi: n_e = %g, n_H0 = %g, want finite >= 0", n_e, n_H0);
    for (p = 0; p < PPD__NPAIR; p++) { qe[p] = ppd__oi_qe_pair(p, T); qh[p] = ppd__oi_qh_pair(p, T); }
    ppd__oi_bz(T, bz);
    ppd__oi_solve(qe, qh, bz, n_e, n_H0, pop);
    return PPD_OK;
}

/* ---- ionisation rates (cm^3/s) ---- */
static double ppd__alpha_B(double T) { return 2.59e-13 * pow(T / 1e4, -0.7); }
static double ppd__ln_beta_H(double T) {   /* Cen 1992, ln */
    return log(5.85e-11 * sqrt(T) / (1.0 + sqrt(T / 1e5))) - 157809.1 / T;
}
static double ppd__alpha_C(double T) { return 4.67e-12 * pow(300.0 / T, 0.60); }
static double ppd__alpha_O(double T) { return 3.25e-12 * pow(300.0 / T, 0.66); }
static double ppd__k_r(double T) { double t4 = T / 1e4; return 2.08e-9 * pow(t4, 0.405) + 1.11e-11 * pow(t4, -0.458); }
static double ppd__k_f(double T) {
    double t4 = T / 1e4;
    return (1.26e-9 * pow(t4, 0.517) + 4.25e-10 * pow(t4, 0.00669)) * exp(-227.0 / T);
}

/* ---- thermal-balance coefficients (references in the >>line doc block) ---- */
#define PPD__EV 1.602176634e-12
#define PPD__CII_A 2.29e-6          /* C+ 2P3/2 -> 2P1/2, s^-1 */
#define PPD__CII_E 63.395           /* cm^-1 (91.21 K) */
/* ln of Ly alpha collisional-excitation cooling, erg cm^3 s^-1 (times n_e n_H0), Cen 1992 */
static double ppd__ln_lya(double T) { return log(7.5e-19 / (1.0 + sqrt(T / 1e5))) - 118348.0 / T; }
/* recombination cooling, erg cm^3 s^-1 (times n_e n_H+), Cen 1992 */
static double ppd__rec_cool(double T) { return 8.70e-27 * sqrt(T) * pow(T / 1e3, -0.2) / (1.0 + pow(T / 1e6, 0.7)); }
/* ln of collisional-ionisation cooling, erg cm^3 s^-1 (times n_e n_H0), Cen 1992 */
static double ppd__ln_cion(double T) { return log(1.27e-21 * sqrt(T) / (1.0 + sqrt(T / 1e5))) - 157809.1 / T; }
/* free-free, erg cm^3 s^-1 (times n_e n_H+), g_ff = 1.3 (Spitzer 1978; Cen 1992 form) */
static double ppd__ff_cool(double T) { return 1.42e-27 * 1.3 * sqrt(T); }
/* C+ de-excitation, cm^3 s^-1: electrons and H atoms (Hollenbach & McKee 1989, Table 8) */
static double ppd__cii_ge(double T) { return 2.8e-7 * pow(T / 100.0, -0.5); }
static double ppd__cii_gh(double T) { return 8.0e-10 * pow(T / 100.0, 0.07); }

/* ---- rate table in ln T ---- */
#define PPD__TAB_N 1024
#define PPD__TAB_T0 30.0
#define PPD__TAB_T1 1.0e5
enum { PPD__R_QE = 0, PPD__R_QH = 10, PPD__R_AB = 20, PPD__R_LBH, PPD__R_AC, PPD__R_AO, PPD__R_KF, PPD__R_KR,
       PPD__R_LLYA, PPD__R_REC, PPD__R_LCI, PPD__R_FF, PPD__R_T07, PPD__R_CGE, PPD__R_CGH, PPD__R_N };

/* exact rates at T (beta_H, Ly alpha and collisional ionisation as logarithms) */
static void ppd__line_rates_exact(double T, double *r) {
    int p;
    for (p = 0; p < PPD__NPAIR; p++) { r[PPD__R_QE + p] = ppd__oi_qe_pair(p, T); r[PPD__R_QH + p] = ppd__oi_qh_pair(p, T); }
    r[PPD__R_AB] = ppd__alpha_B(T);
    r[PPD__R_LBH] = ppd__ln_beta_H(T);
    r[PPD__R_AC] = ppd__alpha_C(T);
    r[PPD__R_AO] = ppd__alpha_O(T);
    r[PPD__R_KF] = ppd__k_f(T);
    r[PPD__R_KR] = ppd__k_r(T);
    r[PPD__R_LLYA] = ppd__ln_lya(T);
    r[PPD__R_REC] = ppd__rec_cool(T);
    r[PPD__R_LCI] = ppd__ln_cion(T);
    r[PPD__R_FF] = ppd__ff_cool(T);
    r[PPD__R_T07] = pow(T / 1e4, 0.7);
    r[PPD__R_CGE] = ppd__cii_ge(T);
    r[PPD__R_CGH] = ppd__cii_gh(T);
}
static void ppd__line_rates_exp(double *r) {
    r[PPD__R_LBH] = exp(r[PPD__R_LBH]);
    r[PPD__R_LLYA] = exp(r[PPD__R_LLYA]);
    r[PPD__R_LCI] = exp(r[PPD__R_LCI]);
}
static void ppd__line_tab_build(double *tab) {
    int i;
    double l0 = log(PPD__TAB_T0), dl = (log(PPD__TAB_T1) - l0) / (PPD__TAB_N - 1);
    for (i = 0; i < PPD__TAB_N; i++) ppd__line_rates_exact(exp(l0 + dl * i), tab + (size_t)i * PPD__R_N);
}
/* interpolated rates at T into out[PPD__R_N] (logarithmic entries exponentiated) */
static void ppd__line_tab_eval(const double *tab, double T, double *out) {
    double l0 = log(PPD__TAB_T0), dl = (log(PPD__TAB_T1) - l0) / (PPD__TAB_N - 1);
    double u = (log(T) - l0) / dl, f;
    int i, k;
    const double *a, *b;
    if (!(u > 0)) u = 0;   /* also NaN */
    if (u > PPD__TAB_N - 1.000001) u = PPD__TAB_N - 1.000001;
    i = (int)u; f = u - i;
    a = tab + (size_t)i * PPD__R_N; b = a + PPD__R_N;
    for (k = 0; k < PPD__R_N; k++) out[k] = a[k] + f * (b[k] - a[k]);
    ppd__line_rates_exp(out);
}

/* ---- thermal balance: every heating and cooling term of one cell ---- */
PPD_API double ppd_xray_fheat(double xe) {
    double x = xe < 1e-4 ? 1e-4 : (xe > 1.0 ? 1.0 : xe);
    return 0.9971 * (1.0 - pow(1.0 - pow(x, 0.2663), 1.3163));
}
PPD_API double ppd_xray_fion(double xe) {
    double x = xe < 1e-4 ? 1e-4 : (xe > 1.0 ? 1.0 : xe);
    return 0.3908 * pow(1.0 - pow(x, 0.4092), 1.7592);
}
static double ppd__pe_eps(double psi, double t07) {
    return 4.87e-2 / (1.0 + 4.0e-3 * pow(psi, 0.73)) + 3.65e-2 * t07 / (1.0 + 2.0e-4 * psi);
}
PPD_API double ppd_pe_efficiency(double G0, double T, double ne) {
    double psi = ne > 0 ? G0 * sqrt(T) / ne : HUGE_VAL;
    if (!(T > 0) || !(G0 >= 0)) return NAN;
    return isinf(psi) ? 0.0 : ppd__pe_eps(psi, pow(T / 1e4, 0.7));
}
/* rt: rates at s->T from ppd__line_rates_exact (+exp) or the table */
static void ppd__therm_terms(const ppd_line_desc *d, const ppd_thermal_state *s, const double *rt, ppd_thermal_rates *r) {
    double T = s->T, nH = s->nH, x = s->x, ne = s->ne, nH0 = nH * (1.0 - x), np = nH * x, bz[5], pop[5], it, o, e;
    double ncp, cul, clu, fu;
    int p;
    memset(r, 0, sizeof *r);
    /* heating */
    r->h_xray = ppd_xray_fheat(ne / nH) * s->FX;
    r->h_euv = s->euv_ion * d->E_euv_exc * PPD__EV;
    if (s->G0 > 0 && d->f_dust > 0)
        r->h_pe = 1e-24 * d->f_dust * s->G0 * (ne > 0 ? ppd__pe_eps(s->G0 * sqrt(T) / ne, rt[PPD__R_T07]) : 0.0);
    /* O I: all ten lines of the 5-level atom */
    it = PPD__C2 / T;
    /* exponents capped at 650 so that the Boltzmann ratios of ppd__oi_solve
       stay finite below ~75 K (the capped levels then hold < e^-600) */
    bz[0] = 1.0;
    for (p = 1; p < 5; p++) bz[p] = exp(-PPD__MIN(it * ppd__oi_E[p], 650.0));
    o = d->o_abund * s->fO0;
    {
        double beta[3] = { 1.0, 1.0, 1.0 };
        ppd__oi_solve_trap(rt + PPD__R_QE, rt + PPD__R_QH, bz, ne, nH0, o * nH, d->fs_escape ? s->dvdl : 0.0, pop, beta);
        for (p = 0; p < PPD__NPAIR; p++) {   /* escaping photons only: beta A for the trapped lines */
            e = o * pop[ppd__oi_pu[p]] * ppd__oi_Apair[p] * (p < 3 ? beta[p] : 1.0) * PPD__HC *
                (ppd__oi_E[ppd__oi_pu[p]] - ppd__oi_E[ppd__oi_pl[p]]);
        r->c_oi += e;
        if (p == 3) r->c_oi6300 = e;
        if (p == 0) r->c_oi63 = e;
        }
    }
    /* [C II] 158 um: two-level atom, g = 2, 4 */
    ncp = d->c_abund * s->fCp;
    if (ncp > 0) {
        cul = ne * rt[PPD__R_CGE] + nH0 * rt[PPD__R_CGH];
        clu = 2.0 * cul * exp(-it * PPD__CII_E);
        fu = clu / (clu + cul + PPD__CII_A);
        r->c_cii = ncp * fu * PPD__CII_A * PPD__HC * PPD__CII_E;
    }
    /* hydrogen: Ly alpha, recombination, collisional ionisation, free-free (per H: / nH) */
    r->c_lya = rt[PPD__R_LLYA] * ne * (1.0 - x);
    r->c_rec = rt[PPD__R_REC] * ne * x;
    r->c_cion = rt[PPD__R_LCI] * ne * (1.0 - x);
    r->c_ff = rt[PPD__R_FF] * ne * x;
    (void)np;
    /* P dV work of the flow: particles per H = 1 + He/H (0.1) + electrons */
    e = (1.1 + ne / nH) * PPD_LINE_KB * T * s->dlnrho_dt;
    if (d->flow_work == PPD_FLOW_WORK_NONE) e = 0.0;
    if (e < 0) r->c_adiab = -e; else r->h_comp = e;
    if (d->flow_work == PPD_FLOW_WORK_ISOTHERMAL) {   /* the work that holds the wind at T_wind: */
        double iso = -(1.1 + ne / nH) * PPD_LINE_KB * s->T_wind * s->dlnrho_dt;   /* heats where it expands, */
        if (iso >= 0) r->h_comp += iso; else r->c_adiab -= iso;                   /* cools where compressed */
    }
    r->heat = r->h_xray + r->h_euv + r->h_pe + r->h_comp;
    r->cool = r->c_oi + r->c_cii + r->c_lya + r->c_rec + r->c_cion + r->c_ff + r->c_adiab;
}

PPD_API ppd_status ppd_thermal_rates_eval(const ppd_line_desc *d, const ppd_thermal_state *s, ppd_thermal_rates *r,
                                          ppd_err *err) {
    ppd_line_desc dd;
    double rt[PPD__R_N];
    if (!s || !r) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "thermal_rates: NULL argument");
    if (d) dd = *d; else memset(&dd, 0, sizeof dd);
    PPD__TRY(ppd_line_desc_defaults(&dd, err));
    if (!(s->T > 0) || !isfinite(s->T) || !(s->nH > 0) || !isfinite(s->nH) || !(s->x >= 0 && s->x <= 1) ||
        !(s->ne >= 0) || !isfinite(s->ne) || !(s->fO0 >= 0 && s->fO0 <= 1) || !(s->fCp >= 0 && s->fCp <= 1) ||
        !(s->FX >= 0) || !isfinite(s->FX) || !(s->euv_ion >= 0) || !isfinite(s->euv_ion) || !(s->G0 >= 0) ||
        !isfinite(s->G0) || !isfinite(s->dlnrho_dt) || !(s->T_wind >= 0) || !isfinite(s->T_wind) || !(s->dvdl >= 0) ||
        !isfinite(s->dvdl))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "thermal_rates: T %g nH %g x %g ne %g fO0 %g fC+ %g FX %g euv %g G0 %g dlnrho/dt %g T_wind %g "
                           "dv/dl %g: want T, nH > 0, fractions in [0, 1], the rest finite >= 0", s->T, s->nH, s->x, s->ne,
                           s->fO0, s->fCp, s->FX, s->euv_ion, s->G0, s->dlnrho_dt, s->T_wind, s->dvdl);
    ppd__line_rates_exact(s->T, rt);
    ppd__line_rates_exp(rt);
    ppd__therm_terms(&dd, s, rt, r);
    return PPD_OK;
}

/* ---- desc ---- */
PPD_API ppd_status ppd_line_desc_defaults(ppd_line_desc *d, ppd_err *err) {
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: desc is NULL");
    if (d->n_rays == 0) d->n_rays = d->paper_rays ? 361 : 48;
    if (d->n_r == 0) d->n_r = 96;
    if (d->r_min_au == 0) d->r_min_au = 0.04;
    if (d->r_max_au == 0) d->r_max_au = 4.0;
    if (d->R_out_au == 0) d->R_out_au = d->r_max_au;
    if (d->n_bins == 0) d->n_bins = 4000;
    if (d->v_max == 0) d->v_max = 250.0;
    if (d->sigma_inst == 0) d->sigma_inst = 8.0;
    if (d->n_tclass == 0) d->n_tclass = 24;
    if (d->n_phi == 0) d->n_phi = 16;
    if (d->o_abund == 0) d->o_abund = 4.9e-4;
    if (d->c_abund == 0) d->c_abund = 2.7e-4;
    if (d->f_dust == 0) d->f_dust = 0.1;
    if (d->T_eff_star == 0) d->T_eff_star = 4000.0;
    if (d->E_euv_exc == 0) d->E_euv_exc = 3.0;
    if (d->fs_escape != 0 && d->fs_escape != 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: fs_escape = %d, want 0 (thin) or 1 (LVG escape)", d->fs_escape);
    if (!(d->xray_h_au >= 0 && d->xray_h_au <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: xray_h_au = %g, want 0 (the star) .. 1 au", d->xray_h_au);
    if (d->flow_work < PPD_FLOW_WORK_LOCAL || d->flow_work > PPD_FLOW_WORK_NONE)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: flow_work = %d, want 0 (local), 1 (isothermal) or 2 (none)",
                           d->flow_work);
    if (d->n_rays < 3) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_rays = %d, want >= 3", d->n_rays);
    if (d->n_r < 1 || d->n_r > 100000) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_r = %d, want 1..1e5", d->n_r);
    if (!(d->r_min_au > 0) || !(d->r_max_au > d->r_min_au))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: r_min_au = %g, r_max_au = %g, want 0 < r_min < r_max",
                           d->r_min_au, d->r_max_au);
    if (!(d->R_out_au > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: R_out_au = %g, want > 0", d->R_out_au);
    if (d->n_bins < 2) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_bins = %d, want >= 2", d->n_bins);
    if (!(d->v_max > 0) || !isfinite(d->v_max))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: v_max = %g km/s, want > 0", d->v_max);
    if (!(d->sigma_inst > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: sigma_inst = %g, want > 0", d->sigma_inst);
    if (d->n_tclass < 1 || d->n_tclass > 256)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_tclass = %d, want 1..256", d->n_tclass);
    if (d->n_phi < 1 || d->n_phi > 256) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: n_phi = %d, want 1..256", d->n_phi);
    if (!(d->E_euv_exc > 0) || !isfinite(d->E_euv_exc))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: E_euv_exc = %g eV, want > 0", d->E_euv_exc);
    if (!(d->o_abund > 0) || !(d->c_abund >= 0) || !(d->f_dust >= 0) || !(d->T_eff_star > 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: abundances / f_dust / T_eff_star must be positive");
    return PPD_OK;
}

PPD_API void ppd_line_src_defaults(ppd_line_src *s) {
    memset(s, 0, sizeof *s);
    s->R_in_au = 0.05; s->M_star = 1.0; s->n_ref = 5e8; s->T_ref = 8000.0; s->T_slope = 1.0;
    s->T_max = 1e4; s->T_floor = 30.0; s->L_stell = 1.0; s->L_FUV = 3e31; s->Phi_EUV = 3e41; s->L_X = 2e30;
}

#define PPD__TCL_LO 30.0
#define PPD__TCL_HI 3.0e4
#define PPD__SIGTH(T) (sqrt(PPD_LINE_KB * (T) / (15.999 * 1.66053907e-24)) * 1e-5)   /* km/s */
#define PPD__RAYW 14   /* per-ray scratch doubles per cell */

PPD_API void ppd_line_work_destroy(ppd_line_work *w) {
    if (!w) return;
    ppd_free(&w->allocator, w->cells); ppd_free(&w->allocator, w->r_edge); ppd_free(&w->allocator, w->ray_buf);
    ppd_free(&w->allocator, w->tab); ppd_free(&w->allocator, w->hist); ppd_free(&w->allocator, w->acc);
    ppd_free(&w->allocator, w->tmp); ppd_free(&w->allocator, w->kern); ppd_free(&w->allocator, w->herm);
    memset(w, 0, sizeof *w);
}

PPD_API ppd_status ppd_line_work_create(ppd_line_work *w, const ppd_line_desc *desc, ppd_err *err) {
    ppd_line_desc d;
    double dv, sig_max, hq;
    int i, m, kmax;
    if (!w) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line: work is NULL");
    memset(w, 0, sizeof *w);
    if (desc) d = *desc; else memset(&d, 0, sizeof d);
    PPD__TRY(ppd_line_desc_defaults(&d, err));
    w->d = d;
    w->allocator = d.allocator;
    dv = 2.0 * d.v_max / d.n_bins;
    m = 1;
    if (!d.no_instrument) {
        hq = d.sigma_inst / 16.0;
        m = (int)floor(hq / dv + 1e-9);
        if (m < 1) m = 1;
        if (m > 64) m = 64;
        while (d.n_bins % m) m--;
    }
    w->m_sub = m;
    w->h_int = m * dv;
    sig_max = d.no_thermal ? 0.0 : PPD__SIGTH(PPD__TCL_HI);
    if (!d.no_instrument) sig_max = sqrt(sig_max * sig_max + d.sigma_inst * d.sigma_inst);
    kmax = (int)ceil(6.0 * sig_max / w->h_int) + 1;
    w->pad = kmax + 2;
    w->n_int = d.n_bins / m + 2 * w->pad;
    w->v0_int = -d.v_max - w->pad * w->h_int;
    w->cap_cells = d.n_rays * d.n_r;
    w->cells = (ppd_line_cell *)ppd_malloc(&w->allocator, sizeof(ppd_line_cell) * (size_t)w->cap_cells);
    w->r_edge = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(d.n_r + 1));
    w->ray_buf = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(PPD__RAYW * d.n_r + 8));
    w->tab = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)PPD__TAB_N * PPD__R_N);
    w->hist = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(d.n_tclass + 1) * (size_t)(w->n_int + 2));
    w->acc = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)w->n_int);
    w->tmp = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)w->n_int);
    w->kern = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(2 * kmax + 3));
    w->herm = (double *)ppd_malloc(&w->allocator, sizeof(double) * (size_t)(3 * m));
    if (!w->cells || !w->r_edge || !w->ray_buf || !w->tab || !w->hist || !w->acc || !w->tmp || !w->kern || !w->herm) {
        ppd_line_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line: workspace allocation failed (n_rays %d, n_r %d, n_bins %d)",
                           d.n_rays, d.n_r, d.n_bins);
    }
    for (i = 0; i <= d.n_r; i++) w->r_edge[i] = d.r_min_au * pow(d.r_max_au / d.r_min_au, (double)i / d.n_r);
    ppd__line_tab_build(w->tab);
    for (i = 0; i < m; i++) {   /* Hermite basis differences over sub-bin i */
        double t0 = (double)i / m, t1 = (double)(i + 1) / m;
#define PPD__H01(t) ((3.0 - 2.0 * (t)) * (t) * (t))
#define PPD__H10(t) ((t) * ((t) - 1.0) * ((t) - 1.0))
#define PPD__H11(t) ((t) * (t) * ((t) - 1.0))
        w->herm[3 * i + 0] = PPD__H01(t1) - PPD__H01(t0);
        w->herm[3 * i + 1] = PPD__H10(t1) - PPD__H10(t0);
        w->herm[3 * i + 2] = PPD__H11(t1) - PPD__H11(t0);
#undef PPD__H01
#undef PPD__H10
#undef PPD__H11
    }
    return PPD_OK;
}

PPD_API double ppd_line_vbin(const ppd_line_desc *d, int k) {
    double dv = 2.0 * d->v_max / d->n_bins;
    return -d->v_max + (k + 0.5) * dv;
}

static int ppd__line_class(const ppd_line_work *w, double T) {
    int nt = w->d.n_tclass, c;
    double u;
    if (w->d.no_thermal || !(T > 0)) return nt;
    if (nt == 1) return 0;
    u = log(T / PPD__TCL_LO) / log(PPD__TCL_HI / PPD__TCL_LO) * (nt - 1);
    c = (int)floor(u + 0.5);
    if (c < 0) c = 0;
    if (c > nt - 1) c = nt - 1;
    return c;
}
static double ppd__line_class_T(const ppd_line_work *w, int c) {
    int nt = w->d.n_tclass;
    if (c >= nt) return 0.0;
    if (nt == 1) return sqrt(PPD__TCL_LO * PPD__TCL_HI);
    return PPD__TCL_LO * pow(PPD__TCL_HI / PPD__TCL_LO, (double)c / (nt - 1));
}
PPD_API double ppd_line_tclass(const ppd_line_work *w, double T) {
    return ppd__line_class_T(w, ppd__line_class(w, T));
}

PPD_API double ppd_line_continuum(double L_stell, double T_eff) {
    double lam = PPD_LINE_LAMBDA_6300 * 1e-8, c = 2.99792458e10, h = 6.62607015e-27, sb = 5.670374419e-5;
    double x = h * c / (lam * PPD_LINE_KB * T_eff);
    double Blam = 2.0 * h * c * c / (lam * lam * lam * lam * lam) / expm1(x);
    double frac_per_cm = PPD__PI * Blam / (sb * T_eff * T_eff * T_eff * T_eff);
    return L_stell * frac_per_cm * lam / PPD_LINE_CLIGHT_KMS;
}

/* ---- radiation march along one ray ----
   Cell arrays (n): rc [cm], dr [cm] (covered path), nH (0 = empty), T.
   Writes x, ne, fO0, N[n+1]. */
typedef struct ppd__cellpar {
    double nH, tau, pv0, zeta, gc, xc, ab, bh, ac;   /* per-cell constants of the H balance */
} ppd__cellpar;

static double ppd__line_ne(const ppd__cellpar *c, double x) {
    double a = c->nH * x, b = c->nH * c->xc, g = c->gc, ne;
    if (g > 0 && b > 0) {
        double bq = g - a * c->ac, disc = bq * bq + 4.0 * c->ac * (a + b) * g;
        ne = bq >= 0 ? 2.0 * (a + b) * g / (bq + sqrt(disc)) : (-bq + sqrt(disc)) / (2.0 * c->ac);
    } else ne = a;
    return ne > 1e-300 ? ne : 1e-300;
}
/* ln(lhs) - ln(rhs) of the H balance divided by n_e, at y = logit x */
static double ppd__line_hfun(const ppd__cellpar *c, double y, double *xo, double *neo) {
    double e = exp(-y), x = 1.0 / (1.0 + e), xm = e * x, ne, pv, lhs, rhs;
    if (y > 700) { x = 1.0; xm = e; }
    ne = ppd__line_ne(c, x);
    pv = c->tau > 0 ? c->pv0 * (-expm1(-c->tau * xm)) : 0.0;
    lhs = (pv + c->zeta * c->nH * xm) / ne + c->bh * c->nH * xm;
    rhs = c->ab * c->nH * x;
    if (xo) *xo = x;
    if (neo) *neo = ne;
    return log(lhs / rhs);
}
/* Root of the (monotone decreasing) H(y): secant from the previous cell's
   root, safeguarded by a bracket and bisection. |dy| < 1e-8 (x to 1e-8 relative). */
static double ppd__line_solve_y(const ppd__cellpar *c, double yg, double *slope) {
    double ya, fa, yb, fb, lo = -80.0, hi = 60.0, sl = *slope, y, step;
    int it, have_lo = 0, have_hi = 0;
    if (yg < -70) yg = -70;
    if (yg > 50) yg = 50;
    ya = yg; fa = ppd__line_hfun(c, ya, NULL, NULL);
    if (fa == 0) return ya;
    if (fa > 0) { lo = ya; have_lo = 1; } else { hi = ya; have_hi = 1; }
    step = -fa / (sl < -1e-3 ? sl : -1.0);
    if (step > 8) step = 8;
    if (step < -8) step = -8;
    yb = ya + step;
    for (it = 0; it < 200; it++) {
        if (!(yb > lo && yb < hi)) yb = (have_lo && have_hi) ? 0.5 * (lo + hi) : (have_lo ? PPD__MIN(lo + 16.0, 0.5 * (lo + hi)) : PPD__MAX(hi - 16.0, 0.5 * (lo + hi)));
        fb = ppd__line_hfun(c, yb, NULL, NULL);
        if (fb == 0) return yb;
        if (fb > 0) { lo = yb; have_lo = 1; } else { hi = yb; have_hi = 1; }
        if (fabs(yb - ya) < 1e-8 || (have_lo && have_hi && hi - lo < 1e-8)) break;
        if (fb != fa) {
            double s2 = (fb - fa) / (yb - ya);
            if (s2 < 0) *slope = s2;
            y = yb - fb / (s2 < 0 ? s2 : -1.0);
        } else y = 0.5 * (lo + hi);
        ya = yb; fa = fb; yb = y;
    }
    return yb;
}

static void ppd__line_march(const ppd_line_work *w, const ppd_line_src *src, int n, const double *rc,
                            const double *dr, const double *nH, const double *T, double *x, double *ne,
                            double *fO0, double *Nph, const double *fxa) {
    const double sig_h = 6.30e-18, sig_x = PPD__LINE_SIGX, w_ion = 37.0 * 1.602176634e-12, zeta_cr = 1e-17;
    const double F_D = 2.7e-3;
    double N = src->Phi_EUV / (4.0 * PPD__PI), col = 0.0, yprev = -10.0, slope = -1.5, rates[PPD__R_N];
    int i;
    for (i = 0; i < n; i++) {
        ppd__cellpar c;
        double cm, r2, V, y, xi, nei, xm, gam_h, ratio, P;
        if (Nph) Nph[i] = N;
        if (!(nH[i] > 0)) { x[i] = 0.0; if (ne) ne[i] = 0.0; if (fO0) fO0[i] = 1.0; continue; }
        cm = col + 0.5 * nH[i] * dr[i];
        r2 = rc[i] * rc[i];
        V = r2 * dr[i];
        ppd__line_tab_eval(w->tab, T[i], rates);
        c.nH = nH[i];
        c.tau = sig_h * nH[i] * dr[i];
        c.pv0 = N / V;
        c.zeta = zeta_cr + (fxa ? fxa[i] / w_ion : src->L_X / (4.0 * PPD__PI * r2) * sig_x / w_ion * exp(-sig_x * cm));
        c.gc = 3.5e-10 * src->L_FUV / (4.0 * PPD__PI * r2 * F_D) * exp(-3.76 * w->d.f_dust * cm / 1.87e21);
        c.xc = w->d.c_abund;
        c.ab = rates[PPD__R_AB];
        c.bh = rates[PPD__R_LBH];
        c.ac = rates[PPD__R_AC];
        y = ppd__line_solve_y(&c, yprev, &slope);
        yprev = y;
        ppd__line_hfun(&c, y, &xi, &nei);
        xm = exp(-y) * xi;
        /* EUV absorbed in the cell and the per-atom rate */
        P = c.tau > 0 ? N * (-expm1(-c.tau * xm)) : 0.0;
        {
            double z = c.tau * xm, phi = z > 1e-8 ? -expm1(-z) / z : 1.0 - 0.5 * z;
            gam_h = N * sig_h * phi / r2;
        }
        ratio = (rates[PPD__R_KF] * nH[i] * xi + gam_h) / (rates[PPD__R_KR] * nH[i] * xm + rates[PPD__R_AO] * nei);
        x[i] = xi;
        if (ne) ne[i] = nei;
        if (fO0) fO0[i] = 1.0 / (1.0 + ratio);
        N -= P;
        if (N < 0) N = 0;
        col += nH[i] * dr[i];
    }
    if (Nph) Nph[n] = N;
}

/* ---- the thermal-balance march ----
   Same radiation march as ppd__line_march, but every cell's T solves
   heat(T) = cool(T) (ln(heat/cool) = 0 in u = ln T; every evaluation
   re-solves the ionisation at that T), starting from the launch T Tl[i]:
   geometric steps in the direction of the net heating (doubling, from 0.15
   in ln T) until the sign changes, then Illinois regula falsi to |du| < 1e-4.
   The root found is the first one met from the launch T, i.e. the branch a
   parcel launched at Tl relaxes to when the balance has several roots. */
typedef struct ppd__thcell {
    const ppd_line_work *w;
    ppd__cellpar c;
    ppd_thermal_state s;
    double N, V, r2, y, slope, x, ne, xm, P, fO0;
    ppd_thermal_rates r;          /* every term at the last evaluated T (the cell's solution) */
    int nev;
} ppd__thcell;
/* acc += c * every term of r (erg s^-1 per H -> erg s^-1 with c = n_H V) */
static void ppd__therm_acc(ppd_thermal_rates *acc, const ppd_thermal_rates *r, double c) {
    acc->h_xray += c * r->h_xray; acc->h_euv += c * r->h_euv; acc->h_pe += c * r->h_pe; acc->h_comp += c * r->h_comp;
    acc->c_oi += c * r->c_oi; acc->c_oi6300 += c * r->c_oi6300; acc->c_oi63 += c * r->c_oi63; acc->c_cii += c * r->c_cii;
    acc->c_lya += c * r->c_lya; acc->c_rec += c * r->c_rec; acc->c_cion += c * r->c_cion; acc->c_ff += c * r->c_ff;
    acc->c_adiab += c * r->c_adiab; acc->heat += c * r->heat; acc->cool += c * r->cool;
}
static double ppd__line_th_eval(ppd__thcell *q, double u) {
    double T = exp(u), rt[PPD__R_N], z, phi, gam_h, ratio;
    ppd_thermal_rates *r = &q->r;
    ppd__line_tab_eval(q->w->tab, T, rt);
    q->c.ab = rt[PPD__R_AB];
    q->c.bh = rt[PPD__R_LBH];
    q->c.ac = rt[PPD__R_AC];
    q->y = ppd__line_solve_y(&q->c, q->y, &q->slope);
    ppd__line_hfun(&q->c, q->y, &q->x, &q->ne);
    q->xm = exp(-q->y) * q->x;
    q->P = q->c.tau > 0 ? q->N * (-expm1(-q->c.tau * q->xm)) : 0.0;
    z = q->c.tau * q->xm;
    phi = z > 1e-8 ? -expm1(-z) / z : 1.0 - 0.5 * z;
    gam_h = q->N * 6.30e-18 * phi / q->r2;
    ratio = (rt[PPD__R_KF] * q->c.nH * q->x + gam_h) / (rt[PPD__R_KR] * q->c.nH * q->xm + rt[PPD__R_AO] * q->ne);
    q->fO0 = 1.0 / (1.0 + ratio);
    q->s.T = T;
    q->s.x = q->x;
    q->s.ne = q->ne;
    q->s.fO0 = q->fO0;
    q->s.fCp = q->c.gc > 0 ? q->c.gc / (q->c.gc + q->c.ac * q->ne) : 0.0;
    q->s.euv_ion = q->P / (q->V * q->c.nH);
    ppd__therm_terms(&q->w->d, &q->s, rt, r);
    q->nev++;
    return log((r->heat + 1e-300) / (r->cool + 1e-300));
}
#define PPD__TH_FTOL 2e-3   /* |ln(heat/cool)| accepted as balanced */
/* Illinois regula falsi on a bracket (fa, fb of opposite signs); returns the
   last evaluated point (the cell state is at it). *sl: slope estimate. */
static double ppd__line_th_illinois(ppd__thcell *q, double ua, double fa, double ub, double fb, double *sl) {
    double uc = ub;
    int it, side = 0;
    for (it = 0; it < 60; it++) {
        double fc;
        uc = (ua * fb - ub * fa) / (fb - fa);
        if (!(uc > PPD__MIN(ua, ub) && uc < PPD__MAX(ua, ub))) uc = 0.5 * (ua + ub);
        fc = ppd__line_th_eval(q, uc);
        if (ub != ua) *sl = (fb - fa) / (ub - ua);
        if (fabs(fc) < PPD__TH_FTOL || fabs(ub - ua) < 1e-4) return uc;
        ppd__illinois_keep(&ua, &fa, &ub, &fb, uc, fc, (fc > 0) == (fb > 0), &side);
    }
    return uc;
}
/* The root met first from the launch T: geometric steps (doubling from 0.15
   in ln T) in the direction of the net heating until the sign changes. */
static double ppd__line_th_launch(ppd__thcell *q, double Tl, double *sl) {
    const double ulo = log(PPD__TAB_T0), uhi = log(PPD__TAB_T1);
    double ua = log(Tl < PPD__TAB_T0 ? PPD__TAB_T0 : (Tl > PPD__TAB_T1 ? PPD__TAB_T1 : Tl)), fa, ub, fb, h = 0.15, dir;
    fa = ppd__line_th_eval(q, ua);
    if (fabs(fa) < PPD__TH_FTOL) return ua;
    dir = fa > 0 ? 1.0 : -1.0;
    for (;;) {
        ub = ua + dir * h;
        if (ub > uhi) ub = uhi;
        if (ub < ulo) ub = ulo;
        fb = ppd__line_th_eval(q, ub);
        if (fabs(fb) < PPD__TH_FTOL) return ub;
        if ((fb > 0) != (fa > 0)) break;
        if (ub == uhi || ub == ulo) return ub;   /* no root inside the table: its end */
        ua = ub; fa = fb;
        h = h * 2.0 > 1.5 ? 1.5 : h * 2.0;
    }
    return ppd__line_th_illinois(q, ua, fa, ub, fb, sl);
}
/* Continuation from the neighbouring cell's root ug (slope *sl): secant
   steps until the balance holds or a bracket is found (then Illinois). A
   root with rising net heating (thermally unstable) or no root within 8
   steps falls back to the launch search. */
static double ppd__line_th_solve(ppd__thcell *q, double Tl, double ug, double *sl) {
    const double ulo = log(PPD__TAB_T0), uhi = log(PPD__TAB_T1);
    double u0 = ug, f0, u1, f1, s = *sl < -0.05 ? *sl : -3.0, du, r;
    int it;
    f0 = ppd__line_th_eval(q, u0);
    if (fabs(f0) < PPD__TH_FTOL) return u0;
    for (it = 0; it < 8; it++) {
        du = -f0 / s;
        if (du > 1.0) du = 1.0;
        if (du < -1.0) du = -1.0;
        u1 = u0 + du;
        if (u1 > uhi) u1 = uhi;
        if (u1 < ulo) u1 = ulo;
        if (u1 == u0) break;
        f1 = ppd__line_th_eval(q, u1);
        if (fabs(f1) < PPD__TH_FTOL) { *sl = (f1 - f0) / (u1 - u0); if (*sl < 0) return u1; break; }
        if ((f1 > 0) != (f0 > 0)) {
            if ((f1 - f0) / (u1 - u0) >= 0) break;                /* unstable root */
            if (u1 > u0) r = ppd__line_th_illinois(q, u0, f0, u1, f1, sl);
            else r = ppd__line_th_illinois(q, u1, f1, u0, f0, sl);
            return r;
        }
        s = (f1 - f0) / (u1 - u0);
        if (!(s < -0.05)) s = -3.0;
        u0 = u1; f0 = f1;
    }
    *sl = -3.0;
    return ppd__line_th_launch(q, Tl, sl);
}
static int ppd__line_march_th(const ppd_line_work *w, const ppd_line_src *src, int n, const double *rc,
                              const double *dr, const double *nH, const double *Tl, const double *ad, double *T,
                              double *x, double *ne, double *fO0, double *Nph, ppd_thermal_rates *acc, double *xabs,
                              const double *fxa, const double *gv) {
    const double sig_h = 6.30e-18, sig_x = PPD__LINE_SIGX, w_ion = 37.0 * 1.602176634e-12, zeta_cr = 1e-17;
    const double F_D = 2.7e-3, F_H = 1.6e-3;
    double N = src->Phi_EUV / (4.0 * PPD__PI), col = 0.0;
    ppd__thcell q;
    double uprev = 0.0, uprev2 = 0.0, sl = -3.0;
    int i, nev = 0, first = 1, nprev = 0, iprev = -2;
    memset(&q, 0, sizeof q);
    q.w = w;
    q.y = -10.0; q.slope = -1.5;
    for (i = 0; i < n; i++) {
        double cm, u, fx;
        if (Nph) Nph[i] = N;
        if (!(nH[i] > 0)) { x[i] = 0.0; T[i] = 0.0; if (ne) ne[i] = 0.0; if (fO0) fO0[i] = 1.0; continue; }
        cm = col + 0.5 * nH[i] * dr[i];
        q.r2 = rc[i] * rc[i];
        q.V = q.r2 * dr[i];
        q.N = N;
        q.c.nH = nH[i];
        q.c.tau = sig_h * nH[i] * dr[i];
        q.c.pv0 = N / q.V;
        fx = fxa ? fxa[i] : src->L_X / (4.0 * PPD__PI * q.r2) * sig_x * exp(-sig_x * cm);
        q.c.zeta = zeta_cr + fx / w_ion;
        q.c.gc = 3.5e-10 * src->L_FUV / (4.0 * PPD__PI * q.r2 * F_D) * exp(-3.76 * w->d.f_dust * cm / 1.87e21);
        q.c.xc = w->d.c_abund;
        q.s.nH = nH[i];
        q.s.FX = fx;
        q.s.G0 = src->L_FUV / (4.0 * PPD__PI * q.r2 * F_H) * exp(-1.8 * w->d.f_dust * cm / 1.87e21);
        q.s.dlnrho_dt = ad ? ad[i] : 0.0;
        q.s.T_wind = Tl[i];
        q.s.dvdl = gv ? gv[i] : 0.0;
        if (first) u = ppd__line_th_launch(&q, Tl[i], &sl);
        else u = ppd__line_th_solve(&q, Tl[i], nprev >= 2 && iprev == i - 1 ? 2.0 * uprev - uprev2 : uprev, &sl);
        uprev2 = uprev;
        nprev = iprev == i - 1 ? nprev + 1 : 1;
        iprev = i;
        first = 0;
        uprev = u;
        T[i] = q.s.T;   /* the last evaluated state, so q.r holds its terms */
        if (acc) ppd__therm_acc(acc, &q.r, nH[i] * q.V);
        if (xabs) *xabs += fx * nH[i] * q.V;
        x[i] = q.x;
        if (ne) ne[i] = q.ne;
        if (fO0) fO0[i] = q.fO0;
        N -= q.P;
        if (N < 0) N = 0;
        col += nH[i] * dr[i];
    }
    if (Nph) Nph[n] = N;
    nev = q.nev;
    return nev;
}

PPD_API ppd_status ppd_line_ray_thermal(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                        const double *nH, const double *T_launch, const double *dlnrho_dt, double *T,
                                        double *x, double *ne, double *fO0, double *N, ppd_err *err) {
    double *rc, *dr;
    int i;
    ppd_allocator al;
    if (!w || !w->tab || !src || n < 1 || !r_edge || !nH || !T_launch || !T || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray_thermal: NULL argument or n = %d < 1", n);
    for (i = 0; i < n; i++)
        if (!(r_edge[i + 1] > r_edge[i]) || !(r_edge[i] > 0) || !(nH[i] >= 0) || !isfinite(nH[i]) ||
            (nH[i] > 0 && !(T_launch[i] > 0)) || (dlnrho_dt && !isfinite(dlnrho_dt[i])))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "line_ray_thermal: cell %d: r_edge ascending > 0, nH >= 0, T_launch > 0, finite dlnrho_dt required", i);
    al = w->allocator;
    rc = (double *)ppd_malloc(&al, sizeof(double) * (size_t)n * 2);
    if (!rc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line_ray_thermal: %d cells", n);
    dr = rc + n;
    for (i = 0; i < n; i++) { rc[i] = sqrt(r_edge[i] * r_edge[i + 1]); dr[i] = r_edge[i + 1] - r_edge[i]; }
    (void)ppd__line_march_th(w, src, n, rc, dr, nH, T_launch, dlnrho_dt, T, x, ne, fO0, N, NULL, NULL, NULL, NULL);
    ppd_free(&al, rc);
    return PPD_OK;
}

PPD_API ppd_status ppd_line_ray(const ppd_line_work *w, const ppd_line_src *src, int n, const double *r_edge,
                                const double *nH, const double *T, double *x, double *ne, double *fO0,
                                double *N, ppd_err *err) {
    double *rc, *dr;
    int i;
    ppd_allocator al;
    if (!w || !src || n < 1 || !r_edge || !nH || !T || !x)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray: NULL argument or n = %d < 1", n);
    for (i = 0; i < n; i++)
        if (!(r_edge[i + 1] > r_edge[i]) || !(r_edge[i] > 0) || !(nH[i] >= 0) || (nH[i] > 0 && !(T[i] > 0)))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_ray: cell %d: r_edge ascending > 0, nH >= 0, T > 0 required", i);
    al = w->allocator;
    rc = (double *)ppd_malloc(&al, sizeof(double) * (size_t)n * 2);
    if (!rc) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "line_ray: %d cells", n);
    dr = rc + n;
    for (i = 0; i < n; i++) { rc[i] = sqrt(r_edge[i] * r_edge[i + 1]); dr[i] = r_edge[i + 1] - r_edge[i]; }
    ppd__line_march(w, src, n, rc, dr, nH, T, x, ne, fO0, N, NULL);
    ppd_free(&al, rc);
    return PPD_OK;
}

/* field interpolation at s: ln rho and v linear in ln s (linear in s below the first positive node) */
static void ppd__line_field_at(const ppd_line_field *f, double s, double *rho, double *vp, double *vphi) {
    int n = f->n, lo = 0, hi = n - 1;
    double w;
    if (s >= f->s[n - 1]) {
        double s1 = f->s[n - 2], s2 = f->s[n - 1], sl = 0.0;
        if (s1 > 0 && s2 > s1) sl = log(f->rho[n - 1] / f->rho[n - 2]) / log(s2 / s1);
        *rho = f->rho[n - 1] * (s2 > 0 ? pow(s / s2, sl) : 1.0);
        *vp = f->vp[n - 1]; *vphi = f->vphi[n - 1];
        return;
    }
    if (s <= f->s[0]) { *rho = f->rho[0]; *vp = f->vp[0]; *vphi = f->vphi[0]; return; }
    while (hi - lo > 1) { int mid = (lo + hi) / 2; if (f->s[mid] <= s) lo = mid; else hi = mid; }
    if (f->s[lo] > 0) w = log(s / f->s[lo]) / log(f->s[hi] / f->s[lo]);
    else w = (s - f->s[lo]) / (f->s[hi] - f->s[lo]);
    *rho = exp((1.0 - w) * log(f->rho[lo]) + w * log(f->rho[hi]));
    *vp = f->vp[lo] + w * (f->vp[hi] - f->vp[lo]);
    *vphi = f->vphi[lo] + w * (f->vphi[hi] - f->vphi[lo]);
}

static ppd_status ppd__line_emit_check(const ppd_line_field *f, const ppd_line_src *src, ppd_err *err);
/* X-ray column from the source at (0, h) to (RP, zP) (au), cm^-2. Straight
   parallel field lines: the footpoint of (R, z) is R0 = (R sin t' - z cos t') /
   (sin t' - z0 cos t'), linear along the path, and s = (z/R0 - z0)/sin t'. In
   u = ln R0 the column is L/b n_ref int R0^-1/2 rho_hat(s) du from R_in to R0(P)
   (b = dR0/dt, L the path length): two panels of 8-point Gauss-Legendre. */
static double ppd__line_xcol(const ppd_line_field *f, double ct, double st, double n_ref, double R_in, double h,
                             double RP, double zP) {
    static const double gx[4] = { 0.1834346424956498, 0.5255324099163290, 0.7966664774136267, 0.9602898564975363 };
    static const double gw[4] = { 0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763 };
    double D = st - f->z0 * ct, a = -h * ct / D, b = (RP * st - (zP - h) * ct) / D, R0P = a + b, u0, u1, sum = 0.0;
    int pnl, k, sg;
    if (!(b > 0) || !(R0P > R_in)) return 0.0;
    u0 = log(R_in); u1 = log(R0P);
    for (pnl = 0; pnl < 2; pnl++) {
        double ua = u0 + 0.5 * pnl * (u1 - u0), hw = 0.25 * (u1 - u0), um = ua + hw;
        for (k = 0; k < 4; k++)
            for (sg = -1; sg <= 1; sg += 2) {
                double u = um + sg * hw * gx[k], R0 = exp(u), t = (R0 - a) / b, z = h + t * (zP - h);
                double s = (z / R0 - f->z0) / st, rho, vp, vphi;
                ppd__line_field_at(f, s > 0 ? s : 0.0, &rho, &vp, &vphi);
                sum += gw[k] * hw * rho / sqrt(R0);
            }
    }
    return n_ref * sqrt(RP * RP + (zP - h) * (zP - h)) * PPD_LINE_AU_CM / b * sum;
}
PPD_API ppd_status ppd_line_xray_column(const ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                        double R_au, double z_au, double *N_H, ppd_err *err) {
    double th, ct, st, R0;
    if (!w || !f || !src || !N_H) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_xray_column: NULL argument");
    PPD__TRY(ppd__line_emit_check(f, src, err));
    th = f->theta_deg * PPD__PI / 180.0; ct = cos(th); st = sin(th);
    R0 = (R_au * st - z_au * ct) / (st - f->z0 * ct);
    if (!(z_au >= f->z0 * R_au) || !(R0 >= src->R_in_au) || !(R0 <= w->d.R_out_au))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "line_xray_column: point (%g, %g) au has footpoint R0 = %g, want z >= z0 R and R_in %g <= R0 <= R_out %g",
                           R_au, z_au, R0, src->R_in_au, w->d.R_out_au);
    *N_H = ppd__line_xcol(f, ct, st, src->n_ref, src->R_in_au, w->d.xray_h_au, R_au, z_au);
    return PPD_OK;
}

/* adaptive rays: boundaries in s (units of R0) at 0, log-spaced 1e-4..1e3, infinity;
   ray j covers [sb0, sb1) and is evaluated at sc (geometric centre) */
#define PPD__RAY_SLO 1e-4
#define PPD__RAY_SHI 1e3
static double ppd__line_sb(int n, int k) {
    if (k <= 0) return 0.0;
    if (k >= n) return HUGE_VAL;
    if (n == 2) return sqrt(PPD__RAY_SLO * PPD__RAY_SHI);
    return PPD__RAY_SLO * pow(PPD__RAY_SHI / PPD__RAY_SLO, (double)(k - 1) / (n - 2));
}
static void ppd__line_ray_s(int n, int j, double *sb0, double *sb1, double *sc) {
    *sb0 = ppd__line_sb(n, j); *sb1 = ppd__line_sb(n, j + 1);
    if (j == 0) *sc = 0.5 * *sb1;
    else if (j == n - 1) *sc = 2.0 * *sb0;
    else *sc = sqrt(*sb0 * *sb1);
}
/* sin(beta) of the ray on which every field line is at arc length s:
   tan(beta) = t - (t - z0)/(1 + s cos theta') */
static double ppd__line_mu_of_s(double s, double t, double z0, double ct) {
    double tb = isinf(s) ? t : t - (t - z0) / (1.0 + s * ct);
    return tb / sqrt(1.0 + tb * tb);
}

/* ppd_line_emit's inputs: the field table (s ascending, rho > 0, finite
   velocities), the wedge geometry and the source terms. */
static ppd_status ppd__line_emit_check(const ppd_line_field *f, const ppd_line_src *src, ppd_err *err) {
    int i;
    if (f->n < 2 || !f->s || !f->rho || !f->vp || !f->vphi)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: field table n = %d (want >= 2) or NULL arrays", f->n);
    for (i = 0; i < f->n; i++) {
        if (!(f->rho[i] > 0) || !isfinite(f->rho[i]) || !isfinite(f->vp[i]) || !isfinite(f->vphi[i]) || !(f->s[i] >= 0) ||
            (i > 0 && !(f->s[i] >= f->s[i - 1])))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "line_emit: field point %d (s=%g rho=%g vp=%g vphi=%g): want s >= 0 ascending, rho > 0, finite",
                               i, f->s[i], f->rho[i], f->vp[i], f->vphi[i]);
    }
    if (!(f->theta_deg > 0 && f->theta_deg < 90) || !(f->z0 >= 0) || !(tan(f->theta_deg * PPD__PI / 180) > f->z0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: theta_deg = %g, z0 = %g: want 0 < theta < 90, tan(theta) > z0",
                           f->theta_deg, f->z0);
    if (!(src->R_in_au > 0) || !(src->M_star > 0) || !(src->n_ref > 0) || !(src->T_ref > 0) || !(src->T_max > 0) ||
        !(src->T_floor >= 0) || !(src->L_FUV >= 0) || !(src->Phi_EUV >= 0) || !(src->L_X >= 0) || !isfinite(src->T_slope))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "line_emit: src R_in %g M* %g n_ref %g T_ref %g T_max %g L_FUV %g Phi %g L_X %g: want positive",
                           src->R_in_au, src->M_star, src->n_ref, src->T_ref, src->T_max, src->L_FUV, src->Phi_EUV, src->L_X);
    return PPD_OK;
}

/* d ln rho_hat/ds (P dV term) and |d vp_hat/ds| (Sobolev gradient) at s = sh
   on a ray (s in R0), by one central difference (one-sided at the base). */
static void ppd__line_ray_grad(const ppd_line_field *f, double sh, double *dlr, double *dvp) {
    double hs = 1e-3 * PPD__MAX(sh, 1e-6), ra, rb, va, vb, wa, wb, ds = hs + (sh > hs ? hs : sh);
    ppd__line_field_at(f, sh + hs, &rb, &vb, &wb);
    ppd__line_field_at(f, sh > hs ? sh - hs : 0.0, &ra, &va, &wa);
    *dlr = log(rb / ra) / ds;
    *dvp = fabs(vb - va) / ds;
}

/* X-rays from the source at height h (au) above the star, per H at each
   cell of a ray (direction mu = sin beta, cb = cos beta): the absorbed
   1 keV flux L_X/(4 pi d^2) sigma_X e^-(sigma_X N) with the column N along
   the cell's own straight path to the source; 0 for empty cells. */
static void ppd__line_xray_elevated(const ppd_line_field *f, const ppd_line_src *src, double h, int nr, const double *rc,
                                    const double *nH, double mu, double cb, double ct, double st, double *fxa) {
    const double sig_x = PPD__LINE_SIGX;
    int i;
    for (i = 0; i < nr; i++) {
        double ra, RP, zP, d2;
        if (!(nH[i] > 0)) { fxa[i] = 0.0; continue; }
        ra = rc[i] / PPD_LINE_AU_CM; RP = ra * cb; zP = ra * mu;
        d2 = (RP * RP + (zP - h) * (zP - h)) * PPD_LINE_AU_CM * PPD_LINE_AU_CM;
        fxa[i] = src->L_X / (4.0 * PPD__PI * d2) * sig_x * exp(-sig_x * ppd__line_xcol(f, ct, st, src->n_ref, src->R_in_au, h, RP, zP));
    }
}

PPD_API ppd_status ppd_line_emit(ppd_line_work *w, const ppd_line_field *f, const ppd_line_src *src,
                                 ppd_line_result *res, ppd_err *err) {
    const ppd_line_desc *d;
    double th, tt, ct, st, rates[PPD__R_N], L63 = 0, L55 = 0, L636 = 0, sne = 0, sT = 0, sr = 0, esc = 0;
    double e41, e54, e42;
    int j, i, nr, nwr = 0;
    if (!w || !w->cells || !f || !src || !res) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_emit: NULL argument");
    d = &w->d;
    memset(res, 0, sizeof *res);
    w->n_cells = 0;
    PPD__TRY(ppd__line_emit_check(f, src, err));
    nr = d->n_r;
    th = f->theta_deg * PPD__PI / 180.0; tt = tan(th); ct = cos(th); st = sin(th);
    e41 = PPD__HC * (ppd__oi_E[3] - ppd__oi_E[0]);
    e42 = PPD__HC * (ppd__oi_E[3] - ppd__oi_E[1]);
    e54 = PPD__HC * (ppd__oi_E[4] - ppd__oi_E[3]);
    for (j = 0; j < d->n_rays; j++) {
        double mu, cb, wj, g, sh, rho_h, vp_h, vphi_h, rlo, rhi;
        double *rc = w->ray_buf, *dr = rc + nr, *nH = dr + nr, *T = nH + nr, *x = T + nr, *ne = x + nr, *fo = ne + nr;
        double *R0s = fo + nr, *Nph = R0s + nr, *Tl = Nph + nr + 1, *ad = Tl + nr, *fxa = ad + nr, *gv = fxa + nr;
        double dlr = 0.0, dvp = 0.0;
        int any = 0;
        if (d->paper_rays) {   /* uniform in mu = sin(beta), trapezoid weights (the paper's grid) */
            mu = (double)j / (d->n_rays - 1);
            wj = 1.0 / (d->n_rays - 1);
            if (j == 0 || j == d->n_rays - 1) wj *= 0.5;
        } else {               /* rays log-spaced in s on the wedge z0 < tan(beta) < tan(theta') */
            double sb0, sb1, sc;
            ppd__line_ray_s(d->n_rays, j, &sb0, &sb1, &sc);
            mu = ppd__line_mu_of_s(sc, tt, f->z0, ct);
            wj = ppd__line_mu_of_s(sb1, tt, f->z0, ct) - ppd__line_mu_of_s(sb0, tt, f->z0, ct);
        }
        cb = sqrt(1.0 - mu * mu);
        if (!(mu > f->z0 * cb) || !(cb * tt - mu > 0)) continue;
        g = (cb * tt - mu) / (tt - f->z0);
        sh = (cb / g - 1.0) / ct;
        ppd__line_field_at(f, sh, &rho_h, &vp_h, &vphi_h);
        if (src->thermal || d->fs_escape) ppd__line_ray_grad(f, sh, &dlr, &dvp);
        rlo = src->R_in_au / g; rhi = d->R_out_au / g;
        for (i = 0; i < nr; i++) {
            double lo = PPD__MAX(w->r_edge[i], rlo), hi = PPD__MIN(w->r_edge[i + 1], rhi), R0, Tc;
            if (!(hi > lo)) { nH[i] = 0.0; T[i] = 0.0; rc[i] = w->r_edge[i] * PPD_LINE_AU_CM; dr[i] = 0; R0s[i] = 0; continue; }
            rc[i] = sqrt(lo * hi);
            R0 = g * rc[i];
            R0s[i] = R0;
            dr[i] = (hi - lo) * PPD_LINE_AU_CM;
            rc[i] *= PPD_LINE_AU_CM;
            nH[i] = src->n_ref * pow(R0, -1.5) * rho_h;
            if (d->fs_escape) {   /* |dv/dl|: poloidal acceleration along the line + angle-averaged Keplerian shear */
                double vk = PPD_LINE_VK_AU_KMS * 1e5 * sqrt(src->M_star / R0);
                gv[i] = vk * dvp / (R0 * PPD_LINE_AU_CM) + 1.5 / PPD__PI * vk * vphi_h / (rc[i] * cb);
            } else gv[i] = 0.0;
            if (src->thermal) {
                /* launch T: the wind's own (mode SS) T_ref (0.1 au/R0); Lagrangian
                   D ln rho/Dt = v_p d ln rho/ds / R0 with v_p = V_K0 vp_hat */
                Tl[i] = src->T_ref * 0.1 / R0;
                ad[i] = PPD_LINE_VK_AU_KMS * 1e5 * sqrt(src->M_star / R0) * vp_h * dlr / (R0 * PPD_LINE_AU_CM);
                T[i] = 0.0;
                any = 1;
                continue;
            }
            Tc = src->T_ref * pow(0.1 / R0, src->T_slope);
            if (Tc > src->T_max) Tc = src->T_max;
            if (Tc < src->T_floor) Tc = src->T_floor;
            if (Tc < 1.0) Tc = 1.0;
            T[i] = Tc;
            any = 1;
        }
        if (!any) continue;
        nwr++;
        if (d->xray_h_au > 0) ppd__line_xray_elevated(f, src, d->xray_h_au, nr, rc, nH, mu, cb, ct, st, fxa);
        if (src->thermal) {
            int k;
            ppd_thermal_rates acc;
            double xa = 0.0;
            memset(&acc, 0, sizeof acc);
            res->n_teval += ppd__line_march_th(w, src, nr, rc, dr, nH, Tl, ad, T, x, ne, fo, Nph, &acc, &xa,
                                               d->xray_h_au > 0 ? fxa : NULL, d->fs_escape ? gv : NULL);
            ppd__therm_acc(&res->budget, &acc, 2.0 * PPD__PI * wj);   /* ray strip: solid angle 2 pi w_j */
            res->xray_absorbed += 2.0 * PPD__PI * wj * xa;
            for (k = 0; k < nr; k++) res->n_tcell += nH[k] > 0;
        }
        else ppd__line_march(w, src, nr, rc, dr, nH, T, x, ne, fo, Nph, d->xray_h_au > 0 ? fxa : NULL);
        if (Nph[0] > 0) esc += Nph[nr] / Nph[0];
        for (i = 0; i < nr; i++) {
            double qe[PPD__NPAIR], qh[PPD__NPAIR], bz[5], pop[5], nO0, V, L1, L2, vk, vp, vph;
            ppd_line_cell *cell;
            int p;
            if (!(nH[i] > 0) || T[i] < 400.0) continue;
            ppd__line_tab_eval(w->tab, T[i], rates);
            for (p = 0; p < PPD__NPAIR; p++) { qe[p] = rates[PPD__R_QE + p]; qh[p] = rates[PPD__R_QH + p]; }
            {
                double it = PPD__C2 / T[i];
                bz[0] = 1.0; bz[1] = exp(-it * ppd__oi_E[1]); bz[2] = exp(-it * ppd__oi_E[2]);
                bz[3] = exp(-it * ppd__oi_E[3]); bz[4] = exp(-it * ppd__oi_E[4]);
            }
            nO0 = d->o_abund * nH[i] * fo[i];
            ppd__oi_solve_trap(qe, qh, bz, ne[i], nH[i] * (1.0 - x[i]), nO0, gv[i], pop, NULL);
            V = 2.0 * PPD__PI * wj * rc[i] * rc[i] * dr[i];
            L1 = nO0 * pop[3] * ppd__oi_Apair[3] * e41 * V / PPD_LINE_LSUN;
            L2 = nO0 * pop[4] * ppd__oi_Apair[9] * e54 * V / PPD_LINE_LSUN;
            if (!isfinite(L1) || !isfinite(L2))
                return ppd_err_set(err, PPD_ERR_NOT_FINITE, "line_emit: ray %d cell %d: L = %g (nH %g T %g x %g ne %g)",
                                   j, i, L1, nH[i], T[i], x[i], ne[i]);
            L63 += L1; L55 += L2;
            L636 += nO0 * pop[3] * ppd__oi_Apair[4] * e42 * V / PPD_LINE_LSUN;
            sne += L1 * ne[i]; sT += L1 * T[i]; sr += L1 * rc[i] / PPD_LINE_AU_CM;
            if (!(L1 > 0)) continue;
            vk = PPD_LINE_VK_AU_KMS * sqrt(src->M_star / R0s[i]);
            vp = vk * vp_h; vph = vk * vphi_h;
            cell = &w->cells[w->n_cells++];
            cell->L = L1; cell->v_R = vp * ct; cell->v_z = vp * st; cell->v_phi = vph; cell->T = T[i];
        }
    }
    res->L6300 = L63; res->L5577 = L55; res->L6363 = L636;
    if (L63 > 0) { res->lum_ne = sne / L63; res->lum_T = sT / L63; res->lum_r = sr / L63; }
    res->n_cells = w->n_cells;
    res->euv_escaped = nwr ? esc / nwr : 1.0;
    return PPD_OK;
}

/* ---- profile synthesis ---- */
/* ramp contribution of c*max(e - p, 0) to the bin-mass difference array D */
static void ppd__line_ramp(double *D, int n, double v0, double h, double p, double c) {
    double u = (p - v0) / h, f;
    int k;
    if (u <= 0) { D[0] += c * h; return; }
    if (u >= n) return;
    k = (int)u;
    f = (u - k) * h;
    D[k] += c * (h - f);
    D[k + 1] += c * f;
}
/* a point mass at v, shared between the two bins whose centres bracket v
   (cloud-in-cell: keeps the first moment and the symmetry of the grid) */
static void ppd__line_delta(double *D, int n, double v0, double h, double v, double m) {
    double u = (v - v0) / h - 0.5, f;
    int k;
    if (!(u >= -0.5) || u >= n - 0.5) return;
    if (u < 0) { D[0] += m; D[1] -= m; return; }
    if (u >= n - 1) { D[n - 1] += m; D[n] -= m; return; }
    k = (int)u;
    f = u - k;
    D[k] += m * (1.0 - f); D[k + 1] -= m * (1.0 - f);
    D[k + 1] += m * f; D[k + 2] -= m * f;
}
/* bin-integrated Gaussian kernel of sigma/h, half-width K, unit sum; returns K */
static int ppd__line_kernel(double sig_h, double *kern, int kmax) {
    int K = (int)ceil(6.0 * sig_h), j;
    double s = 0.0, a = 1.0 / (sqrt(2.0) * sig_h);
    if (K > kmax) K = kmax;
    if (K < 1) K = 1;
    for (j = -K; j <= K; j++) { kern[j + K] = 0.5 * (erf((j + 0.5) * a) - erf((j - 0.5) * a)); s += kern[j + K]; }
    for (j = 0; j <= 2 * K; j++) kern[j] /= s;
    return K;
}
/* out[lo-K .. hi+K] += (in * kern)[.] over the support [lo, hi] of in */
static void ppd__line_conv_add(const double *in, int n, int lo, int hi, const double *kern, int K, double *out) {
    int k, j;
    for (k = lo; k <= hi; k++) {
        double v = in[k];
        int j0 = k - K < 0 ? K - k : 0, j1 = k + K > n - 1 ? K + (n - 1 - k) : 2 * K;
        if (v == 0.0) continue;
        for (j = j0; j <= j1; j++) out[k - K + j] += v * kern[j];
    }
}

PPD_API ppd_status ppd_line_profile(ppd_line_work *w, const ppd_line_cell *cells, int n, double inc_deg,
                                    double *prof, double *lost, ppd_err *err) {
    const ppd_line_desc *d;
    double ci, si, total = 0.0, cphi[257], h, v0, dv, got = 0.0;
    int nt, ni, stride, i, c, k, kmax, nphi, nb_int;
    int lo[257], hi[257];
    if (!w || !w->hist || (!cells && n > 0) || n < 0 || !prof)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_profile: NULL argument or n = %d", n);
    if (!(inc_deg >= 0 && inc_deg <= 180)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "line_profile: inc = %g deg, want 0..180", inc_deg);
    d = &w->d;
    nt = d->n_tclass; ni = w->n_int; stride = ni + 2; h = w->h_int; v0 = w->v0_int;
    dv = 2.0 * d->v_max / d->n_bins;
    nphi = d->n_phi;
    ci = cos(inc_deg * PPD__PI / 180.0); si = sin(inc_deg * PPD__PI / 180.0);
    if (inc_deg == 90.0) ci = 0.0;
    for (k = 0; k <= nphi; k++) cphi[k] = cos(PPD__PI * k / nphi);
    cphi[0] = 1.0; cphi[nphi] = -1.0;
    memset(w->hist, 0, sizeof(double) * (size_t)(nt + 1) * (size_t)stride);
    for (c = 0; c <= nt; c++) { lo[c] = ni; hi[c] = -1; }
    for (i = 0; i < n; i++) {
        const ppd_line_cell *q = &cells[i];
        double L = q->L, vc, A, *D;
        int klo, khi;
        if (!isfinite(L) || !isfinite(q->v_R) || !isfinite(q->v_phi) || !isfinite(q->v_z) || !isfinite(q->T))
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "line_profile: cell %d not finite (L %g v_R %g v_phi %g v_z %g T %g)",
                               i, L, q->v_R, q->v_phi, q->v_z, q->T);
        if (!(L > 0)) continue;
        total += L;
        c = ppd__line_class(w, q->T);
        D = w->hist + (size_t)c * stride;
        vc = -q->v_z * ci;
        A = sqrt(q->v_R * q->v_R + q->v_phi * q->v_phi) * si;
        klo = (int)floor((vc - A - v0) / h) - 1; khi = (int)floor((vc + A - v0) / h) + 1;
        if (klo < 0) klo = 0;
        if (khi > ni - 1) khi = ni - 1;
        if (klo < lo[c]) lo[c] = klo;
        if (khi > hi[c]) hi[c] = khi;
        if (A < 1e-6 * h) { ppd__line_delta(D, ni, v0, h, vc, L); continue; }
        if (d->exact_azimuth) {
            int kk;
            double cprev = 0.0;
            for (kk = klo; kk <= khi + 1 && kk <= ni; kk++) {
                double e = v0 + kk * h, z = (e - vc) / A, cdf;
                cdf = z <= -1 ? 0.0 : (z >= 1 ? 1.0 : 0.5 + asin(z) / PPD__PI);
                if (kk > klo) { D[kk - 1] += L * (cdf - cprev); D[kk] -= L * (cdf - cprev); }
                else if (cdf > 0) { /* mass left of the first edge considered: only if klo == 0, lost */ }
                cprev = cdf;
            }
            continue;
        }
        {
            double m = L / nphi;
            for (k = 0; k < nphi; k++) {
                double vb = vc + A * cphi[k], va = vc + A * cphi[k + 1], wd = vb - va;
                if (wd < 1e-6 * h) { ppd__line_delta(D, ni, v0, h, 0.5 * (va + vb), m); continue; }
                ppd__line_ramp(D, ni, v0, h, va, m / wd);
                ppd__line_ramp(D, ni, v0, h, vb, -m / wd);
            }
        }
    }
    memset(w->acc, 0, sizeof(double) * (size_t)ni);
    kmax = (int)ceil(6.0 * (sqrt(PPD__SIGTH(PPD__TCL_HI) * PPD__SIGTH(PPD__TCL_HI) + d->sigma_inst * d->sigma_inst)) / h) + 1;
    for (c = 0; c <= nt; c++) {
        double *D = w->hist + (size_t)c * stride, s = 0.0, sig;
        if (hi[c] < lo[c]) continue;
        for (k = 0; k < ni; k++) { s += D[k]; D[k] = s; }   /* differences -> bin masses */
        sig = c < nt ? PPD__SIGTH(ppd__line_class_T(w, c)) / h : 0.0;
        if (sig < 0.05) { for (k = lo[c]; k <= hi[c]; k++) w->acc[k] += D[k]; }
        else {
            int K = ppd__line_kernel(sig, w->kern, kmax);
            ppd__line_conv_add(D, ni, lo[c], hi[c], w->kern, K, w->acc);
        }
    }
    if (!d->no_instrument) {
        int K = ppd__line_kernel(d->sigma_inst / h, w->kern, kmax);
        memset(w->tmp, 0, sizeof(double) * (size_t)ni);
        ppd__line_conv_add(w->acc, ni, 0, ni - 1, w->kern, K, w->tmp);
        memcpy(w->acc, w->tmp, sizeof(double) * (size_t)ni);
    }
    /* cut the output bins: internal bins pad .. pad + nb_int - 1 */
    nb_int = d->n_bins / w->m_sub;
    {
        int m = w->m_sub, j, q;
        double scale = total > 0 ? 1.0 / (total * dv) : 0.0;
        for (j = 0; j < nb_int; j++) {
            int jj = w->pad + j;
            double Mj = w->acc[jj];
            if (m == 1) { prof[j] = Mj; continue; }
            {
                double dl = w->acc[jj - 1] / h, dc = Mj / h, dr = w->acc[jj + 1] / h, s0, s1;
                s0 = (dl > 0 && dc > 0) ? 2.0 * dl * dc / (dl + dc) : 0.0;
                s1 = (dc > 0 && dr > 0) ? 2.0 * dc * dr / (dc + dr) : 0.0;
                for (q = 0; q < m; q++)
                    prof[j * m + q] = Mj * w->herm[3 * q] + h * (s0 * w->herm[3 * q + 1] + s1 * w->herm[3 * q + 2]);
            }
        }
        for (k = 0; k < d->n_bins; k++) {
            double p = prof[k];
            got += p;
            prof[k] = p > 0 ? p * scale : 0.0;
        }
    }
    if (lost) *lost = total > 0 ? 1.0 - got / total : 0.0;
    return PPD_OK;
}
