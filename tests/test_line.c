/* Tests of >>line: O I atom limits, radiation march, profile synthesis. */
#include "pt.h"
#include "../ppdsbi.h"
#include <stdlib.h>
#include <string.h>

#define NB_MAX 4000
#define LT_PI 3.14159265358979323846

/* --- atom --- */
static void test_lte_limit(pt *t) {
    double T[3] = { 3000.0, 8000.0, 15000.0 }, pop[5], lte[5];
    int i, k;
    for (k = 0; k < 3; k++) {
        PT_OK(t, ppd_oi_populations(T[k], 1e14, 0.0, pop, NULL));
        ppd_oi_lte(T[k], lte);
        for (i = 0; i < 5; i++) PT_NEAR(t, pop[i], lte[i], 1e-4, 0.0);
    }
    /* H atoms alone also thermalise the 3P and 1D2 levels at high density */
    PT_OK(t, ppd_oi_populations(8000.0, 0.0, 1e16, pop, NULL));
    ppd_oi_lte(8000.0, lte);
    for (i = 1; i < 4; i++) PT_NEAR(t, pop[i] / pop[0], lte[i] / lte[0], 1e-4, 0.0);   /* no H rate for 1S0 */
}

static void test_coronal_limit(pt *t) {
    double T = 8000.0, ne = 1.0, pop[5], want, A4, A5;
    PT_OK(t, ppd_oi_populations(T, ne, 0.0, pop, NULL));
    A4 = ppd_oi_A(3, 0) + ppd_oi_A(3, 1) + ppd_oi_A(3, 2);
    A5 = ppd_oi_A(4, 0) + ppd_oi_A(4, 1) + ppd_oi_A(4, 3);
    PT_NEAR(t, A4, 7.4754e-3, 1e-4, 0.0);
    PT_NEAR(t, A5, 1.3356, 1e-4, 0.0);
    /* excitation from 3P2 (all atoms there) by electrons, cascade 1S0 -> 1D2 */
    {
        double q14 = ppd_oi_qe(3, 0, T) * 5.0 / 5.0 * exp(-1.4387770 * ppd_oi_energy(3) / T);
        double q15 = ppd_oi_qe(4, 0, T) * 1.0 / 5.0 * exp(-1.4387770 * ppd_oi_energy(4) / T);
        want = ne * (q14 + q15 * ppd_oi_A(4, 3) / A5) / A4;
    }
    PT_CHECK(t, pop[0] > 1.0 - 1e-5);
    PT_NEAR(t, pop[3], want * pop[0], 1e-5, 0.0);
    PT_EQ_STATUS(t, ppd_oi_populations(-1.0, 1.0, 0.0, pop, NULL), PPD_ERR_INVALID_ARG);
    PT_EQ_STATUS(t, ppd_oi_populations(8000.0, -1.0, 0.0, pop, NULL), PPD_ERR_INVALID_ARG);
}

static void test_ncrit(pt *t) {
    double pop[5], lte[5], ratio;
    /* physics.md sec. 3.5 (Cloudy Stout data): 3.13e6 / 2.21e6 / 1.93e6 / 1.64e6 cm^-3 */
    PT_NEAR(t, ppd_oi_ncrit(3, 5000.0), 3.13e6, 0.01, 0.0);
    PT_NEAR(t, ppd_oi_ncrit(3, 7000.0), 2.21e6, 0.01, 0.0);
    PT_NEAR(t, ppd_oi_ncrit(3, 8000.0), 1.93e6, 0.01, 0.0);
    PT_NEAR(t, ppd_oi_ncrit(3, 10000.0), 1.64e6, 0.01, 0.0);
    PT_NEAR(t, ppd_oi_ncrit(4, 8000.0), 8.6e7, 0.02, 0.0);
    PT_CHECK(t, isnan(ppd_oi_ncrit(2, 8000.0)));
    /* at n_e = n_crit the 1D2 / 3P ratio is half its LTE value */
    PT_OK(t, ppd_oi_populations(8000.0, ppd_oi_ncrit(3, 8000.0), 0.0, pop, NULL));
    ppd_oi_lte(8000.0, lte);
    ratio = (pop[3] / (pop[0] + pop[1] + pop[2])) / (lte[3] / (lte[0] + lte[1] + lte[2]));
    PT_NEAR(t, ratio, 0.50, 0.0, 0.01);
    /* wavelengths from the level energies (air ~ vacuum / 1.00029) */
    PT_NEAR(t, 1e8 / (ppd_oi_energy(3) - ppd_oi_energy(0)) / 1.000292, 6300.30, 0.0, 0.2);
    PT_NEAR(t, 1e8 / (ppd_oi_energy(4) - ppd_oi_energy(3)) / 1.000292, 5577.34, 0.0, 0.2);
}

/* --- radiation march: I-front of a uniform slab and photon bookkeeping --- */
static void test_ray_ifront(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_src src;
    enum { NC = 400 };
    static double re[NC + 1], nH[NC], T[NC], x[NC], ne[NC], fo[NC], N[NC + 1];
    double r0 = 0.04 * PPD_LINE_AU_CM, r1 = 0.4 * PPD_LINE_AU_CM, n0 = 1e8, rif, alpha;
    int i, kif = -1;
    memset(&d, 0, sizeof d);
    d.n_rays = 3; d.n_r = 4; d.n_bins = 100;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    ppd_line_src_defaults(&src);
    src.L_X = 0.0; src.L_FUV = 0.0; src.Phi_EUV = 1e41;
    for (i = 0; i <= NC; i++) re[i] = r0 + (r1 - r0) * i / NC;
    for (i = 0; i < NC; i++) { nH[i] = n0; T[i] = 1e4; }
    PT_OK(t, ppd_line_ray(&w, &src, NC, re, nH, T, x, ne, fo, N, NULL));
    alpha = 2.59e-13;
    rif = cbrt(r0 * r0 * r0 + 3.0 * src.Phi_EUV / (4.0 * LT_PI * alpha * n0 * n0));
    for (i = 0; i < NC; i++) if (x[i] < 0.5) { kif = i; break; }
    PT_CHECK(t, kif > 0);
    if (kif > 0) PT_NEAR(t, 0.5 * (re[kif] + re[kif - 1]), rif, 0.0, 1.5 * (re[1] - re[0]));
    for (i = 0; i < NC; i++) PT_CHECK(t, N[i + 1] <= N[i] && N[i + 1] >= 0);
    PT_NEAR(t, N[0], src.Phi_EUV / (4.0 * LT_PI), 1e-14, 0.0);
    PT_CHECK(t, N[NC] < 1e-6 * N[0]);
    /* charge exchange: in the neutral zone O follows H, fO0 -> 1; in the H II zone O is ionised */
    PT_CHECK(t, fo[NC - 1] > 0.99 && fo[0] < 0.05);
    ppd_line_work_destroy(&w);
}

