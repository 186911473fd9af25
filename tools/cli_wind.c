#include "cli.h"
#include <math.h>
/* ppdsbi wind: solve one field line (ppd_wind_solve) and write the table as
   CSV (dimensionless columns; physical ones too when --r0-au is given). */

int cli_wind(int argc, char **argv) {
    double theta = 45.0, va0 = 0.3, cs = 0.08, q = 0.0, z0 = 0.0, omega = 0.0, lmax = 0.0, r0 = 0.0;
    double mstar = 1.0, nref = 5e8;
    int no_rot = 0, ntab = 0, i;
    const char *out = NULL;
    const cli_opt opts[] = {
        { "--theta", CLI_DBL, &theta, "field-line angle from the midplane, deg (45)" },
        { "--va0", CLI_DBL, &va0, "V_A0/V_K0 at the base (0.3)" },
        { "--cs", CLI_DBL, &cs, "c_s/V_K0 (0.08)" },
        { "--q", CLI_DBL, &q, "field-law crossover q in (0,1] (0.5)" },
        { "--z0", CLI_DBL, &z0, "base height z0/R0 (0.15)" },
        { "--omega", CLI_DBL, &omega, "field-line rotation in V_K0/R0 (1)" },
        { "--no-rotation", CLI_FLAG, &no_rot, "omega = 0 (Parker-type test)" },
        { "--lambda-max", CLI_DBL, &lmax, "largest lever arm lambda = R_A^2 searched (1000)" },
        { "--n", CLI_INT, &ntab, "log-spaced table points (240)" },
        { "--r0-au", CLI_DBL, &r0, "footpoint radius in au: adds physical columns" },
        { "--mstar", CLI_DBL, &mstar, "stellar mass in M_sun (1; with --r0-au)" },
        { "--nref", CLI_DBL, &nref, "n_H at the base of the 1 au line, cm^-3 (5e8; rho0 ~ R0^-3/2)" },
        { "--out", CLI_STR, &out, "output CSV path (required)" },
        { NULL, CLI_STR, NULL, NULL }
    };
    const char *summary = "solve the magnetothermal wind along one straight field line; write CSV";
    ppd_wind_desc d;
    ppd_wind_sol w;
    ppd_err err;
    ppd_status st;
    ppd_buf b;
    double vk = 0, rho0 = 0, bunit = 0;

    int rc;
    if ((rc = cli_args("wind", summary, argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!out) {
        fprintf(stderr, "ppdsbi wind: --out is required\n");
        cli_usage("wind", summary, opts);
        return CLI_USAGE;
    }
    if (r0 < 0 || mstar <= 0 || nref <= 0 || ntab < 0) {
        fprintf(stderr, "ppdsbi wind: --r0-au must be >= 0, --mstar and --nref > 0, --n >= 0\n");
        cli_usage("wind", summary, opts);
        return CLI_USAGE;
    }
    memset(&d, 0, sizeof d);
    d.theta_deg = theta; d.va0 = va0; d.cs = cs; d.q = q; d.z0 = z0; d.omega = omega;
    d.no_rotation = no_rot; d.lambda_max = lmax; d.n_table = ntab;
    st = ppd_wind_solve(&d, &w, &err);
    if (st != PPD_OK) {
        fprintf(stderr, "ppdsbi wind: %s\n", err.msg);
        if (st == PPD_ERR_INVALID_ARG) cli_usage("wind", summary, opts);
        return st == PPD_ERR_INVALID_ARG ? CLI_USAGE : cli_exit_for(st);
    }
    if (r0 > 0) {
        /* V_K0 = sqrt(G M / R0); rho0 = 1.4 m_H n_ref (R0/au)^-3/2; B unit sqrt(4 pi rho0) V_K0 */
        vk = 29.78469 * sqrt(mstar / r0);                          /* km/s */
        rho0 = 1.4 * 1.6735575e-24 * nref * pow(r0, -1.5);          /* g/cm^3 */
        bunit = sqrt(4.0 * 3.14159265358979323846 * rho0) * vk * 1e5; /* G */
    }
    memset(&b, 0, sizeof b);
    ppd_buf_printf(&b, "s[R0],R[R0],z[R0],rho[rho0],vp[V_K0],vphi[V_K0],bphi[sqrt(4pi rho0) V_K0],M2[1]");
    if (r0 > 0) ppd_buf_printf(&b, ",s[au],R[au],z[au],n_H[cm^-3],vp[km/s],vphi[km/s],bphi[G]");
    ppd_buf_printf(&b, "\n");
    for (i = 0; i < w.n; i++) {
        double M2 = w.k * w.k / w.rho[i];
        ppd_buf_printf(&b, "%.10g,%.10g,%.10g,%.10g,%.10g,%.10g,%.10g,%.10g", w.s[i], w.R[i], w.z[i], w.rho[i],
                       w.vp[i], w.vphi[i], w.bphi[i], M2);
        if (r0 > 0)
            ppd_buf_printf(&b, ",%.10g,%.10g,%.10g,%.10g,%.10g,%.10g,%.10g", w.s[i] * r0, w.R[i] * r0, w.z[i] * r0,
                           nref * pow(r0, -1.5) * w.rho[i], w.vp[i] * vk, w.vphi[i] * vk, w.bphi[i] * bunit);
        ppd_buf_printf(&b, "\n");
    }
    if (b.failed) {
        ppd_buf_free(&b);
        ppd_wind_sol_free(&w);
        fprintf(stderr, "ppdsbi wind: out of memory building the CSV\n");
        return CLI_IO;
    }
    st = ppd_io_write_atomic(out, b.data, b.len, &err);
    ppd_buf_free(&b);
    if (st != PPD_OK) {
        ppd_wind_sol_free(&w);
        fprintf(stderr, "ppdsbi wind: %s\n", err.msg);
        return cli_exit_for(st);
    }
    printf("wind: theta'=%g deg z0=%g q=%g va0=%g cs=%g omega=%g\n", w.theta_deg, w.z0, w.q, w.va0, w.cs, w.omega);
    if (w.lambda > 0)
        printf("eigenvalues: k=%.10g lambda=%.10g (R_A=%.6g R0) eps0=%.10g vp0=%.6g V_K0\n", w.k, w.lambda,
               sqrt(w.lambda), w.eps0, w.vp0);
    else
        printf("eigenvalues: k=%.10g (no rotation: no lambda) eps0=%.10g vp0=%.6g V_K0\n", w.k, w.eps0, w.vp0);
    printf("critical points (arc length s/R0): slow=%.6g alfven=%.6g fast=%.6g%s\n", w.s_slow, w.s_alfven,
           w.s_fast, w.s_fast < 0 ? " (negative = not reached)" : "");
    if (r0 > 0)
        printf("physical (R0=%g au, M*=%g Msun): V_K0=%.4g km/s, rho0=%.4g g/cm^3, vp0=%.4g km/s\n", r0, mstar, vk,
               rho0, w.vp0 * vk);
    printf("wrote %d rows to %s\n", w.n, out);
    ppd_wind_sol_free(&w);
    return CLI_OK;
}
