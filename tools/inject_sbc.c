/* inject_sbc: calibration of the whole observed-spectrum path on injected cases.
     build/inject_sbc MODEL.ppd OUTDIR [M=300] [N=500] [seed=1] [PIX=0.8]
   For case i: theta ~ the model's prior (9 physical + nuisances, from the
   model's stored meta.json); the noise-free observation (LSF, dv_sys,
   veiling, continuum factor/slope) on the model's fine grid; shifted by a
   stellar RV of 10 + 20 u km/s, resampled onto a foreign grid of PIX km/s
   pixels uniform in log lambda (0.8: an echelle; 9.52: X-shooter VIS's
   0.2 A), in AIR wavelengths, times a continuum of 25
   with a 3% per 100 km/s slope, Gaussian noise at the case's S/N (drawn as the
   model's S/N prior, converted to PIX km/s pixels), written as text and read
   back by ppd_obs_read_text, reduced by ppd_obs_reduce (rv known), and N
   posterior samples drawn. Writes OUTDIR/theta.npy (M, D), post.npy
   (M, N, D), logq_true.npy, logq.npy: rank them with
     ppdsbi sbc --theta OUTDIR/theta.npy --post OUTDIR/post.npy
           --logq-true OUTDIR/logq_true.npy --logq OUTDIR/logq.npy --out sbc.json
   For a model without cont_fit the continuum factor and slope are divided
   out by observe's own continuum fit, so their ranks are not expected to
   be uniform; a cont_fit model (simulate --cont-fit) has no such
   parameters, and its spectra are normalised in the same windows as the
   injected files are here. */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <math.h>