/* --- profiles --- */
static double gauss_bin(double v, double dv, double s) {
    return 0.5 * (erf((v + 0.5 * dv) / (sqrt(2.0) * s)) - erf((v - 0.5 * dv) / (sqrt(2.0) * s))) / dv;
}

static void test_static_gaussian(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_cell c;
    static double p[NB_MAX];
    double lost, Tc, s, dv, maxerr = 0, asym = 0, peak = 0;
    int k, nb;
    memset(&d, 0, sizeof d);
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    nb = w.d.n_bins; dv = 2.0 * w.d.v_max / nb;
    memset(&c, 0, sizeof c);
    c.L = 2.5; c.T = 8000.0;
    PT_OK(t, ppd_line_profile(&w, &c, 1, 37.0, p, &lost, NULL));
    Tc = ppd_line_tclass(&w, c.T);
    PT_CHECK(t, fabs(Tc / c.T - 1.0) < 0.15);
    s = sqrt(1.380649e-16 * Tc / (15.999 * 1.66053907e-24)) * 1e-5;
    s = sqrt(s * s + 64.0);
    for (k = 0; k < nb; k++) {
        double g = gauss_bin(ppd_line_vbin(&w.d, k), dv, s);
        if (fabs(p[k] - g) > maxerr) maxerr = fabs(p[k] - g);
        if (fabs(p[k] - p[nb - 1 - k]) > asym) asym = fabs(p[k] - p[nb - 1 - k]);
        if (p[k] > peak) peak = p[k];
    }
    PT_MSG(t, "static gas: max |F - Gaussian| / peak = %.2e, asymmetry %.1e", maxerr / peak, asym / peak);
    PT_CHECK(t, maxerr < 2e-3 * peak);
    PT_CHECK(t, asym <= 1e-12 * peak);
    PT_NEAR(t, lost, 0.0, 0.0, 1e-10);
    ppd_line_work_destroy(&w);
}

static void test_keplerian_ring(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_cell c;
    static double p[NB_MAX];
    double lost, inc = 40.0, A, dv, maxerr = 0, cerr, cum;
    int k, nb, kmax = 0, kmax2 = 0, mode;
    for (mode = 0; mode < 2; mode++) {
        memset(&d, 0, sizeof d);
        d.no_instrument = 1; d.no_thermal = 1; d.exact_azimuth = (mode == 0); d.n_phi = 64;
        PT_OK(t, ppd_line_work_create(&w, &d, NULL));
        nb = w.d.n_bins; dv = 2.0 * w.d.v_max / nb;
        memset(&c, 0, sizeof c);
        c.L = 1.0; c.v_phi = 94.2; c.T = 8000.0;
        A = c.v_phi * sin(inc * LT_PI / 180.0);
        PT_OK(t, ppd_line_profile(&w, &c, 1, inc, p, &lost, NULL));
        kmax = 0; kmax2 = 0;
        maxerr = 0; cerr = 0; cum = 0;
        for (k = 0; k < nb; k++) {
            double e0 = -w.d.v_max + k * dv, e1 = e0 + dv, c0, c1;
            c0 = e0 <= -A ? 0.0 : (e0 >= A ? 1.0 : 0.5 + asin(e0 / A) / LT_PI);
            c1 = e1 <= -A ? 0.0 : (e1 >= A ? 1.0 : 0.5 + asin(e1 / A) / LT_PI);
            if (fabs(p[k] * dv - (c1 - c0)) > maxerr) maxerr = fabs(p[k] * dv - (c1 - c0));
            cum += p[k] * dv;
            if (fabs(cum - c1) > cerr) cerr = fabs(cum - c1);
            if (k < nb / 2 && p[k] > p[kmax]) kmax = k;
            if (k >= nb / 2 && p[k] > p[kmax2]) kmax2 = k;
        }
        if (mode == 0) PT_CHECK(t, maxerr < 1e-12);
        else PT_CHECK(t, cerr < 0.3 / w.d.n_phi);   /* CDF exact at the nodes, linear between: <= 1/(4 n_phi) */
        /* the two horns sit in the bins holding -A and +A */
        PT_NEAR(t, ppd_line_vbin(&w.d, kmax), -A, 0.0, dv);
        PT_NEAR(t, ppd_line_vbin(&w.d, kmax2), A, 0.0, dv);
        PT_NEAR(t, lost, 0.0, 0.0, 1e-12);
        ppd_line_work_destroy(&w);
    }
    /* with the instrument the horns stay near +-A (inside by < 2 sigma) */
    memset(&d, 0, sizeof d);
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    memset(&c, 0, sizeof c);
    c.L = 1.0; c.v_phi = 94.2; c.T = 8000.0;
    PT_OK(t, ppd_line_profile(&w, &c, 1, inc, p, &lost, NULL));
    nb = w.d.n_bins;
    kmax = 0;
    for (k = 0; k < nb / 2; k++) if (p[k] > p[kmax]) kmax = k;
    PT_CHECK(t, ppd_line_vbin(&w.d, kmax) > -A && ppd_line_vbin(&w.d, kmax) < -A + 16.0);
    PT_CHECK(t, p[nb / 2] < p[kmax]);   /* double peaked: dip at 0 */
    ppd_line_work_destroy(&w);
}

/* analytic outflow field: rho ~ (1+s)^-2, v_p rising, Keplerian-ish v_phi */
enum { NF = 200 };
static double fs_[NF], frho_[NF], fvp_[NF], fvphi_[NF];
static void make_field(ppd_line_field *f, double vp_scale, double vphi_scale) {
    int i;
    for (i = 0; i < NF; i++) {
        double s = i == 0 ? 0.0 : 1e-6 * pow(1e10, (i - 1) / (double)(NF - 2));
        fs_[i] = s; frho_[i] = pow(1.0 + s, -2.0);
        fvp_[i] = vp_scale * (0.05 + 0.5 * s / (1.0 + s));
        fvphi_[i] = vphi_scale / sqrt(1.0 + s);
    }
    f->n = NF; f->s = fs_; f->rho = frho_; f->vp = fvp_; f->vphi = fvphi_;
    f->theta_deg = 45.0; f->z0 = 0.15;
}

