/* line_profile: one magnetothermal wind -> [O I] 6300 emission -> profiles at
   four inclinations. Prints the line luminosities, then for each inclination
   the centroid, FWHM and peak count, and a coarse ASCII profile.
   Build: make build/line_profile; run: ./build/line_profile            */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <string.h>

int main(void) {
    ppd_wind_desc wd;
    ppd_wind_sol sol;
    ppd_line_desc d;
    ppd_line_work w;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    ppd_err err;
    static double prof[4000];
    const double incs[4] = { 0.0, 30.0, 60.0, 90.0 };
    int i, k;

    memset(&wd, 0, sizeof wd);               /* theta' = 45 deg, V_A0 = 0.3 V_K0, c_s = 0.08 V_K0 */
    wd.theta_deg = 45.0; wd.va0 = 0.3; wd.cs = 0.08;
    if (ppd_wind_solve(&wd, &sol, &err) != PPD_OK) { fprintf(stderr, "wind: %s\n", err.msg); return 1; }

    memset(&d, 0, sizeof d);                 /* defaults: 4000 bins over +-250 km/s, sigma 8 km/s */
    d.n_rays = 121; d.n_r = 40;
    if (ppd_line_work_create(&w, &d, &err) != PPD_OK) { fprintf(stderr, "line: %s\n", err.msg); return 1; }
    f.n = sol.n; f.s = sol.s; f.rho = sol.rho; f.vp = sol.vp; f.vphi = sol.vphi;
    f.theta_deg = wd.theta_deg; f.z0 = 0.15;
    ppd_line_src_defaults(&src);
    src.R_in_au = 0.05; src.n_ref = 8e9; src.T_ref = 8000.0; src.T_slope = 0.75; src.T_max = 8000.0;
    if (ppd_line_emit(&w, &f, &src, &res, &err) != PPD_OK) { fprintf(stderr, "emit: %s\n", err.msg); return 1; }
    printf("wind: lambda = %.3f, k = %.4f | L6300 = %.3g L_sun, L5577/L6300 = %.3f, L6363/L6300 = %.4f\n",
           sol.lambda, sol.k, res.L6300, res.L5577 / res.L6300, res.L6363 / res.L6300);
    printf("6300-weighted: n_e = %.2g cm^-3, T = %.0f K, r = %.3f au, %d emitting cells\n",
           res.lum_ne, res.lum_T, res.lum_r, res.n_cells);

    for (i = 0; i < 4; i++) {
        double lost, sum = 0, cen = 0, peak = 0, dv = 2.0 * w.d.v_max / w.d.n_bins, vl = 0, vr = 0;
        int first = -1, last = -1;
        if (ppd_line_profile(&w, w.cells, w.n_cells, incs[i], prof, &lost, &err) != PPD_OK) {
            fprintf(stderr, "profile: %s\n", err.msg); return 1;
        }
        for (k = 0; k < w.d.n_bins; k++) {
            double v = ppd_line_vbin(&w.d, k);
            sum += prof[k] * dv; cen += prof[k] * dv * v;
            if (prof[k] > peak) peak = prof[k];
        }
        for (k = 0; k < w.d.n_bins; k++) if (prof[k] >= 0.5 * peak) { if (first < 0) first = k; last = k; }
        vl = ppd_line_vbin(&w.d, first); vr = ppd_line_vbin(&w.d, last);
        printf("\ninc = %2.0f deg: flux %.9f (lost %.1e), centroid %+6.2f km/s, FWHM %6.1f km/s\n", incs[i], sum, lost,
               cen / sum, vr - vl);
        for (k = 0; k < w.d.n_bins; k += 160) {   /* every 20 km/s */
            int bar = (int)(50.0 * prof[k] / peak + 0.5), b;
            printf("  %+7.1f |", ppd_line_vbin(&w.d, k));
            for (b = 0; b < bar; b++) putchar('#');
            putchar('\n');
        }
    }
    ppd_line_work_destroy(&w);
    ppd_wind_sol_free(&sol);
    return 0;
}
