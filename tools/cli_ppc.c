#include "cli.h"
#include <math.h>
#include <unistd.h>
/* ppdsbi ppc --model M --x X.npy --samples S.npy --out ppc.svg [--json ppc.json]:
   posterior predictive check. n posterior samples (evenly spaced in S) are
   forward-modelled with the model's observation model (LSF, grid, nuisances;
   no training noise), the observed errors (X.json from `ppdsbi observe`) are
   added, and the observed spectrum is drawn over the 68% / 95% predictive
   band with residuals (x - median)/sigma. Printed and written (JSON):
   chi^2 per degree of freedom of x against the predictive median (all good
   pixels: dof = N - D; and the line pixels, where the median line exceeds 5%
   of its peak), and the observed vs predicted FWHM, peak velocity and
   equivalent width (predicted: median and 16-84% of the noise-free samples)
   over the line window |v| < cont_fit_v (150 km/s for other models).
   Masked (in-painted) pixels are drawn grey and left out of chi^2. */

static int cli__cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
static double cli__q(double *v, int n, double p) {   /* v sorted */
    double pos = p * (n - 1);
    int i = (int)floor(pos);
    if (i >= n - 1) return v[n - 1];
    return v[i] + (pos - i) * (v[i + 1] - v[i]);
}

int cli_ppc(int argc, char **argv) {
    const char *model = NULL, *xpath = NULL, *spath = NULL, *out = NULL, *jout = NULL, *title = NULL;
    long n_use = 200, seed = 0;
    int rc = CLI_OK, L, D, ns, i, k, ok = 0, nfail = 0, ngood = 0, nline = 0;
    char jp[4200], *xj = NULL, *js = NULL;
    size_t jcap = 0;
    int k0 = 0, k1 = 0;
    double swin, sv_lo = 0.0;
    ppd_sbi_model m;
    ppd_array x, s;
    ppd_obs_model om;
    ppd_obs_work w;
    ppd_err e;
    ppd_status st;
    float *clean = NULL, *pred = NULL;
    double *sig = NULL, *col = NULL, *q[5], *med_clean = NULL, *fw = NULL, *vp = NULL, *ew = NULL, *vv = NULL, *res = NULL;
    unsigned char *mk = NULL;
    double chi2 = 0, chi2l = 0, base;
    ppd_obs_stats so;
    ppd_rng r;
    const cli_opt opts[] = {
        { "--model", CLI_STR, &model, "model file (trained on `ppdsbi simulate` data) [required]" },
        { "--x", CLI_STR, &xpath, "X.npy from ppdsbi observe (its X.json gives sigma and the mask) [required]" },
        { "--samples", CLI_STR, &spath, "posterior samples S.npy (n x D) from ppdsbi posterior [required]" },
        { "--out", CLI_STR, &out, "ppc.svg to write [required]" },
        { "--json", CLI_STR, &jout, "JSON report [ppc.svg -> ppc.json]" },
        { "-n", CLI_LONG, &n_use, "samples to forward-model [200]" },
        { "--seed", CLI_LONG, &seed, "seed of the predictive noise [0]" },
        { "--title", CLI_STR, &title, "figure title [the X path]" },
        { NULL, CLI_STR, NULL, NULL } };
    const char *summary = "posterior predictive check: observed spectrum over the 68/95% predictive band + residuals (SVG, JSON)";
    memset(&m, 0, sizeof m); memset(&x, 0, sizeof x); memset(&s, 0, sizeof s); memset(&om, 0, sizeof om); memset(&w, 0, sizeof w);
    for (i = 0; i < 5; i++) q[i] = NULL;
    if ((rc = cli_args("ppc", summary, argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!model || !xpath || !spath || !out) { fprintf(stderr, "ppdsbi ppc: --model, --x, --samples and --out are required\n"); cli_usage("ppc", summary, opts); return CLI_USAGE; }
    if (n_use < 10 || n_use > 100000 || seed < 0) { fprintf(stderr, "ppdsbi ppc: -n must be 10..1e5, --seed >= 0\n"); return CLI_USAGE; }
    {
        static char jbuf[4200];
        size_t n = strlen(out);
        if (!jout) {
            if (n > 4 && !strcmp(out + n - 4, ".svg")) snprintf(jbuf, sizeof jbuf, "%.*s.json", (int)(n - 4), out);
            else snprintf(jbuf, sizeof jbuf, "%s.json", out);
            jout = jbuf;
        }
    }
    if ((st = ppd_io_check_writable(out, &e)) != PPD_OK || (st = ppd_io_check_writable(jout, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); return cli_exit_for(st); }
    if (ppd_sbi_load(&m, model, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s: %s\n", model, e.msg); return cli_exit_for(e.status); }
    L = m.l; D = m.d;
    if (!m.meta) { fprintf(stderr, "ppdsbi ppc: %s stores no meta.json: cannot rebuild its forward model\n", model); rc = CLI_BAD_INPUT; goto done; }
    if ((rc = cli_obs_check("ppc", m.meta, xpath)) != CLI_OK) goto done;
    if ((rc = cli_obs_model_from_meta("ppc", m.meta, &om)) != CLI_OK) goto done;
    if (om.n_pix != L || om.d_theta != D) {
        fprintf(stderr, "ppdsbi ppc: the model's meta describes %d pixels x %d parameters, the network %d x %d\n", om.n_pix, om.d_theta, L, D);
        rc = CLI_BAD_INPUT; goto done;
    }
    if (ppd_npy_load(xpath, &x, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s: %s\n", xpath, e.msg); rc = cli_exit_for(e.status); goto done; }
    if (x.ndim != 1 || (int)x.shape[0] != L) { fprintf(stderr, "ppdsbi ppc: %s: want one spectrum of %d pixels\n", xpath, L); rc = CLI_BAD_INPUT; goto done; }
    if ((rc = cli_check_spectra("ppc", xpath, &x, 1, L)) != CLI_OK) goto done;
    if (ppd_npy_load(spath, &s, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s: %s\n", spath, e.msg); rc = cli_exit_for(e.status); goto done; }
    if (!((s.ndim == 2 && (int)s.shape[1] == D) || (s.ndim == 3 && s.shape[0] == 1 && (int)s.shape[2] == D)) || s.size < (size_t)D) {
        fprintf(stderr, "ppdsbi ppc: %s: want posterior samples (n x %d)\n", spath, D); rc = CLI_BAD_INPUT; goto done;
    }
    ns = (int)(s.size / (size_t)D);
    for (i = 0; i < (int)s.size; i++) if (!isfinite(s.data[i])) { fprintf(stderr, "ppdsbi ppc: %s: sample %d is not finite\n", spath, i / D); rc = CLI_BAD_INPUT; goto done; }
    if (n_use > ns) n_use = ns;
    sig = (double *)malloc(sizeof(double) * (size_t)L);
    mk = (unsigned char *)calloc((size_t)L, 1);
    vv = (double *)malloc(sizeof(double) * (size_t)L);
    res = (double *)malloc(sizeof(double) * (size_t)L);
    med_clean = (double *)malloc(sizeof(double) * (size_t)L);
    clean = (float *)malloc(sizeof(float) * (size_t)n_use * (size_t)L);
    pred = (float *)malloc(sizeof(float) * (size_t)n_use * (size_t)L);
    col = (double *)malloc(sizeof(double) * (size_t)n_use);
    fw = (double *)malloc(sizeof(double) * (size_t)n_use); vp = (double *)malloc(sizeof(double) * (size_t)n_use);
    ew = (double *)malloc(sizeof(double) * (size_t)n_use);
    for (i = 0; i < 5; i++) q[i] = (double *)malloc(sizeof(double) * (size_t)L);
    jcap = 16384 + (size_t)L * 48;
    js = (char *)malloc(jcap);
    if (!sig || !mk || !vv || !res || !med_clean || !clean || !pred || !col || !fw || !vp || !ew || !q[0] || !q[1] || !q[2] || !q[3] || !q[4] || !js) {
        fprintf(stderr, "ppdsbi ppc: out of memory\n"); rc = CLI_IO; goto done;
    }
    /* errors and mask from X.json; else the model's own noise */
    cli_obs_json_path(xpath, jp, sizeof jp);
    xj = access(jp, R_OK) == 0 ? cli_obs_slurp(jp) : NULL;
    if (xj && strstr(xj, "\"sigma\":") && strstr(xj, "\"mask\":")) {
        const char *p = strstr(xj, "\"sigma\":") + 8, *mq = strstr(xj, "\"mask\":") + 7;
        while (*p == ' ' || *p == '[') p++;
        for (k = 0; k < L; k++) {
            char *end;
            sig[k] = strtod(p, &end);
            if (end == p || !(sig[k] > 0)) { fprintf(stderr, "ppdsbi ppc: %s: sigma entry %d malformed\n", jp, k); rc = CLI_BAD_INPUT; goto done; }
            p = end; while (*p == ',' || *p == ' ' || *p == '\n') p++;
        }
        while (*mq == ' ') mq++;
        if (*mq == '"') mq++;
        for (k = 0; k < L && (mq[k] == '0' || mq[k] == '1'); k++) mk[k] = (unsigned char)(mq[k] == '1');
        if (k != L) { fprintf(stderr, "ppdsbi ppc: %s: mask has %d of %d pixels\n", jp, k, L); rc = CLI_BAD_INPUT; goto done; }
    } else if (om.active && (om.d.sigma_pix || om.d.snr_hi > 0)) {
        for (k = 0; k < L; k++) sig[k] = om.d.sigma_pix ? (double)om.d.sigma_pix[k] : 1.0 / sqrt(om.d.snr_lo * om.d.snr_hi);
        fprintf(stderr, "ppdsbi ppc: no %s: sigma = the model's %s\n", jp, om.d.sigma_pix ? "error array" : "geometric-mean S/N");
    } else { fprintf(stderr, "ppdsbi ppc: no %s (from ppdsbi observe) and a noise-free model: no errors to compare with\n", jp); rc = CLI_BAD_INPUT; goto done; }
    if ((st = ppd_obs_work_create(&w, &om, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    base = om.active && om.d.shape ? 0.0 : 1.0;
    /* FWHM, peak and EW over the line window only: on a wide grid the
       continuum's photospheric lines and spikes would otherwise enter them */
    swin = om.active && om.d.cont_fit ? om.d.cont_fit_v : 150.0;
    for (k0 = 0; k0 < L && ppd_obs_vpix(&om, k0) <= -swin; k0++) {}
    for (k1 = L; k1 > k0 && ppd_obs_vpix(&om, k1 - 1) >= swin; k1--) {}
    if (k1 - k0 < 2) { k0 = 0; k1 = L; }
    sv_lo = om.v_lo + k0 * om.dv;
    ppd_rng_seed(&r, (uint64_t)seed, 0x99c);
    for (i = 0; i < n_use; i++) {
        double th[64];
        int j, si = (int)((double)i * ns / n_use);
        float *c = clean + (size_t)ok * L, *pp = pred + (size_t)ok * L;
        ppd_obs_stats st1;
        for (j = 0; j < D && j < 64; j++) th[j] = s.data[(size_t)si * D + j];
        if (ppd_obs_simulate(&om, th, c, NULL, NULL, &w, NULL, &e) != PPD_OK) { nfail++; continue; }
        for (k = 0; k < L; k++) pp[k] = (float)((double)c[k] + sig[k] * ppd_rng_normal(&r));
        if (ppd_obs_stats_compute(c + k0, NULL, k1 - k0, sv_lo, om.dv, base, &st1, &e) != PPD_OK) { nfail++; continue; }
        fw[ok] = st1.fwhm; vp[ok] = st1.v_peak; ew[ok] = st1.ew;
        ok++;
        if (i % 20 == 19) fprintf(stderr, "\rppc: %d/%ld samples forward-modelled", i + 1, n_use);
    }
    fprintf(stderr, "\rppc: %d of %ld samples forward-modelled (%d failed: no wind / no emission)\n", ok, n_use, nfail);
    if (ok < 10) { fprintf(stderr, "ppdsbi ppc: only %d samples could be forward-modelled\n", ok); rc = CLI_NUMERIC; goto done; }
    for (k = 0; k < L; k++) {
        static const double ps[5] = { 0.025, 0.16, 0.5, 0.84, 0.975 };
        int j;
        for (i = 0; i < ok; i++) col[i] = pred[(size_t)i * L + k];
        qsort(col, (size_t)ok, sizeof *col, cli__cmpd);
        for (j = 0; j < 5; j++) q[j][k] = cli__q(col, ok, ps[j]);
        for (i = 0; i < ok; i++) col[i] = clean[(size_t)i * L + k];
        qsort(col, (size_t)ok, sizeof *col, cli__cmpd);
        med_clean[k] = cli__q(col, ok, 0.5);
        vv[k] = ppd_obs_vpix(&om, k);
    }
    {
        double pk = 0;
        for (k = 0; k < L; k++) if (med_clean[k] - base > pk) pk = med_clean[k] - base;
        for (k = 0; k < L; k++) {
            double rr = ((double)x.data[k] - med_clean[k]) / sig[k];
            res[k] = mk[k] ? (double)NAN : rr;
            if (mk[k]) continue;
            chi2 += rr * rr; ngood++;
            if (med_clean[k] - base > 0.05 * pk) { chi2l += rr * rr; nline++; }
        }
    }
    if (ppd_obs_stats_compute(x.data + k0, mk + k0, k1 - k0, sv_lo, om.dv, base, &so, &e) != PPD_OK) { memset(&so, 0, sizeof so); so.fwhm = so.v_peak = so.ew = NAN; }
    qsort(fw, (size_t)ok, sizeof *fw, cli__cmpd); qsort(vp, (size_t)ok, sizeof *vp, cli__cmpd); qsort(ew, (size_t)ok, sizeof *ew, cli__cmpd);
    /* figure */
    {
        ppd_svg svg;
        ppd_plot_axes ax;
        ppd_plot_axes_desc ad;
        ppd_plot_style ls;
        double ymin = INFINITY, ymax = -INFINITY, *xd = res;   /* reuse below */
        double *xo = (double *)malloc(sizeof(double) * (size_t)L), *xm = (double *)malloc(sizeof(double) * (size_t)L);
        char t1[512], t2[256];
        if (!xo || !xm) { free(xo); free(xm); fprintf(stderr, "ppdsbi ppc: out of memory\n"); rc = CLI_IO; goto done; }
        for (k = 0; k < L; k++) {
            xo[k] = mk[k] ? NAN : x.data[k]; xm[k] = mk[k] ? x.data[k] : NAN;
            ymin = fmin(ymin, fmin(x.data[k], q[0][k])); ymax = fmax(ymax, fmax(x.data[k], q[4][k]));
        }
        if ((st = ppd_svg_begin(&svg, 760, 560, NULL, &e)) != PPD_OK) { free(xo); free(xm); fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
        snprintf(t1, sizeof t1, "Posterior predictive check: %s", title ? title : xpath);
        ppd_svg_text(&svg, 20, 24, t1, 14, "start", 0.0, NULL);
        snprintf(t2, sizeof t2, "chi2/dof %.2f (all %d px), %.2f (line %d px); FWHM obs %.1f / pred %.1f km/s; v_peak %.1f / %.1f km/s; %d samples",
                 chi2 / (ngood > D ? ngood - D : 1), ngood, nline ? chi2l / nline : 0.0, nline, so.fwhm, cli__q(fw, ok, 0.5), so.v_peak,
                 cli__q(vp, ok, 0.5), ok);
        ppd_svg_text(&svg, 20, 44, t2, 11, "start", 0.0, "#444");
        memset(&ad, 0, sizeof ad);
        ad.x = 80; ad.y = 70; ad.w = 650; ad.h = 320;
        ad.xmin = om.v_lo; ad.xmax = om.v_lo + L * om.dv; ad.ymin = ymin - 0.03 * (ymax - ymin); ad.ymax = ymax + 0.12 * (ymax - ymin);
        ad.no_xtick_labels = 1; ad.ylabel = base == 1.0 ? "flux / continuum" : "flux / line flux [per km/s]";
        if ((st = ppd_plot_axes_begin(&ax, &svg, &ad, &e)) != PPD_OK) { free(xo); free(xm); ppd_svg_free(&svg); fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
        memset(&ls, 0, sizeof ls); ls.color = "#1f77b4"; ls.opacity = 0.22; ls.label = "95% predictive";
        ppd_plot_band(&ax, vv, q[0], q[4], (size_t)L, &ls);
        ls.opacity = 0.45; ls.label = "68% predictive";
        ppd_plot_band(&ax, vv, q[1], q[3], (size_t)L, &ls);
        memset(&ls, 0, sizeof ls); ls.color = "#1f77b4"; ls.width = 1.4; ls.label = "predictive median (no noise)";
        ppd_plot_line(&ax, vv, med_clean, (size_t)L, &ls);
        memset(&ls, 0, sizeof ls); ls.color = "#111111"; ls.width = 1.0; ls.label = "observed";
        ppd_plot_line(&ax, vv, xo, (size_t)L, &ls);
        memset(&ls, 0, sizeof ls); ls.color = "#999999"; ls.marker = 1.8; ls.label = "masked (in-painted)";
        ppd_plot_points(&ax, vv, xm, (size_t)L, &ls);
        ppd_plot_axes_end(&ax);
        memset(&ad, 0, sizeof ad);
        ad.x = 80; ad.y = 400; ad.w = 650; ad.h = 110;
        ad.xmin = om.v_lo; ad.xmax = om.v_lo + L * om.dv; ad.ymin = -5; ad.ymax = 5; ad.n_yticks = 5;
        ad.ylabel = "(obs - med)/sigma"; ad.xlabel = "v (star frame) [km/s]"; ad.legend = -1;
        if ((st = ppd_plot_axes_begin(&ax, &svg, &ad, &e)) == PPD_OK) {
            double *c5 = xo;
            memset(&ls, 0, sizeof ls); ls.color = "#888888"; ls.width = 0.8; ls.dash = "3,3";
            ppd_plot_hline(&ax, 0.0, &ls); ppd_plot_hline(&ax, 2.0, &ls); ppd_plot_hline(&ax, -2.0, &ls);
            for (k = 0; k < L; k++) c5[k] = isfinite(xd[k]) ? fmax(-4.9, fmin(4.9, xd[k])) : (double)NAN;
            memset(&ls, 0, sizeof ls); ls.color = "#111111"; ls.width = 0.9;
            ppd_plot_line(&ax, vv, c5, (size_t)L, &ls);
            ppd_plot_axes_end(&ax);
        }
        free(xo); free(xm);
        st = ppd_svg_save(&svg, out, &e);
        ppd_svg_free(&svg);
        if (st != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); rc = cli_exit_for(st); goto done; }
    }
    {
        int jl = snprintf(js, jcap,
            "{\n  \"format\": \"ppdsbi-ppc\",\n  \"model\": \"%s\",\n  \"x\": \"%s\",\n  \"samples_used\": %d,\n  \"samples_failed\": %d,\n"
            "  \"chi2\": %.6g,\n  \"good_pixels\": %d,\n  \"dof\": %d,\n  \"chi2_dof\": %.6g,\n"
            "  \"line_pixels\": %d,\n  \"chi2_per_line_pixel\": %.6g,\n  \"chi2_per_continuum_pixel\": %.6g,\n"
            "  \"chi2_definition\": \"sum over unmasked pixels of ((x - predictive median)/sigma)^2; dof = good pixels - D\",\n"
            "  \"observed\": {\"fwhm_kms\": %.6g, \"v_peak_kms\": %.6g, \"ew\": %.6g, \"peak\": %.6g},\n"
            "  \"predicted\": {\"fwhm_kms\": [%.6g, %.6g, %.6g], \"v_peak_kms\": [%.6g, %.6g, %.6g], \"ew\": [%.6g, %.6g, %.6g]},\n"
            "  \"predicted_quantiles\": \"16, 50, 84 percent of the noise-free forward models\",\n"
            "  \"stats_window_kms\": [%.6g, %.6g],\n"
            "  \"ew_unit\": \"%s\",\n  \"figure\": \"%s\",\n"
            "  \"arrays\": \"per model pixel: median = the noise-free predictive median, residual = (x - median)/sigma (null: masked)\",\n"
            "  \"median\": [",
            model, xpath, ok, nfail, chi2, ngood, ngood - D, chi2 / (ngood > D ? ngood - D : 1), nline, nline ? chi2l / nline : 0.0,
            ngood > nline ? (chi2 - chi2l) / (ngood - nline) : 0.0,
            so.fwhm, so.v_peak, so.ew, so.peak, cli__q(fw, ok, 0.16), cli__q(fw, ok, 0.5), cli__q(fw, ok, 0.84), cli__q(vp, ok, 0.16),
            cli__q(vp, ok, 0.5), cli__q(vp, ok, 0.84), cli__q(ew, ok, 0.16), cli__q(ew, ok, 0.5), cli__q(ew, ok, 0.84),
            sv_lo, sv_lo + (k1 - k0) * om.dv,
            base == 1.0 ? "Angstrom (emission > 0)" : "integral of the shape-normalised line (1 by construction)", out);
        for (k = 0; k < L && jl > 0 && (size_t)jl < jcap - 64; k++)
            jl += snprintf(js + jl, jcap - (size_t)jl, "%s%.7g", k ? ", " : "", med_clean[k]);
        if (jl > 0 && (size_t)jl < jcap - 64) jl += snprintf(js + jl, jcap - (size_t)jl, "],\n  \"residual\": [");
        for (k = 0; k < L && jl > 0 && (size_t)jl < jcap - 64; k++) {
            if (isfinite(res[k])) jl += snprintf(js + jl, jcap - (size_t)jl, "%s%.5g", k ? ", " : "", res[k]);
            else jl += snprintf(js + jl, jcap - (size_t)jl, "%snull", k ? ", " : "");
        }
        if (jl > 0 && (size_t)jl < jcap - 64) jl += snprintf(js + jl, jcap - (size_t)jl, "]\n}\n");
        if (jl <= 0 || (size_t)jl >= jcap - 1 || k < L) { fprintf(stderr, "ppdsbi ppc: report too long (paths?)\n"); remove(out); rc = CLI_IO; goto done; }
        if ((st = ppd_io_write_atomic(jout, js, (size_t)jl, &e)) != PPD_OK) { fprintf(stderr, "ppdsbi ppc: %s\n", e.msg); remove(out); rc = cli_exit_for(st); goto done; }
    }
    printf("ppc %s: %d samples; chi2/dof %.3f (%d good pixels, D = %d); line pixels %d: chi2/pixel %.3f\n", xpath, ok,
           chi2 / (ngood > D ? ngood - D : 1), ngood, D, nline, nline ? chi2l / nline : 0.0);
    printf("  %-10s %10s %28s\n", "", "observed", "predicted median [16, 84]");
    printf("  %-10s %10.2f %10.2f [%7.2f, %7.2f]\n", "FWHM km/s", so.fwhm, cli__q(fw, ok, 0.5), cli__q(fw, ok, 0.16), cli__q(fw, ok, 0.84));
    printf("  %-10s %10.2f %10.2f [%7.2f, %7.2f]\n", "v_peak", so.v_peak, cli__q(vp, ok, 0.5), cli__q(vp, ok, 0.16), cli__q(vp, ok, 0.84));
    printf("  %-10s %10.4f %10.4f [%7.4f, %7.4f]\n", base == 1.0 ? "EW A" : "area", so.ew, cli__q(ew, ok, 0.5), cli__q(ew, ok, 0.16), cli__q(ew, ok, 0.84));
    printf("wrote %s and %s\n", out, jout);
done:
    ppd_obs_work_destroy(&w);
    ppd_obs_destroy(&om);
    ppd_sbi_destroy(&m);
    ppd_array_free(&x, NULL); ppd_array_free(&s, NULL);
    free(xj); free(js); free(clean); free(pred); free(sig); free(col); free(med_clean); free(fw); free(vp); free(ew); free(vv); free(res); free(mk);
    for (i = 0; i < 5; i++) free(q[i]);
    return rc;
}