static void test_flux_and_symmetry(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    static double p[NB_MAX];
    double lost, sum, asym, peak, dv, cen, want, Lz;
    int k, nb, i;
    memset(&d, 0, sizeof d);
    d.n_rays = pt_quick ? 61 : 121; d.n_r = 32;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    nb = w.d.n_bins; dv = 2.0 * w.d.v_max / nb;
    ppd_line_src_defaults(&src);
    /* 1. rotation only: symmetric at every inclination, flux conserved */
    make_field(&f, 0.0, 1.0);
    PT_OK(t, ppd_line_emit(&w, &f, &src, &res, NULL));
    PT_CHECK(t, res.L6300 > 0 && res.n_cells > 0);
    PT_NEAR(t, res.L6363 / res.L6300, 0.3194, 2e-3, 0.0);
    for (i = 0; i < 3; i++) {
        double inc = i == 0 ? 0.0 : (i == 1 ? 35.0 : 80.0);
        PT_OK(t, ppd_line_profile(&w, w.cells, w.n_cells, inc, p, &lost, NULL));
        sum = 0; asym = 0; peak = 0; cen = 0;
        for (k = 0; k < nb; k++) {
            sum += p[k] * dv; cen += p[k] * dv * ppd_line_vbin(&w.d, k);
            if (p[k] > peak) peak = p[k];
            if (fabs(p[k] - p[nb - 1 - k]) > asym) asym = fabs(p[k] - p[nb - 1 - k]);
        }
        PT_NEAR(t, sum, 1.0, 1e-6, 0.0);   /* convolution conserves flux */
        PT_NEAR(t, lost, 0.0, 0.0, 1e-9);
        PT_CHECK(t, asym < 1e-9 * peak);
        PT_NEAR(t, cen, 0.0, 0.0, 1e-9);
    }
    /* 2. outflow at i = 0: centroid = -sum L v_z / sum L; blueshifted */
    make_field(&f, 1.0, 1.0);
    PT_OK(t, ppd_line_emit(&w, &f, &src, &res, NULL));
    PT_OK(t, ppd_line_profile(&w, w.cells, w.n_cells, 0.0, p, &lost, NULL));
    want = 0; Lz = 0;
    for (i = 0; i < w.n_cells; i++) { want -= w.cells[i].L * w.cells[i].v_z; Lz += w.cells[i].L; }
    want /= Lz;
    cen = 0; sum = 0;
    for (k = 0; k < nb; k++) { sum += p[k] * dv; cen += p[k] * dv * ppd_line_vbin(&w.d, k); }
    PT_NEAR(t, sum, 1.0, 1e-6, 0.0);
    PT_NEAR(t, cen / sum, want, 0.0, 0.02);
    PT_CHECK(t, want < -1.0);
    /* 3. outflow seen edge-on: symmetric */
    PT_OK(t, ppd_line_profile(&w, w.cells, w.n_cells, 90.0, p, &lost, NULL));
    asym = 0; peak = 0;
    for (k = 0; k < nb; k++) { if (p[k] > peak) peak = p[k]; if (fabs(p[k] - p[nb - 1 - k]) > asym) asym = fabs(p[k] - p[nb - 1 - k]); }
    PT_CHECK(t, asym < 1e-9 * peak);
    ppd_line_work_destroy(&w);
}

/* the real wind near face-on, far side occulted: a blueshifted peak */
static void test_wind_blueshift(pt *t) {
    ppd_wind_desc wd;
    ppd_wind_sol sol;
    ppd_err e;
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    static double p[NB_MAX];
    double lost, cen = 0, sum = 0, dv;
    int k, kp = 0, nb;
    ppd_status st;
    memset(&wd, 0, sizeof wd);
    wd.theta_deg = 45.0; wd.va0 = 0.3; wd.cs = 0.08;
    st = ppd_wind_solve(&wd, &sol, &e);
    PT_OK(t, st);
    if (st != PPD_OK) { PT_MSG(t, "wind: %s", e.msg); return; }
    memset(&d, 0, sizeof d);
    d.n_rays = 121; d.n_r = 40;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    f.n = sol.n; f.s = sol.s; f.rho = sol.rho; f.vp = sol.vp; f.vphi = sol.vphi; f.theta_deg = 45.0; f.z0 = 0.15;
    ppd_line_src_defaults(&src);
    src.n_ref = 8e9;
    PT_OK(t, ppd_line_emit(&w, &f, &src, &res, NULL));
    PT_CHECK(t, res.L6300 > 1e-8 && res.L6300 < 1e-2);
    PT_CHECK(t, res.L5577 > 0 && isfinite(res.L5577));
    PT_OK(t, ppd_line_profile(&w, w.cells, w.n_cells, 10.0, p, &lost, NULL));
    nb = w.d.n_bins; dv = 2.0 * w.d.v_max / nb;
    for (k = 0; k < nb; k++) { sum += p[k] * dv; cen += p[k] * dv * ppd_line_vbin(&w.d, k); if (p[k] > p[kp]) kp = k; }
    PT_MSG(t, "wind a=0.3 c=0.08 45 deg, i=10: L6300 %.3g L_sun, 5577/6300 %.3f, centroid %.2f km/s, peak %.2f km/s",
           res.L6300, res.L5577 / res.L6300, cen / sum, ppd_line_vbin(&w.d, kp));
    PT_CHECK(t, cen / sum < -1.0);
    PT_CHECK(t, ppd_line_vbin(&w.d, kp) < -0.5);
    ppd_line_work_destroy(&w);
    ppd_wind_sol_free(&sol);
}

/* the default adaptive rays (log-spaced in s) agree with a fine paper-style grid */
static void test_rays_converge(pt *t) {
    ppd_wind_desc wd;
    ppd_wind_sol sol;
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result ra, rb;
    int k;
    const double th[3] = { 30.0, 45.0, 60.0 };
    for (k = 0; k < (pt_quick ? 1 : 3); k++) {
        memset(&wd, 0, sizeof wd);
        wd.theta_deg = th[k]; wd.va0 = 0.2; wd.cs = 0.075;
        if (ppd_wind_solve(&wd, &sol, NULL) != PPD_OK) { PT_CHECK(t, 0); continue; }
        f.n = sol.n; f.s = sol.s; f.rho = sol.rho; f.vp = sol.vp; f.vphi = sol.vphi; f.theta_deg = th[k]; f.z0 = 0.15;
        ppd_line_src_defaults(&src);
        src.n_ref = 8e9; src.T_slope = 0.75; src.T_floor = 3000.0;
        memset(&d, 0, sizeof d);                      /* default: 48 adaptive rays x 96 cells */
        PT_OK(t, ppd_line_work_create(&w, &d, NULL));
        PT_OK(t, ppd_line_emit(&w, &f, &src, &ra, NULL));
        ppd_line_work_destroy(&w);
        memset(&d, 0, sizeof d);
        d.paper_rays = 1; d.n_rays = pt_quick ? 361 : 721;
        PT_OK(t, ppd_line_work_create(&w, &d, NULL));
        PT_OK(t, ppd_line_emit(&w, &f, &src, &rb, NULL));
        ppd_line_work_destroy(&w);
        PT_MSG(t, "theta' %.0f: L6300 adaptive %.4g vs paper grid %.4g (%+.2f%%); 5577/6300 %.4f vs %.4f", th[k], ra.L6300,
               rb.L6300, 100.0 * (ra.L6300 / rb.L6300 - 1.0), ra.L5577 / ra.L6300, rb.L5577 / rb.L6300);
        PT_NEAR(t, ra.L6300, rb.L6300, 0.05, 0.0);
        PT_NEAR(t, ra.L5577 / ra.L6300, rb.L5577 / rb.L6300, 0.10, 0.0);
        ppd_wind_sol_free(&sol);
    }
}