int main(int argc, char **argv) {
    const char *mpath, *out;
    int M = 300, N = 500, seed = 1, D, L, i, k, nf, nfail = 0, done = 0, np;
    ppd_sbi_model m;
    ppd_model_desc md;
    ppd_obs_desc od, odf;
    ppd_obs_model om, omf;
    ppd_obs_work wf;
    ppd_err e;
    float *th_all, *post, *lq, *lt, *yfine, *x, *sg;
    unsigned char *mk;
    double lam0v = ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR), pix = 0.8, step;
    char path[4200], *text;
    double *ef, *vf, *eo, *vo;
    if (argc < 3) { fprintf(stderr, "usage: inject_sbc MODEL.ppd OUTDIR [M=300] [N=500] [seed=1] [PIX=0.8]\n"); return 1; }
    mpath = argv[1]; out = argv[2];
    if (argc > 3) M = atoi(argv[3]);
    if (argc > 4) N = atoi(argv[4]);
    if (argc > 5) seed = atoi(argv[5]);
    if (argc > 6) pix = atof(argv[6]);
    if (M < 2 || N < 10 || !(pix >= 0.05 && pix <= 50)) { fprintf(stderr, "inject_sbc: M >= 2, N >= 10, 0.05 <= PIX <= 50 km/s\n"); return 1; }
    step = pix / PPD_LINE_CLIGHT_KMS;
    np = (int)ceil(1760.0 / pix);   /* foreign pixels over 1760 km/s */
    if (ppd_sbi_load(&m, mpath, NULL, &e) != PPD_OK) { fprintf(stderr, "inject_sbc: %s: %s\n", mpath, e.msg); return 2; }
    if (!m.meta || ppd_obs_desc_from_meta(m.meta, &md, &od, NULL, &e) != PPD_OK || ppd_obs_create(&om, &md, &od, &e) != PPD_OK) {
        fprintf(stderr, "inject_sbc: the model's meta: %s\n", m.meta ? e.msg : "missing"); return 2;
    }
    D = m.d; L = m.l;
    if (om.d_theta != D || om.n_pix != L || !om.active) { fprintf(stderr, "inject_sbc: model is not an observational model\n"); return 2; }
    /* the same observation on the model's own fine grid, no noise */
    odf = od; odf.v_lo = odf.v_hi = odf.dv = 0; odf.snr_lo = odf.snr_hi = 0; odf.sigma_pix = NULL; odf.n_sigma_pix = 0;
    odf.cont_fit = 0; odf.cont_fit_v = 0;   /* the sky's spectrum; observe normalises it */
    if (ppd_obs_create(&omf, &md, &odf, &e) != PPD_OK || ppd_obs_work_create(&wf, &omf, &e) != PPD_OK) { fprintf(stderr, "inject_sbc: %s\n", e.msg); return 2; }
    nf = omf.n_pix;
    th_all = (float *)malloc(sizeof(float) * (size_t)M * D);
    post = (float *)malloc(sizeof(float) * (size_t)M * N * D);
    lq = (float *)malloc(sizeof(float) * (size_t)M * N);
    lt = (float *)malloc(sizeof(float) * (size_t)M);
    yfine = (float *)malloc(sizeof(float) * (size_t)nf);
    x = (float *)malloc(sizeof(float) * (size_t)L); sg = (float *)malloc(sizeof(float) * (size_t)L);
    mk = (unsigned char *)malloc((size_t)L);
    ef = (double *)malloc(sizeof(double) * (size_t)(nf + 1)); vf = (double *)malloc(sizeof(double) * (size_t)nf);
    eo = (double *)malloc(sizeof(double) * (size_t)(np + 1)); vo = (double *)malloc(sizeof(double) * (size_t)np);
    text = (char *)malloc((size_t)np * 48 + 256);
    if (!th_all || !post || !lq || !lt || !yfine || !x || !sg || !mk || !ef || !vf || !eo || !vo || !text) { fprintf(stderr, "inject_sbc: out of memory\n"); return 3; }
    for (k = 0; k <= nf; k++) ef[k] = omf.v_lo + k * omf.dv;
    for (i = 0; i < M; i++) {
        ppd_rng r;
        double th[64], rv, snr, lam_start, vmin = omf.v_lo, vmax = omf.v_lo + nf * omf.dv;
        size_t len = 0;
        int tries, ok = 0, k0, k1;
        ppd_obs_spectrum sp;
        ppd_obs_reduce_desc rd;
        ppd_flow_sample_info si;
        float thf[64];
        ppd_rng_seed(&r, (uint64_t)seed, (uint64_t)i);
        for (tries = 0; tries < 1000 && !ok; tries++) {
            if (ppd_obs_prior_sample(&om, &r, th) != PPD_OK) continue;
            ok = ppd_obs_simulate(&omf, th, yfine, NULL, NULL, &wf, NULL, &e) == PPD_OK;
        }
        if (!ok) { nfail++; continue; }
        rv = 10.0 + 20.0 * ppd_rng_uniform(&r);
        snr = exp(log(od.snr_lo) + (log(od.snr_hi) - log(od.snr_lo)) * ppd_rng_uniform(&r)) * sqrt(pix / om.dv);
        /* foreign file: star-frame velocity edges of the PIX km/s pixels */
        lam_start = lam0v * exp(-880.0 / PPD_LINE_CLIGHT_KMS);
        for (k = 0; k <= np; k++) eo[k] = ppd_obs_doppler(lam_start * exp((k - 0.5) * step), lam0v) - rv;
        for (k = 0; k < nf; k++) vf[k] = yfine[k];
        for (k0 = 0; k0 < np && eo[k0] < vmin; k0++) {}
        for (k1 = np; k1 > 0 && eo[k1] > vmax; k1--) {}
        for (k = 0; k < np; k++) vo[k] = 0.0;
        if (k1 - k0 >= 1 && ppd_obs_rebin(ef, vf, NULL, NULL, nf, eo + k0, k1 - k0, vo + k0, NULL, NULL, &e) != PPD_OK) { nfail++; continue; }
        {   /* beyond the fine grid: the observation's continuum cont (1 + slope v/100), no line */
            double cont = omf.d.cont_lo, slope = omf.d.slope_lo;
            int j;
            for (j = 0; j < omf.n_nuis; j++) {
                if (omf.nuis_kind[j] == PPD_OBS_NUIS_CONT) cont = th[PPD_NPARAM + j];
                if (omf.nuis_kind[j] == PPD_OBS_NUIS_SLOPE) slope = th[PPD_NPARAM + j];
            }
            for (k = 0; k < np; k++)
                if (k < k0 || k >= k1) vo[k] = cont * (1.0 + slope * 0.5 * (eo[k] + eo[k + 1]) / 100.0);
        }
        len = 0;
        len += (size_t)snprintf(text + len, 128, "# injected case %d, rv %.3f\n", i, rv);
        for (k = 0; k < np; k++) {
            double lv = lam_start * exp(k * step), la = ppd_obs_vac_to_air(lv), v = 0.5 * (eo[k] + eo[k + 1]);
            double c = 25.0 * (1.0 + 0.03 * v / 100.0), f = c * vo[k] + (25.0 / snr) * ppd_rng_normal(&r);
            len += (size_t)snprintf(text + len, 48, "%.6f %.7e\n", la, f);
        }
        if (ppd_obs_read_text(text, len, 0, &sp, &e) != PPD_OK) { fprintf(stderr, "case %d: %s\n", i, e.msg); nfail++; continue; }
        memset(&rd, 0, sizeof rd);
        rd.rv = rv; rd.seed = (uint64_t)i; rd.shape = om.d.shape;
        if (!ppd_obs_model_cont_windows(&om, &rd)) {   /* a cont_fit model: its own windows, as observe takes them */
            rd.n_cont = 2; rd.cont_lo[0] = -700; rd.cont_hi[0] = -250; rd.cont_lo[1] = 250; rd.cont_hi[1] = 700;
        }
        if (ppd_obs_reduce(&sp, &rd, L, om.v_lo, om.dv, x, sg, mk, NULL, &e) != PPD_OK) {
            fprintf(stderr, "case %d: %s\n", i, e.msg); ppd_obs_spectrum_free(&sp); nfail++; continue;
        }
        ppd_obs_spectrum_free(&sp);
        for (k = 0; k < D; k++) { thf[k] = (float)th[k]; th_all[(size_t)done * D + k] = thf[k]; }
        if (ppd_sbi_posterior_sample(&m, x, N, &r, post + (size_t)done * N * D, lq + (size_t)done * N, &si, 1, &e) != PPD_OK ||
            ppd_sbi_log_prob(&m, x, 1, thf, lt + done, 1, &e) != PPD_OK) { fprintf(stderr, "case %d: %s\n", i, e.msg); nfail++; continue; }
        done++;
        if (done % 20 == 0) fprintf(stderr, "\rinject_sbc %d/%d cases", done, M);
    }
    fprintf(stderr, "\ninject_sbc: %d cases done, %d failed\n", done, nfail);
    {
        size_t s2[2] = { (size_t)done, (size_t)D }, s3[3] = { (size_t)done, (size_t)N, (size_t)D }, s1[1] = { (size_t)done };
        size_t sq[2] = { (size_t)done, (size_t)N };
        int bad = 0;
        snprintf(path, sizeof path, "%s/theta.npy", out); bad |= ppd_npy_save(path, th_all, 2, s2, &e) != PPD_OK;
        snprintf(path, sizeof path, "%s/post.npy", out); bad |= ppd_npy_save(path, post, 3, s3, &e) != PPD_OK;
        snprintf(path, sizeof path, "%s/logq_true.npy", out); bad |= ppd_npy_save(path, lt, 1, s1, &e) != PPD_OK;
        snprintf(path, sizeof path, "%s/logq.npy", out); bad |= ppd_npy_save(path, lq, 2, sq, &e) != PPD_OK;
        if (bad) { fprintf(stderr, "inject_sbc: %s\n", e.msg); return 3; }
    }
    printf("wrote %s/{theta,post,logq_true,logq}.npy (%d cases x %d samples x %d parameters)\n", out, done, N, D);
    ppd_obs_work_destroy(&wf); ppd_obs_destroy(&omf); ppd_obs_destroy(&om); ppd_sbi_destroy(&m);
    free(th_all); free(post); free(lq); free(lt); free(yfine); free(x); free(sg); free(mk); free(ef); free(vf); free(eo); free(vo); free(text);
    return 0;
}