static void test_line_errors(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    ppd_line_cell c;
    static double p[NB_MAX];
    ppd_err e;
    memset(&d, 0, sizeof d);
    d.n_bins = 1;
    PT_EQ_STATUS(t, ppd_line_work_create(&w, &d, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "n_bins") != NULL);
    memset(&d, 0, sizeof d);
    d.n_rays = 31; d.n_r = 8;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    make_field(&f, 1.0, 1.0);
    ppd_line_src_defaults(&src);
    f.theta_deg = 5.0;   /* tan(5 deg) < z0 */
    PT_EQ_STATUS(t, ppd_line_emit(&w, &f, &src, &res, &e), PPD_ERR_INVALID_ARG);
    make_field(&f, 1.0, 1.0);
    frho_[3] = -1.0;
    PT_EQ_STATUS(t, ppd_line_emit(&w, &f, &src, &res, &e), PPD_ERR_INVALID_ARG);
    PT_CHECK(t, strstr(e.msg, "point 3") != NULL);
    memset(&c, 0, sizeof c);
    c.L = 1.0; c.v_z = NAN;
    PT_EQ_STATUS(t, ppd_line_profile(&w, &c, 1, 10.0, p, NULL, &e), PPD_ERR_NOT_FINITE);
    ppd_line_work_destroy(&w);
}

static void test_continuum(pt *t) {
    /* blackbody fraction pi B_lambda / (sigma T^4) at 6300 A, 4000 K: 8.6e-5 per A */
    double Lv = ppd_line_continuum(1.0, 4000.0), perA = Lv * 299792.458 / 6300.304;
    PT_NEAR(t, perA, 8.64e-5, 0.01, 0.0);
    PT_NEAR(t, ppd_line_continuum(3.0, 4000.0), 3.0 * Lv, 1e-14, 0.0);
}


/* --- thermal balance: each rate against a published value or a closed-form limit --- */
#define LT_KB 1.380649e-16
#define LT_HC 1.98644586e-16
#define LT_EV 1.602176634e-12
static ppd_thermal_state th_state(double T, double nH, double x, double ne) {
    ppd_thermal_state s;
    memset(&s, 0, sizeof s);
    s.T = T; s.nH = nH; s.x = x; s.ne = ne; s.fO0 = 1.0;
    return s;
}
static void test_thermal_xray(pt *t) {
    ppd_thermal_state s = th_state(6000.0, 1e7, 0.01, 1e5);
    ppd_thermal_rates r;
    double x;
    /* fully ionised limit: a fast electron's energy all goes to heat (Shull & van Steenberg 1985: 0.9971) */
    PT_NEAR(t, ppd_xray_fheat(1.0), 0.9971, 1e-12, 0.0);
    PT_NEAR(t, ppd_xray_fion(1.0), 0.0, 0.0, 1e-12);
    /* neutral limit: 13.6 eV / f_ion = mean energy per ion pair, 35 eV; the ionisation
       rate uses W = 37 eV (Glassgold, Najita & Igea 1997), within 10% */
    PT_NEAR(t, 13.6 / ppd_xray_fion(1e-4), 37.0, 0.10, 0.0);
    /* and only ~10% of it heats the neutral gas (SvS85: f_heat ~ 0.1 at x_e = 1e-4) */
    PT_CHECK(t, ppd_xray_fheat(1e-4) > 0.08 && ppd_xray_fheat(1e-4) < 0.15);
    for (x = 1e-4; x < 1.0; x *= 3.0) PT_CHECK(t, ppd_xray_fheat(3.0 * x) > ppd_xray_fheat(x));
    s.FX = 1e-17;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    PT_NEAR(t, r.h_xray, ppd_xray_fheat(1e5 / 1e7) * 1e-17, 1e-12, 0.0);
    PT_NEAR(t, r.heat, r.h_xray, 1e-12, 0.0);
}
static void test_thermal_pe(pt *t) {
    ppd_thermal_state s = th_state(100.0, 1e4, 1e-4, 1.0);
    ppd_thermal_rates r;
    ppd_line_desc d;
    double e1;
    /* Bakes & Tielens 1994 eq. 43: neutral-grain limit (G0 sqrt(T)/n_e -> 0): 4.87e-2 + 3.65e-2 (T/1e4)^0.7 */
    PT_NEAR(t, ppd_pe_efficiency(1e-8, 1e4, 1e3), 0.0852, 1e-6, 0.0);
    PT_NEAR(t, ppd_pe_efficiency(1e-8, 100.0, 1e3), 4.87e-2 + 3.65e-2 * pow(0.01, 0.7), 1e-6, 0.0);
    /* charged grains: eps ~ psi^-0.73 at large psi (first term), T = 100 K where the second is small */
    e1 = ppd_pe_efficiency(1e8, 100.0, 1.0) / ppd_pe_efficiency(1e9, 100.0, 1.0);
    PT_NEAR(t, e1, pow(10.0, 0.73), 0.05, 0.0);
    PT_CHECK(t, ppd_pe_efficiency(0.0, 100.0, 0.0) == 0.0);
    /* rate = 1e-24 eps G0 per H (BT94 eq. 42), times the dust factor */
    memset(&d, 0, sizeof d);
    d.f_dust = 1.0;
    s.G0 = 1.7;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
    PT_NEAR(t, r.h_pe, 1e-24 * 1.7 * ppd_pe_efficiency(1.7, 100.0, 1.0), 1e-12, 0.0);
    d.f_dust = 0.1;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
    PT_NEAR(t, r.h_pe, 1e-25 * 1.7 * ppd_pe_efficiency(1.7, 100.0, 1.0), 1e-12, 0.0);
    /* EUV: each photoionisation leaves E_euv_exc (3 eV) of heat */
    s.G0 = 0.0; s.euv_ion = 2e-9;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    PT_NEAR(t, r.h_euv, 2e-9 * 3.0 * LT_EV, 1e-12, 0.0);
}
static void test_thermal_oi_cii(pt *t) {
    ppd_thermal_state s = th_state(5000.0, 1e14, 1e-3, 1e14);
    ppd_thermal_rates r;
    ppd_line_desc d;
    double lte[5], want = 0.0, w63, b, fu;
    int u, l;
    memset(&d, 0, sizeof d);
    PT_OK(t, ppd_line_desc_defaults(&d, NULL));
    /* high density: O I lines at LTE populations (optically thin) */
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    ppd_oi_lte(5000.0, lte);
    for (u = 1; u < 5; u++)
        for (l = 0; l < u; l++) want += lte[u] * ppd_oi_A(u, l) * LT_HC * (ppd_oi_energy(u) - ppd_oi_energy(l));
    PT_NEAR(t, r.c_oi, d.o_abund * want, 1e-3, 0.0);
    w63 = d.o_abund * lte[1] * ppd_oi_A(1, 0) * LT_HC * ppd_oi_energy(1);
    PT_NEAR(t, r.c_oi63, w63, 1e-3, 0.0);
    /* 63.18 um and 6300 A from the energies */
    PT_NEAR(t, 1e4 / ppd_oi_energy(1), 63.18, 2e-4, 0.0);
    /* [C II] 158 um (157.74 um, A = 2.29e-6 s^-1): LTE two-level limit */
    s.fCp = 1.0; s.fO0 = 0.0;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    b = 2.0 * exp(-91.21 / 5000.0);
    fu = b / (1.0 + b);
    PT_NEAR(t, r.c_cii, d.c_abund * fu * 2.29e-6 * LT_HC / 157.74e-4, 2e-3, 0.0);
    /* low density: every collisional excitation is radiated, n_e q_lu h nu with the
       Hollenbach & McKee 1989 q_ul = 2.8e-7 (T/100)^-1/2 */
    s = th_state(5000.0, 1.0, 1.0, 1e-3);
    s.fCp = 1.0; s.fO0 = 0.0;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    PT_NEAR(t, r.c_cii, d.c_abund * 1e-3 * 2.8e-7 / sqrt(50.0) * 2.0 * exp(-91.21 / 5000.0) * LT_HC / 157.74e-4, 2e-3, 0.0);
}
static void test_thermal_hydrogen(pt *t) {
    ppd_thermal_state s;
    ppd_thermal_rates r1, r2;
    double T1 = 8000.0, T2 = 12000.0, ratio, lya_e = 118348.0 * LT_KB / LT_EV;
    /* Ly alpha: threshold 10.2 eV (Cen 1992 exponent 118348 K) */
    PT_NEAR(t, lya_e, 10.20, 2e-3, 0.0);
    s = th_state(T1, 1.0, 0.5, 0.5);
    s.fO0 = 0.0;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r1, NULL));
    s.T = T2;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r2, NULL));
    ratio = (r2.c_lya / r1.c_lya) * (1.0 + sqrt(T2 / 1e5)) / (1.0 + sqrt(T1 / 1e5));
    PT_NEAR(t, ratio, exp(-118348.0 / T2 + 118348.0 / T1), 1e-10, 0.0);
    /* free-free: 1.42e-27 g sqrt(T) n_e n_p (Rybicki & Lightman 1979 eq. 5.15b, g = 1.3) */
    PT_NEAR(t, r1.c_ff, 1.42e-27 * 1.3 * sqrt(T1) * 0.5 * 0.5, 1e-12, 0.0);
    /* recombination: each recombination removes ~kT (between 0.5 and 1 kT of alpha_A n_e n_p;
       case A alpha_A(1e4 K) = 4.18e-13 cm^3/s, Osterbrock & Ferland 2006 Table 2.1) */
    s = th_state(1e4, 1.0, 1.0, 1.0);
    s.fO0 = 0.0;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r1, NULL));
    ratio = r1.c_rec / (4.18e-13 * LT_KB * 1e4);
    PT_CHECK(t, ratio > 0.5 && ratio < 1.0);
    PT_MSG(t, "recombination cooling at 1e4 K = %.3f kT alpha_A n_e n_p", ratio);
    /* collisional ionisation: 13.6 eV threshold (157809 K) */
    PT_NEAR(t, 157809.1 * LT_KB / LT_EV, 13.60, 1e-3, 0.0);
}
static void test_thermal_adiabatic(pt *t) {
    ppd_thermal_state s = th_state(6000.0, 1e6, 0.1, 1e5);
    ppd_thermal_rates r;
    /* spherical coasting flow rho ~ r^-2: D ln rho/Dt = -2 v/r; P dV = (1.1 + x_e) k T 2 v/r per H */
    double v = 1e6, rr = 1.5e13;
    s.fO0 = 0.0;
    s.dlnrho_dt = -2.0 * v / rr;
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    PT_NEAR(t, r.c_adiab, 1.2 * LT_KB * 6000.0 * 2.0 * v / rr, 1e-12, 0.0);
    PT_CHECK(t, r.h_comp == 0.0);
    s.dlnrho_dt = 2.0 * v / rr;   /* compression heats */
    PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
    PT_NEAR(t, r.h_comp, 1.2 * LT_KB * 6000.0 * 2.0 * v / rr, 1e-12, 0.0);
    PT_CHECK(t, r.c_adiab == 0.0);
    {   /* flow_work: the isothermal wind's work cancels P dV exactly at T = T_wind and
           nets (1.1 + x_e) k (T_wind - T)|D ln rho/Dt| elsewhere; none: no flow term */
        ppd_line_desc d;
        memset(&d, 0, sizeof d);
        d.flow_work = PPD_FLOW_WORK_ISOTHERMAL;
        s.dlnrho_dt = -2.0 * v / rr; s.T_wind = 6000.0;
        PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
        PT_NEAR(t, r.h_comp, r.c_adiab, 1e-14, 0.0);
        PT_CHECK(t, r.c_adiab > 0);
        s.T_wind = 9000.0;
        PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
        PT_NEAR(t, r.h_comp - r.c_adiab, 1.2 * LT_KB * 3000.0 * 2.0 * v / rr, 1e-12, 0.0);
        s.dlnrho_dt = 2.0 * v / rr;   /* compressed: the same net term, now cooling */
        PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
        PT_NEAR(t, r.h_comp - r.c_adiab, -1.2 * LT_KB * 3000.0 * 2.0 * v / rr, 1e-12, 0.0);
        s.dlnrho_dt = -2.0 * v / rr;
        d.flow_work = PPD_FLOW_WORK_NONE;
        PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r, NULL));
        PT_CHECK(t, r.h_comp == 0.0 && r.c_adiab == 0.0);
        d.flow_work = 3;
        PT_EQ_STATUS(t, ppd_thermal_rates_eval(&d, &s, &r, NULL), PPD_ERR_INVALID_ARG);
        s.T_wind = -1.0;
        PT_EQ_STATUS(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL), PPD_ERR_INVALID_ARG);
        s.T_wind = 0.0;
    }
    s.T = -1.0;
    PT_EQ_STATUS(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL), PPD_ERR_INVALID_ARG);
    s.T = 6000.0; s.x = 1.5;
    PT_EQ_STATUS(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL), PPD_ERR_INVALID_ARG);
}
/* the solver's T balances the exact (untabulated) rates in every cell */
static void test_thermal_ray(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_src src;
    enum { NC = 60 };
    static double re[NC + 1], nH[NC], Tl[NC], ad[NC], T[NC], T2[NC], x[NC], ne[NC], fo[NC], N[NC + 1];
    double r0 = 0.1 * PPD_LINE_AU_CM, r1 = 2.0 * PPD_LINE_AU_CM, col = 0.0, worst = 0.0, worst_e = 0.0;
    int i, k, colder = 1;
    memset(&d, 0, sizeof d);
    d.n_rays = 3; d.n_r = 4; d.n_bins = 100;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    for (k = 0; k < 2; k++) {
        ppd_line_src_defaults(&src);
        src.L_FUV = 0.0;
        src.Phi_EUV = k ? 1e41 : 0.0;
        src.L_X = 1e30;
        for (i = 0; i <= NC; i++) re[i] = r0 * pow(r1 / r0, (double)i / NC);
        for (i = 0; i < NC; i++) {
            double rc = sqrt(re[i] * re[i + 1]) / PPD_LINE_AU_CM;
            nH[i] = 1e8 * pow(rc / 0.1, -1.5); Tl[i] = 8000.0 * 0.1 / rc; ad[i] = 0.0;
        }
        PT_OK(t, ppd_line_ray_thermal(&w, &src, NC, re, nH, Tl, ad, T, x, ne, fo, N, NULL));
        col = 0.0;
        for (i = 0; i < NC; i++) {
            ppd_thermal_state s;
            ppd_thermal_rates r;
            double rc = sqrt(re[i] * re[i + 1]), dr = re[i + 1] - re[i], cm = col + 0.5 * nH[i] * dr, bal;
            memset(&s, 0, sizeof s);
            s.T = T[i]; s.nH = nH[i]; s.x = x[i]; s.ne = ne[i]; s.fO0 = fo[i];
            s.FX = src.L_X / (4.0 * LT_PI * rc * rc) * 2.27e-22 * exp(-2.27e-22 * cm);
            s.euv_ion = (N[i] - N[i + 1]) / (rc * rc * dr * nH[i]);
            PT_OK(t, ppd_thermal_rates_eval(NULL, &s, &r, NULL));
            bal = fabs(log(r.heat / r.cool));
            if (k == 0 && bal > worst) worst = bal;
            if (k == 1 && bal > worst_e) worst_e = bal;
            col += nH[i] * dr;
        }
    }
    PT_MSG(t, "max |ln(heat/cool)| at the solved T, exact rates: X-rays %.2e, X-rays + EUV %.2e", worst, worst_e);
    PT_CHECK(t, worst < 0.01 && worst_e < 0.01);
    /* expansion cools: the same ray with a P dV term is colder everywhere it is warm */
    for (i = 0; i < NC; i++) ad[i] = -3e-7;
    src.Phi_EUV = 0.0;
    PT_OK(t, ppd_line_ray_thermal(&w, &src, NC, re, nH, Tl, NULL, T, x, ne, fo, N, NULL));
    PT_OK(t, ppd_line_ray_thermal(&w, &src, NC, re, nH, Tl, ad, T2, x, ne, fo, N, NULL));
    for (i = 0; i < NC; i++) if (T[i] > 500.0 && !(T2[i] < T[i])) colder = 0;
    PT_CHECK(t, colder);
    /* more X-rays: hotter */
    src.L_X = 1e31;
    PT_OK(t, ppd_line_ray_thermal(&w, &src, NC, re, nH, Tl, NULL, T2, x, ne, fo, N, NULL));
    for (i = 0; i < NC; i++) PT_CHECK(t, T2[i] > T[i]);
    PT_MSG(t, "T at 0.1 / 1 au: %.0f / %.0f K (L_X 1e30), %.0f / %.0f K (1e31)", T[0], T[NC * 3 / 4], T2[0], T2[NC * 3 / 4]);
    PT_EQ_STATUS(t, ppd_line_ray_thermal(&w, &src, NC, re, nH, NULL, NULL, T2, x, ne, fo, N, NULL), PPD_ERR_INVALID_ARG);
    ppd_line_work_destroy(&w);
}

/* X-rays from a source at height h on the axis (desc.xray_h_au): the column
   along the straight path from (0, h) to a wind point against closed forms. */
static double xs_footpoint(double R, double z, double th, double z0) {   /* by intersecting the line with the base cone */
    return (R * sin(th) - z * cos(th)) / (sin(th) - z0 * cos(th));
}
static void test_xray_source(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result r0, r1, r2;
    static double one[NF];
    double th, R0P = 0.5, sP = 0.3, RP, zP, h = 0.05, N, want, L, ta, tb, b;
    int i, k;
    memset(&d, 0, sizeof d);
    d.n_r = 48; d.n_rays = 24;
    d.xray_h_au = h;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    ppd_line_src_defaults(&src);
    src.R_in_au = 0.1; src.n_ref = 1e9;
    make_field(&f, 1.0, 1.0);
    th = f.theta_deg * LT_PI / 180.0;
    RP = R0P * (1.0 + sP * cos(th)); zP = R0P * (f.z0 + sP * sin(th));
    /* 1. uniform rho_hat = 1: n = n_ref R0^-3/2 with R0 linear along the path, so the column is
          n_ref L int (R0(t))^-3/2 dt = n_ref L (2/b) (R_in^-1/2 - R0(P)^-1/2), the entry t_a found by bisection */
    for (i = 0; i < NF; i++) one[i] = 1.0;
    f.rho = one;
    ta = 0.0; tb = 1.0;
    for (k = 0; k < 100; k++) {
        double tm = 0.5 * (ta + tb);
        if (xs_footpoint(tm * RP, h + tm * (zP - h), th, f.z0) < src.R_in_au) ta = tm; else tb = tm;
    }
    b = (R0P - src.R_in_au) / (1.0 - ta);
    L = sqrt(RP * RP + (zP - h) * (zP - h)) * PPD_LINE_AU_CM;
    want = src.n_ref * L * 2.0 / b * (1.0 / sqrt(src.R_in_au) - 1.0 / sqrt(R0P));
    PT_OK(t, ppd_line_xray_column(&w, &f, &src, RP, zP, &N, NULL));
    PT_NEAR(t, N, want, 1e-10, 0.0);
    /* 2. rho_hat = (1+s)^-2, h -> 0: the star-centred ray, s = s_P along it:
          N = n_ref rho_hat(s_P) (r_P/R0_P) 2 (R_in^-1/2 - R0_P^-1/2) */
    make_field(&f, 1.0, 1.0);
    ppd_line_work_destroy(&w);
    d.xray_h_au = 1e-12;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    PT_OK(t, ppd_line_xray_column(&w, &f, &src, RP, zP, &N, NULL));
    want = src.n_ref * pow(1.0 + sP, -2.0) * sqrt(RP * RP + zP * zP) * PPD_LINE_AU_CM / R0P * 2.0 *
           (1.0 / sqrt(src.R_in_au) - 1.0 / sqrt(R0P));
    PT_NEAR(t, N, want, 2e-3, 0.0);
    /* 3. h > 0, rho_hat = (1+s)^-2: a brute-force midpoint sum along the path (2e5 steps, exact rho_hat) */
    ppd_line_work_destroy(&w);
    d.xray_h_au = h;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    PT_OK(t, ppd_line_xray_column(&w, &f, &src, RP, zP, &N, NULL));
    {
        const int M = 200000;
        double sum = 0.0;
        for (k = 0; k < M; k++) {
            double tt = (k + 0.5) / M, R = tt * RP, z = h + tt * (zP - h), R0 = xs_footpoint(R, z, th, f.z0), s;
            if (R0 < src.R_in_au) continue;
            s = (z / R0 - f.z0) / sin(th);
            sum += src.n_ref * pow(R0, -1.5) * pow(1.0 + s, -2.0) / M;
        }
        want = sum * L;
    }
    PT_MSG(t, "column to R0 = %.2f au, s = %.2f from h = %.2f au: %.4g cm^-2 (brute force %.4g); from the star %.4g",
           R0P, sP, h, N, want, src.n_ref * pow(1.0 + sP, -2.0) * sqrt(RP * RP + zP * zP) * PPD_LINE_AU_CM / R0P * 2.0 *
           (1.0 / sqrt(src.R_in_au) - 1.0 / sqrt(R0P)));
    PT_NEAR(t, N, want, 2e-3, 0.0);
    /* the point of the elevated source: the base of an outer line sees less column than along the star's ray
       (which runs through the dense bases of all inner lines), and the innermost line's base almost none */
    {
        double Rb = 0.3 * (1.0 + 1e-3 * cos(th)), zb = 0.3 * (f.z0 + 1e-3 * sin(th)), Nh, Ns;
        PT_OK(t, ppd_line_xray_column(&w, &f, &src, Rb, zb, &Nh, NULL));
        Ns = src.n_ref * pow(1.0 + 1e-3, -2.0) * sqrt(Rb * Rb + zb * zb) * PPD_LINE_AU_CM / 0.3 * 2.0 *
             (1.0 / sqrt(src.R_in_au) - 1.0 / sqrt(0.3));
        PT_MSG(t, "base of the R0 = 0.3 au line: %.4g cm^-2 from h = %.2f au, %.4g from the star", Nh, h, Ns);
        PT_CHECK(t, Nh < 0.9 * Ns);
        PT_OK(t, ppd_line_xray_column(&w, &f, &src, src.R_in_au * (1.0 + 1e-3 * cos(th)), src.R_in_au * (f.z0 + 1e-3 * sin(th)),
                                      &Nh, NULL));
        PT_NEAR(t, Nh, 0.0, 0.0, 1e-6 * Ns);
    }
    /* 4. the spectrum: h -> 0 (path quadrature) matches the star-centred march (cell sums), h > 0 differs */
    PT_OK(t, ppd_line_emit(&w, &f, &src, &r2, NULL));
    ppd_line_work_destroy(&w);
    d.xray_h_au = 1e-9;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    PT_OK(t, ppd_line_emit(&w, &f, &src, &r1, NULL));
    ppd_line_work_destroy(&w);
    d.xray_h_au = 0.0;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    PT_OK(t, ppd_line_emit(&w, &f, &src, &r0, NULL));
    PT_NEAR(t, r1.L6300, r0.L6300, 2e-3, 0.0);
    PT_CHECK(t, fabs(r2.L6300 / r0.L6300 - 1.0) > 1e-2);
    src.thermal = 1;
    PT_OK(t, ppd_line_emit(&w, &f, &src, &r0, NULL));
    ppd_line_work_destroy(&w);
    d.xray_h_au = 1e-9;
    PT_OK(t, ppd_line_work_create(&w, &d, NULL));
    PT_OK(t, ppd_line_emit(&w, &f, &src, &r1, NULL));
    PT_NEAR(t, r1.L6300, r0.L6300, 2e-3, 0.0);
    PT_NEAR(t, r1.xray_absorbed, r0.xray_absorbed, 5e-3, 0.0);   /* exact path integral vs the march's cell sums */
    /* errors: a point below the base cone, a negative height */
    PT_EQ_STATUS(t, ppd_line_xray_column(&w, &f, &src, 0.3, 0.0, &N, NULL), PPD_ERR_INVALID_ARG);
    ppd_line_work_destroy(&w);
    d.xray_h_au = -0.1;
    PT_EQ_STATUS(t, ppd_line_work_create(&w, &d, NULL), PPD_ERR_INVALID_ARG);
}

/* the elevated source's flux geometry: in thin gas (n_ref 1e4, tau(1 keV) ~ 1e-5) the absorbed X-ray
   power is L_X sigma int n / (4 pi d^2) dV with d the distance from (0, h); its change with h against
   the same volume integral done independently in field-line coordinates (R0, s), dV = 2 pi R R0 D dR0 ds,
   D = sin t' - z0 cos t'. A flux taken from the star (1/r^2) instead would leave the ratio at 1.000. */
static double xf_integral(const ppd_line_field *f, double Rin, double Rout, double h) {
    double th = f->theta_deg * LT_PI / 180.0, ct = cos(th), st = sin(th), D = st - f->z0 * ct, sum = 0.0;
    double lr = log(Rout / Rin), ls = log(1e4 / 1e-6);
    int i, j;
    for (i = 0; i < 300; i++) {
        double R0 = Rin * exp(lr * (i + 0.5) / 300);
        for (j = 0; j < 600; j++) {
            double sv = 1e-6 * exp(ls * (j + 0.5) / 600), R = R0 * (1.0 + sv * ct), z = R0 * (f->z0 + sv * st);
            sum += pow(R0, -1.5) * pow(1.0 + sv, -2.0) * R * R0 * D / (R * R + (z - h) * (z - h)) * R0 * sv;
        }
    }
    return sum * lr / 300 * ls / 600;
}
static void test_xray_flux(pt *t) {
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result r;
    const double hs[3] = { 1e-9, 0.05, 0.2 };
    double xa[3], I[3];
    int k;
    make_field(&f, 1.0, 1.0);
    for (k = 0; k < 3; k++) {
        memset(&d, 0, sizeof d);
        d.n_r = 48; d.n_rays = 24; d.xray_h_au = hs[k];
        PT_OK(t, ppd_line_work_create(&w, &d, NULL));
        ppd_line_src_defaults(&src);
        src.R_in_au = 0.1; src.n_ref = 1e4; src.thermal = 1;
        PT_OK(t, ppd_line_emit(&w, &f, &src, &r, NULL));
        xa[k] = r.xray_absorbed;
        I[k] = xf_integral(&f, src.R_in_au, w.d.R_out_au, hs[k]);
        ppd_line_work_destroy(&w);
    }
    for (k = 1; k < 3; k++) {
        PT_MSG(t, "thin gas, h = %.2f au: absorbed X-rays x %.4f of h -> 0 (volume integral x %.4f)", hs[k], xa[k] / xa[0],
               I[k] / I[0]);
        PT_NEAR(t, xa[k] / xa[0], I[k] / I[0], 1.5e-2, 0.0);   /* grid of 24 rays x 48 cells: 0.2-0.6% measured */
        PT_CHECK(t, fabs(I[k] / I[0] - 1.0) > 0.035);           /* the geometry the check must resolve */
    }
}

/* O I fine-structure trapping (desc.fs_escape): the LVG escape probability's
   limits, the Sobolev optical depth, and the cooling in the LTE and thin limits */
static void test_fs_escape(pt *t) {
    ppd_line_desc d;
    ppd_thermal_state s = th_state(1500.0, 1e10, 1e-4, 1e6);
    ppd_thermal_rates r0, r1;
    double lam = 1.0 / 158.265, Z, pl, pu, tau, want, tb;
    PT_NEAR(t, ppd_escape_beta(0.0), 1.0, 0.0, 0.0);
    PT_NEAR(t, ppd_escape_beta(1e-3), 1.0 - 5e-4 + 1e-6 / 6.0, 1e-9, 0.0);   /* 1 - tau/2 + tau^2/6 */
    PT_NEAR(t, ppd_escape_beta(1.0), 1.0 - exp(-1.0), 1e-14, 0.0);
    PT_NEAR(t, ppd_escape_beta(200.0), 1.0 / 200.0, 1e-14, 0.0);              /* tau >> 1: 1/tau */
    PT_CHECK(t, ppd_escape_beta(-0.5) == 1.0);
    PT_CHECK(t, isnan(ppd_escape_beta(NAN)));                                  /* not silently "thin" */
    PT_NEAR(t, ppd_escape_beta(INFINITY), 0.0, 0.0, 0.0);
    /* Sobolev tau of 63 um: (A lambda^3/8 pi)(g_u/g_l) n_l (1 - g_l n_u/(g_u n_l)) / (dv/dl) */
    want = 8.91e-5 * lam * lam * lam / (8.0 * LT_PI) * 0.6 * 3e6 * (1.0 - 5.0 * 1.5e6 / (3.0 * 3e6)) / 2e-6;
    PT_NEAR(t, ppd_oi_sobolev_tau(1, 0, 3e6, 1.5e6, 2e-6), want, 1e-12, 0.0);
    PT_CHECK(t, ppd_oi_sobolev_tau(1, 0, 3e6, 1.5e6, 0.0) == 0.0 && ppd_oi_sobolev_tau(0, 1, 3e6, 1.5e6, 1e-6) == 0.0);
    /* empty lower level: a finite negative (inverted) depth -A lambda^3/(8 pi) n_u/(dv/dl), not 0 x inf = NaN */
    PT_NEAR(t, ppd_oi_sobolev_tau(1, 0, 0.0, 1.5e6, 2e-6), -8.91e-5 * lam * lam * lam / (8.0 * LT_PI) * 1.5e6 / 2e-6, 1e-12, 0.0);
    PT_CHECK(t, isnan(ppd_oi_sobolev_tau(1, 0, 3e6, 1.5e6, NAN)) && isnan(ppd_oi_sobolev_tau(1, 0, NAN, 1.5e6, 2e-6)));
    /* the wind base behind the rim (n_H 1e10, 1500 K, LTE populations, |dv/dl| ~ 2e-6 s^-1 = V_K/R0 at 0.2 au):
       thin, because stimulated emission cancels most of the absorption at T >> 228 K */
    Z = 5.0 + 3.0 * exp(-1.4387770 * 158.265 / 1500.0) + exp(-1.4387770 * 226.977 / 1500.0);
    pl = 5.0 / Z; pu = 3.0 * exp(-1.4387770 * 158.265 / 1500.0) / Z;
    tau = ppd_oi_sobolev_tau(1, 0, 4.9e-4 * 1e10 * pl, 4.9e-4 * 1e10 * pu, 2e-6);
    PT_MSG(t, "63 um Sobolev tau at n_H 1e10, 1500 K, dv/dl 2e-6 s^-1: %.3f (beta %.3f)", tau, ppd_escape_beta(tau));
    /* LTE (n_e 1e13): trapping leaves the populations, so the 63 um cooling is beta(tau_LTE) x thin */
    memset(&d, 0, sizeof d);
    s.ne = 1e13; s.nH = 1e13; s.x = 0.5;
    s.dvdl = 1e-9;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r0, NULL));
    d.fs_escape = 1;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r1, NULL));
    tb = ppd_escape_beta(ppd_oi_sobolev_tau(1, 0, 4.9e-4 * 1e13 * pl, 4.9e-4 * 1e13 * pu, 1e-9));
    PT_CHECK(t, tb < 1e-3);
    PT_NEAR(t, r1.c_oi63 / r0.c_oi63, tb, 1e-5, 0.0);
    PT_NEAR(t, r1.c_oi6300, r0.c_oi6300, 1e-6, 0.0);   /* 6300 not trapped, its level barely moved */
    /* thin limit: a steep gradient (tau ~ 1e-9) gives the optically thin cooling */
    s.ne = 1e6; s.nH = 1e10; s.x = 1e-4; s.dvdl = 1e3;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r1, NULL));
    d.fs_escape = 0;
    PT_OK(t, ppd_thermal_rates_eval(&d, &s, &r0, NULL));
    PT_NEAR(t, r1.c_oi, r0.c_oi, 1e-8, 0.0);
    /* errors */
    s.dvdl = -1.0;
    {   /* the message names the offending dv/dl (it listed every other field but that one) */
        ppd_err e;
        PT_EQ_STATUS(t, ppd_thermal_rates_eval(&d, &s, &r0, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "dv/dl -1") != NULL);
        s.dvdl = NAN;
        PT_EQ_STATUS(t, ppd_thermal_rates_eval(&d, &s, &r0, &e), PPD_ERR_INVALID_ARG);
        PT_CHECK(t, strstr(e.msg, "dv/dl nan") != NULL || strstr(e.msg, "dv/dl -nan") != NULL);
        s.dvdl = -1.0;
    }
    d.fs_escape = 2; s.dvdl = 0.0;
    PT_EQ_STATUS(t, ppd_thermal_rates_eval(&d, &s, &r0, NULL), PPD_ERR_INVALID_ARG);
}

const pt_case pt_suite_line[] = {
    { "lte_limit", test_lte_limit },
    { "coronal_limit", test_coronal_limit },
    { "ncrit", test_ncrit },
    { "ray_ifront", test_ray_ifront },
    { "static_gaussian", test_static_gaussian },
    { "keplerian_ring", test_keplerian_ring },
    { "flux_and_symmetry", test_flux_and_symmetry },
    { "wind_blueshift", test_wind_blueshift },
    { "rays_converge", test_rays_converge },
    { "errors", test_line_errors },
    { "continuum", test_continuum },
    { "thermal_xray", test_thermal_xray },
    { "thermal_pe_euv", test_thermal_pe },
    { "thermal_oi_cii", test_thermal_oi_cii },
    { "thermal_hydrogen", test_thermal_hydrogen },
    { "thermal_adiabatic", test_thermal_adiabatic },
    { "thermal_ray", test_thermal_ray },
    { "xray_source", test_xray_source },
    { "xray_flux", test_xray_flux },
    { "fs_escape", test_fs_escape },
    { 0, 0 }
};
