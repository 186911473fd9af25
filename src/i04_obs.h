/* ---- >>obs implementation ---- */
#define PPD__OBS_FWHM 2.3548200450309493   /* 2 sqrt(2 ln 2) */

PPD_API int ppd_obs_active(const ppd_obs_desc *d) {
    if (!d) return 0;
    return d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0 || d->lsf_R_lo != 0 || d->lsf_R_hi != 0 || d->v_lo != 0 ||
           d->v_hi != 0 || d->dv != 0 || d->snr_lo != 0 || d->snr_hi != 0 || d->sigma_pix != NULL || d->n_sigma_pix != 0 ||
           d->rv_lo != 0 || d->rv_hi != 0 || d->cont_lo != 0 || d->cont_hi != 0 || d->slope_lo != 0 || d->slope_hi != 0 ||
           d->veil_lo != 0 || d->veil_hi != 0 || d->shape != 0 || d->cont_fit != 0 || d->cont_fit_v != 0;
}

/* Linear continuum a + b v by least squares over the n points (v, y, sig:
   weights 1/sig^2, sig NULL: 1; use NULL: all, else those with use[i]) in 3
   passes, each after the first leaving out points more than 3 rms from the
   previous fit (photospheric and telluric lines); rms = 0 rejects nothing.
   Returns the points of the last pass, or -1 when fewer than 8 or all at one
   velocity. ppd_obs_reduce and the cont_fit simulation share it, so the
   training spectra are normalised exactly as observed ones. */
static int ppd__obs_contfit(const double *v, const double *y, const double *sig, const unsigned char *use, int n,
                            double *a_out, double *b_out, double *rms_out) {
    double a = 0.0, b = 0.0, rms = 0.0;
    int it, i, ng = 0;
    for (it = 0; it < 3; it++) {
        double S0 = 0, S1 = 0, S2 = 0, Sy = 0, Svy = 0, rr = 0.0;
        int rn = 0;
        for (i = 0, ng = 0; i < n; i++) {
            double w;
            if ((use && !use[i]) || (it > 0 && rms > 0 && fabs(y[i] - (a + b * v[i])) > 3.0 * rms)) continue;
            w = sig ? 1.0 / (sig[i] * sig[i]) : 1.0;
            S0 += w; S1 += w * v[i]; S2 += w * v[i] * v[i]; Sy += w * y[i]; Svy += w * v[i] * y[i];
            ng++;
        }
        if (ng < 8 || !(S0 * S2 - S1 * S1 > 0)) return -1;
        {
            double bb = (S0 * Svy - S1 * Sy) / (S0 * S2 - S1 * S1), aa = (Sy - bb * S1) / S0;
            for (i = 0; i < n; i++) {
                double r;
                if ((use && !use[i]) || (it > 0 && rms > 0 && fabs(y[i] - (a + b * v[i])) > 3.0 * rms)) continue;
                r = y[i] - (aa + bb * v[i]); rr += r * r; rn++;
            }
            a = aa; b = bb;
            rms = sqrt(rr / (rn > 2 ? rn - 2 : 1));
        }
    }
    *a_out = a; *b_out = b; *rms_out = rms;
    return ng;
}

static ppd_status ppd__obs_range(const char *what, double lo, double hi, double min_lo, ppd_err *err) {
    if (!isfinite(lo) || !isfinite(hi) || hi < lo)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: %s range [%g, %g] is not lo <= hi", what, lo, hi);
    if (lo < min_lo) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: %s = %g, want >= %g", what, lo, min_lo);
    return PPD_OK;
}

static void ppd__obs_add_nuis(ppd_obs_model *om, int kind, const char *name, const char *unit, double lo, double hi) {
    int j = om->n_nuis++;
    om->nuis_kind[j] = kind;
    om->nuis_info[j].name = name; om->nuis_info[j].unit = unit; om->nuis_info[j].scale = "linear";
    om->nuis_info[j].lo = lo; om->nuis_info[j].hi = hi;
}

PPD_API ppd_status ppd_obs_create(ppd_obs_model *om, const ppd_model_desc *md, const ppd_obs_desc *od, ppd_err *err) {
    ppd_model_desc mdd;
    ppd_obs_desc *d;
    double vmax, dvm, sig_max = 0.0, rvmax, np;
    int k;
    if (!om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_create: model is NULL");
    memset(om, 0, sizeof *om);
    if (md) mdd = *md; else memset(&mdd, 0, sizeof mdd);
    if (od) om->d = *od;
    d = &om->d;
    om->active = ppd_obs_active(d);
    if (om->active && (d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0 || d->lsf_R_lo != 0 || d->lsf_R_hi != 0))
        mdd.line.no_instrument = 1;
    PPD__TRY(ppd_model_init(&om->model, &mdd, err));
    vmax = om->model.d.line.v_max;
    dvm = 2.0 * vmax / om->model.d.line.n_bins;
    om->d_theta = PPD_NPARAM;
    if (!om->active) {
        om->n_pix = om->model.d.line.n_bins; om->v_lo = -vmax; om->dv = dvm;
        return PPD_OK;
    }
    if (om->model.d.norm != PPD_NORM_CONTINUUM)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: an observation model needs norm = continuum (the observed unit)");
    /* LSF */
    if (d->lsf_sigma_hi == 0) d->lsf_sigma_hi = d->lsf_sigma_lo;
    if (d->lsf_R_hi == 0) d->lsf_R_hi = d->lsf_R_lo;
    if ((d->lsf_sigma_lo != 0 || d->lsf_sigma_hi != 0) && (d->lsf_R_lo != 0 || d->lsf_R_hi != 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: give the LSF as sigma or as R, not both");
    if (d->lsf_sigma_hi != 0) {
        PPD__TRY(ppd__obs_range("lsf_sigma (km/s)", d->lsf_sigma_lo, d->lsf_sigma_hi, 1e-3, err));
        sig_max = d->lsf_sigma_hi;
        if (d->lsf_sigma_hi > d->lsf_sigma_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_SIGMA, "sigma_lsf", "km/s", d->lsf_sigma_lo, d->lsf_sigma_hi);
    } else if (d->lsf_R_hi != 0) {
        PPD__TRY(ppd__obs_range("lsf_R", d->lsf_R_lo, d->lsf_R_hi, 100.0, err));
        sig_max = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_lo);
        if (d->lsf_R_hi > d->lsf_R_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_R, "R_lsf", "lambda/FWHM", d->lsf_R_lo, d->lsf_R_hi);
    }
    if (mdd.line.no_instrument) {
        double sig_min = d->lsf_R_hi != 0 ? PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_hi) : d->lsf_sigma_lo;
        if (sig_min < 2.0 * dvm)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: LSF sigma %g km/s is under 2 model bins (%g km/s): raise the model's n_bins",
                               sig_min, dvm);
    }
    /* noise */
    if (d->snr_hi == 0) d->snr_hi = d->snr_lo;
    if (d->snr_hi != 0) PPD__TRY(ppd__obs_range("snr", d->snr_lo, d->snr_hi, 1e-3, err));
    /* nuisances */
    PPD__TRY(ppd__obs_range("rv (km/s)", d->rv_lo, d->rv_hi, -1e4, err));
    PPD__TRY(ppd__obs_range("slope", d->slope_lo, d->slope_hi, -1e3, err));
    PPD__TRY(ppd__obs_range("veil", d->veil_lo, d->veil_hi, 0.0, err));
    if (d->cont_lo == 0 && d->cont_hi == 0) d->cont_lo = d->cont_hi = 1.0;
    if (d->cont_hi == 0) d->cont_hi = d->cont_lo;
    PPD__TRY(ppd__obs_range("cont", d->cont_lo, d->cont_hi, 1e-6, err));
    if (d->shape && (d->cont_lo != 1.0 || d->cont_hi != 1.0 || d->slope_lo != 0 || d->slope_hi != 0 || d->veil_lo != 0 || d->veil_hi != 0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: shape mode removes continuum, slope and veiling: leave them 0");
    if (d->cont_fit_v != 0 && !d->cont_fit) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: cont_fit_v given without cont_fit");
    if (d->cont_fit) {
        if (d->cont_fit != 1 || d->shape)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: cont_fit = %d: want 0 or 1, and not with shape mode", d->cont_fit);
        if (d->cont_lo != 1.0 || d->cont_hi != 1.0 || d->slope_lo != 0 || d->slope_hi != 0)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: cont_fit divides a continuum level and slope out: leave cont and slope 0");
        if (d->cont_fit_v == 0) d->cont_fit_v = 150.0;
        if (!isfinite(d->cont_fit_v) || !(d->cont_fit_v > 0))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: cont_fit_v = %g km/s, want > 0", d->cont_fit_v);
    }
    if (d->rv_hi > d->rv_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_RV, "dv_sys", "km/s", d->rv_lo, d->rv_hi);
    if (d->cont_hi > d->cont_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_CONT, "cont", "continuum", d->cont_lo, d->cont_hi);
    if (d->slope_hi > d->slope_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_SLOPE, "slope", "per 100 km/s", d->slope_lo, d->slope_hi);
    if (d->veil_hi > d->veil_lo) ppd__obs_add_nuis(om, PPD_OBS_NUIS_VEIL, "veil", "r", d->veil_lo, d->veil_hi);
    om->d_theta = PPD_NPARAM + om->n_nuis;
    /* grid */
    if (d->dv == 0) {
        if (d->v_lo != 0 || d->v_hi != 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid v_lo/v_hi given without dv");
        om->n_pix = om->model.d.line.n_bins; om->v_lo = -vmax; om->dv = dvm;
    } else {
        if (!isfinite(d->v_lo) || !isfinite(d->v_hi) || !(d->v_hi > d->v_lo) || !(d->dv > 0) || !isfinite(d->dv))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid [%g, %g] step %g km/s is not lo < hi, dv > 0", d->v_lo, d->v_hi, d->dv);
        np = (d->v_hi - d->v_lo) / d->dv;
        if (fabs(np - floor(np + 0.5)) > 1e-6 || np < 2 || np > 1e6)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: grid span %g km/s is not a whole number (>= 2) of dv = %g",
                               d->v_hi - d->v_lo, d->dv);
        if (d->dv < dvm * (1.0 - 1e-9))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: pixels of %g km/s are finer than the model's bins (%g km/s)", d->dv, dvm);
        om->n_pix = (int)floor(np + 0.5); om->v_lo = d->v_lo; om->dv = d->dv;
    }
    if (d->cont_fit) {
        int nl = 0, nr = 0;
        for (k = 0; k < om->n_pix; k++) {
            double v = ppd_obs_vpix(om, k);
            nl += v <= -d->cont_fit_v; nr += v >= d->cont_fit_v;
        }
        if (nl < 8 || nr < 8)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: cont_fit: %d and %d grid pixels beyond -%g and +%g km/s, want >= 8 each: "
                               "widen the grid or lower cont_fit_v", nl, nr, d->cont_fit_v, d->cont_fit_v);
    }
    rvmax = PPD__MAX(fabs(d->rv_lo), fabs(d->rv_hi));
    if (om->v_lo - rvmax - 4.0 * sig_max < -vmax * (1 + 1e-12) ||
        om->v_lo + om->n_pix * om->dv + rvmax + 4.0 * sig_max > vmax * (1 + 1e-12))
        if (d->dv != 0)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                               "obs: grid [%g, %g] km/s + |dv_sys| %g + 4 LSF sigma %g is outside the model's [-%g, %g]: raise v_max",
                               om->v_lo, om->v_lo + om->n_pix * om->dv, rvmax, 4.0 * sig_max, vmax, vmax);
    if (d->sigma_pix || d->n_sigma_pix) {
        if (!d->sigma_pix || d->n_sigma_pix != om->n_pix)
            return ppd_err_set(err, PPD_ERR_SHAPE, "obs: sigma_pix has %d entries, the grid %d pixels", d->n_sigma_pix, om->n_pix);
        om->sigma_pix = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)om->n_pix);
        if (!om->sigma_pix) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs: sigma_pix");
        for (k = 0; k < om->n_pix; k++) {
            if (!(d->sigma_pix[k] > 0) || !isfinite(d->sigma_pix[k])) {
                ppd_free(NULL, om->sigma_pix); om->sigma_pix = NULL;
                return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs: sigma_pix[%d] = %g, want > 0 and finite", k, (double)d->sigma_pix[k]);
            }
            om->sigma_pix[k] = d->sigma_pix[k];
        }
        d->sigma_pix = om->sigma_pix;
    }
    return PPD_OK;
}

PPD_API void ppd_obs_destroy(ppd_obs_model *om) {
    if (!om) return;
    ppd_free(NULL, om->sigma_pix);
    om->sigma_pix = NULL; om->d.sigma_pix = NULL;
}

PPD_API double ppd_obs_vpix(const ppd_obs_model *om, int k) { return om->v_lo + (k + 0.5) * om->dv; }

PPD_API const ppd_param_info *ppd_obs_param(const ppd_obs_model *om, int i) {
    if (!om || i < 0 || i >= om->d_theta) return NULL;
    if (i < PPD_NPARAM) return ppd_param(i);
    return &om->nuis_info[i - PPD_NPARAM];
}

PPD_API ppd_status ppd_obs_prior_sample(const ppd_obs_model *om, ppd_rng *rng, double *theta) {
    int j;
    PPD__TRY(ppd_prior_sample(rng, theta));
    for (j = 0; j < om->n_nuis; j++)
        theta[PPD_NPARAM + j] = om->nuis_info[j].lo + (om->nuis_info[j].hi - om->nuis_info[j].lo) * ppd_rng_uniform(rng);
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_prior_fn(void *user, ppd_rng *rng, double *theta, int d) {
    const ppd_obs_model *om = (const ppd_obs_model *)user;
    if (!om || d != om->d_theta) return PPD_ERR_SHAPE;
    return ppd_obs_prior_sample(om, rng, theta);
}

PPD_API ppd_status ppd_obs_work_create(ppd_obs_work *w, const ppd_obs_model *om, ppd_err *err) {
    int nb, np;
    if (!w || !om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_work_create: NULL argument");
    memset(w, 0, sizeof *w);
    PPD__TRY(ppd_sim_work_create(&w->sim, &om->model, err));
    nb = om->model.d.line.n_bins; np = om->n_pix;
    w->om = om;
    w->kcap = nb + 1;
    w->xint = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)nb);
    w->conv = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)nb);
    w->kern = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(2 * w->kcap + 1));
    w->edges_in = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(nb + 1));
    w->edges_out = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(np + 1));
    w->val = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)np);
    if (!w->xint || !w->conv || !w->kern || !w->edges_in || !w->edges_out || !w->val) {
        ppd_obs_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_work_create: %d + %d bins", nb, np);
    }
    return PPD_OK;
}

PPD_API void ppd_obs_work_destroy(ppd_obs_work *w) {
    if (!w) return;
    ppd_sim_work_destroy(&w->sim);
    ppd_free(NULL, w->xint); ppd_free(NULL, w->conv); ppd_free(NULL, w->kern);
    ppd_free(NULL, w->edges_in); ppd_free(NULL, w->edges_out); ppd_free(NULL, w->val);
    memset(w, 0, sizeof *w);
}

PPD_API ppd_status ppd_obs_rebin(const double *edges_in, const double *val_in, const double *var_in,
                                 const unsigned char *bad_in, int n_in, const double *edges_out, int n_out,
                                 double *val_out, double *var_out, unsigned char *bad_out, ppd_err *err) {
    int i = 0, k;
    if (!edges_in || !val_in || !edges_out || !val_out || n_in < 1 || n_out < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: NULL argument or empty grid (%d -> %d)", n_in, n_out);
    for (k = 0; k < n_in; k++)
        if (!(edges_in[k + 1] > edges_in[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: input edges %d, %d not increasing (%g, %g)", k, k + 1,
                               edges_in[k], edges_in[k + 1]);
    for (k = 0; k < n_out; k++)
        if (!(edges_out[k + 1] > edges_out[k]))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_rebin: output edges %d, %d not increasing", k, k + 1);
    for (k = 0; k < n_out; k++) {
        double a = edges_out[k], b = edges_out[k + 1], sw = 0.0, swv = 0.0, sw2v = 0.0, cover = 0.0;
        int bad = 0, j;
        while (i < n_in && edges_in[i + 1] <= a) i++;
        for (j = i; j < n_in && edges_in[j] < b; j++) {
            double lo = PPD__MAX(a, edges_in[j]), hi = PPD__MIN(b, edges_in[j + 1]), w = hi - lo;
            if (w <= 0) continue;
            if (bad_in && bad_in[j]) { bad = 1; continue; }
            cover += w;
            sw += w; swv += w * val_in[j];
            if (var_in) sw2v += w * w * var_in[j];
        }
        if (cover < (b - a) * (1.0 - 1e-9)) bad = 1;
        val_out[k] = sw > 0 ? swv / sw : 0.0;
        if (var_out) var_out[k] = sw > 0 ? sw2v / (sw * sw) : 0.0;
        if (bad_out) bad_out[k] = (unsigned char)bad;
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_simulate(const ppd_obs_model *om, const double *theta, float *y, float *clean,
                                    ppd_rng *rng, ppd_obs_work *w, ppd_sim_info *info, ppd_err *err) {
    const ppd_obs_desc *d;
    int nb, np, k, j, J;
    double vmax, h, sig = 0.0, rv = 0.0, cont = 1.0, slope = 0.0, veil = 0.0, snr = 0.0, F = 0.0, Fc = 0.0, sF = 0.0;
    if (!om || !theta || !y || !w || w->om != om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulate: NULL argument or unbound work");
    d = &om->d;
    nb = om->model.d.line.n_bins; np = om->n_pix;
    PPD__TRY(ppd_simulate(&om->model, theta, w->xint, &w->sim, info, err));
    if (!om->active) {
        for (k = 0; k < np; k++) { y[k] = w->xint[k]; if (clean) clean[k] = w->xint[k]; }
        return PPD_OK;
    }
    d = &om->d;
    sig = d->lsf_sigma_lo;
    if (d->lsf_R_lo != 0) sig = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * d->lsf_R_lo);
    rv = d->rv_lo; cont = d->cont_lo; slope = d->slope_lo; veil = d->veil_lo;
    for (j = 0; j < om->n_nuis; j++) {
        double t = theta[PPD_NPARAM + j];
        if (!(t >= om->nuis_info[j].lo && t <= om->nuis_info[j].hi))
            return ppd_err_set(err, isfinite(t) ? PPD_ERR_OUT_OF_PRIOR : PPD_ERR_INVALID_ARG,
                               "obs_simulate: nuisance %s = %g outside [%g, %g]", om->nuis_info[j].name, t,
                               om->nuis_info[j].lo, om->nuis_info[j].hi);
        switch (om->nuis_kind[j]) {
        case PPD_OBS_NUIS_SIGMA: sig = t; break;
        case PPD_OBS_NUIS_R: sig = PPD_LINE_CLIGHT_KMS / (PPD__OBS_FWHM * t); break;
        case PPD_OBS_NUIS_RV: rv = t; break;
        case PPD_OBS_NUIS_CONT: cont = t; break;
        case PPD_OBS_NUIS_SLOPE: slope = t; break;
        default: veil = t; break;
        }
    }
    vmax = om->model.d.line.v_max;
    h = 2.0 * vmax / nb;
    /* LSF: bin-integrated Gaussian (exact for a piecewise-constant input) */
    if (om->model.d.line.no_instrument) {
        double s2 = sig * sqrt(2.0), tot = 0.0;
        J = (int)ceil(5.0 * sig / h);
        if (J > w->kcap) J = w->kcap;
        for (j = -J; j <= J; j++) {
            double kv = 0.5 * (erf(((j + 0.5) * h) / s2) - erf(((j - 0.5) * h) / s2));
            w->kern[j + J] = kv; tot += kv;
        }
        for (j = 0; j <= 2 * J; j++) w->kern[j] /= tot;
        for (k = 0; k < nb; k++) {
            double s = 0.0;
            int lo = k - J < 0 ? 0 : k - J, hi = k + J > nb - 1 ? nb - 1 : k + J, q;
            for (q = lo; q <= hi; q++) s += w->kern[k - q + J] * ((double)w->xint[q] - 1.0);
            w->conv[k] = s;
        }
    } else {
        for (k = 0; k < nb; k++) w->conv[k] = (double)w->xint[k] - 1.0;
    }
    for (k = 0; k <= nb; k++) w->edges_in[k] = -vmax + k * h + rv;
    for (k = 0; k <= np; k++) w->edges_out[k] = om->v_lo + k * om->dv;
    {   /* the line is 0 outside the model grid: pad the output range */
        ppd_status st = ppd_obs_rebin(w->edges_in, w->conv, NULL, NULL, nb, w->edges_out, np, w->val, NULL, NULL, err);
        if (st != PPD_OK) return st;
    }
    if (d->snr_hi != 0 && !d->sigma_pix && rng) {
        double l0 = log(d->snr_lo), l1 = log(d->snr_hi);
        snr = exp(l0 + (l1 - l0) * ppd_rng_uniform(rng));
    }
    for (k = 0; k < np; k++) {
        double v = ppd_obs_vpix(om, k), c = cont * (1.0 + slope * v / 100.0);
        double yc = c * (1.0 + w->val[k] / (1.0 + veil)), s = 0.0, yy;
        if (rng) s = d->sigma_pix ? (double)d->sigma_pix[k] : (snr > 0 ? 1.0 / snr : 0.0);
        yy = yc + (s > 0 ? s * ppd_rng_normal(rng) : 0.0);
        if (!isfinite(yy)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "obs_simulate: pixel %d = %g", k, yy);
        y[k] = (float)yy;
        if (clean) clean[k] = (float)yc;
        F += (yy - 1.0) * om->dv; Fc += (yc - 1.0) * om->dv; sF += s * s;
    }
    if (d->cont_fit) {   /* observe's continuum fit: the windows' pixels packed into the free work arrays */
        double *vv = w->conv, *yv = w->edges_in, *sv = w->edges_out, a, b, ac, bc, rr;
        int nw = 0;
        for (k = 0; k < np; k++) {
            double v = ppd_obs_vpix(om, k);
            if (fabs(v) < d->cont_fit_v) continue;
            vv[nw] = v; yv[nw] = y[k]; sv[nw] = d->sigma_pix ? (double)d->sigma_pix[k] : 1.0; nw++;
        }
        if (ppd__obs_contfit(vv, yv, d->sigma_pix ? sv : NULL, NULL, nw, &a, &b, &rr) < 0 || !(a > 0))
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "obs_simulate: cont_fit: no positive continuum in the %d window pixels", nw);
        ac = a; bc = b;
        if (clean) {
            for (k = 0, nw = 0; k < np; k++) if (fabs(ppd_obs_vpix(om, k)) >= d->cont_fit_v) yv[nw++] = clean[k];
            if (ppd__obs_contfit(vv, yv, d->sigma_pix ? sv : NULL, NULL, nw, &ac, &bc, &rr) < 0 || !(ac > 0)) { ac = a; bc = b; }
        }
        for (k = 0; k < np; k++) {
            double v = ppd_obs_vpix(om, k), c = a + b * v, cc = ac + bc * v;
            if (!(c > 0) || !(cc > 0)) return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "obs_simulate: cont_fit: continuum %g at pixel %d", c, k);
            y[k] = (float)((double)y[k] / c);
            if (clean) clean[k] = (float)((double)clean[k] / cc);
        }
    }
    if (d->shape) {
        sF = sqrt(sF) * om->dv;
        if (!(F > 3.0 * sF) || !(Fc > 0))
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "obs_simulate: shape mode: line flux %g km/s below 3 sigma (%g)", F, sF);
        for (k = 0; k < np; k++) {
            y[k] = (float)(((double)y[k] - 1.0) / F);
            if (clean) clean[k] = (float)(((double)clean[k] - 1.0) / Fc);
        }
    }
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng, ppd_err *err) {
    ppd_obs_work *w = (ppd_obs_work *)user;
    if (!w || !w->om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulator: work not bound");
    if (d != w->om->d_theta || l != w->om->n_pix)
        return ppd_err_set(err, PPD_ERR_SHAPE, "obs_simulator: d = %d, l = %d, model wants %d, %d", d, l, w->om->d_theta, w->om->n_pix);
    return ppd_obs_simulate(w->om, theta, x, NULL, rng, w, NULL, err);
}

static ppd_status ppd__obs_ws_make(void *ws, const void *om, ppd_err *err) {
    return ppd_obs_work_create((ppd_obs_work *)ws, (const ppd_obs_model *)om, err);
}
static void ppd__obs_ws_drop(void *ws) { ppd_obs_work_destroy((ppd_obs_work *)ws); }

PPD_API ppd_status ppd_obs_simulate_dataset(const ppd_obs_model *om, uint64_t seed, long i0, long i1, int n_threads,
                                            float *theta_out, float *x_out, ppd_batch_info *info,
                                            const ppd_logger *logger, ppd_err *err) {
    ppd_batch_desc bd;
    if (!om) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_simulate_dataset: model is NULL");
    ppd__batch_rows(&bd, ppd_obs_simulator, om->d_theta, om->n_pix, seed, i0, i1);
    bd.prior = ppd_obs_prior_fn;
    memcpy(&bd.prior_user, &om, sizeof om);   /* const-correct: the prior only reads it */
    return ppd__simulate_per_thread(&bd, n_threads, sizeof(ppd_obs_work), ppd__obs_ws_make, ppd__obs_ws_drop, om,
                                    theta_out, x_out, info, logger, "obs_simulate_dataset", err);
}

/* ---- meta.json ---- */
/* Replace the value of "key" (a number, string or [array]) in src by repl;
   writes into dst (cap). Returns 0 when the key is missing. */
static int ppd__obs_jreplace(const char *src, const char *key, const char *repl, int append, char *dst, size_t cap) {
    char pat[64];
    const char *p, *v, *e;
    size_t n1, n2, nr;
    snprintf(pat, sizeof pat, "\"%s\": ", key);
    p = strstr(src, pat);
    if (!p) return 0;
    v = p + strlen(pat);
    if (*v == '[') { e = strchr(v, ']'); if (!e) return 0; e++; }
    else { e = v; while (*e && *e != ',' && *e != '\n' && *e != '}') e++; }
    n1 = (size_t)(v - src);
    nr = strlen(repl);
    if (append) {   /* insert repl before the closing ']' */
        n2 = (size_t)(e - 1 - src);
        if (n2 + nr + strlen(e - 1) + 1 > cap) return 0;
        memcpy(dst, src, n2); memcpy(dst + n2, repl, nr); strcpy(dst + n2 + nr, e - 1);
        return 1;
    }
    n2 = strlen(e);
    if (n1 + nr + n2 + 1 > cap) return 0;
    memcpy(dst, src, n1); memcpy(dst + n1, repl, nr); memcpy(dst + n1 + nr, e, n2 + 1);
    return 1;
}

PPD_API ppd_status ppd_obs_meta_json(const ppd_obs_model *om, uint64_t seed, long n_rows, long n_redraws,
                                     const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                     ppd_err *err) {
    char *blk, *tmp, small[64];
    size_t blkcap, len = 0;
    int j, k, ok = 1;
    const ppd_obs_desc *d;
    if (!om || !buf) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_meta_json: NULL argument");
    if (!om->active) return ppd_model_meta_json(&om->model, seed, n_rows, n_redraws, info, extra, buf, cap, err);
    d = &om->d;
    blkcap = 4096 + (extra ? strlen(extra) : 0) + (size_t)om->n_pix * 40;
    blk = (char *)ppd_malloc(NULL, blkcap);
    tmp = (char *)ppd_malloc(NULL, cap);
    if (!blk || !tmp) { ppd_free(NULL, blk); ppd_free(NULL, tmp); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_meta_json"); }
#define PPD__B(...) ppd__jput(blk, blkcap, &len, __VA_ARGS__)
    if (extra && *extra) PPD__B("%s,\n", extra);
    PPD__B("  \"observation\": {\"lsf\": \"%s\", \"lsf_sigma_kms\": [%.17g, %.17g], \"lsf_R\": [%.17g, %.17g],\n",
           d->lsf_R_lo != 0 ? "gaussian R" : (d->lsf_sigma_lo != 0 ? "gaussian sigma" : "model sigma_inst"),
           d->lsf_sigma_lo != 0 ? d->lsf_sigma_lo : (d->lsf_R_lo != 0 ? 0.0 : om->model.d.line.sigma_inst),
           d->lsf_sigma_lo != 0 ? d->lsf_sigma_hi : (d->lsf_R_lo != 0 ? 0.0 : om->model.d.line.sigma_inst),
           d->lsf_R_lo, d->lsf_R_hi);
    PPD__B("    \"grid_v_lo_kms\": %.17g, \"grid_dv_kms\": %.17g, \"n_pix\": %d, \"model_n_bins\": %d, \"model_v_max_kms\": %.17g,\n",
           om->v_lo, om->dv, om->n_pix, om->model.d.line.n_bins, om->model.d.line.v_max);
    PPD__B("    \"snr\": [%.17g, %.17g], \"snr_prior\": \"log-uniform, per pixel, continuum units\",\n", d->snr_lo, d->snr_hi);
    PPD__B("    \"rv_kms\": [%.17g, %.17g], \"cont\": [%.17g, %.17g], \"slope_per_100kms\": [%.17g, %.17g], \"veil\": [%.17g, %.17g],\n",
           d->rv_lo, d->rv_hi, d->cont_lo, d->cont_hi, d->slope_lo, d->slope_hi, d->veil_lo, d->veil_hi);
    PPD__B("    \"shape\": %d, \"cont_fit_kms\": %.17g, \"forward\": \"%s\",\n", d->shape, d->cont_fit ? d->cont_fit_v : 0.0,
           d->cont_fit ? "y = [1 + (LSF*x - 1)(v - dv_sys)/(1 + veil) + noise] / (a + b v), a + b v fitted where |v| >= cont_fit_kms "
                         "as ppdsbi observe fits the data (continuum level and slope divided out, not parameters)"
                       : "y = cont (1 + slope v/100) (1 + (LSF*x - 1)(v - dv_sys)/(1 + veil)) + noise");
    PPD__B("    \"nuisances\": [");
    for (j = 0; j < om->n_nuis; j++) PPD__B("%s\"%s\"", j ? ", " : "", om->nuis_info[j].name);
    PPD__B("],\n    \"sigma_pix\": ");
    if (d->sigma_pix) {
        PPD__B("[");
        for (k = 0; k < om->n_pix; k++) PPD__B("%s%.7g", k ? ", " : "", (double)d->sigma_pix[k]);
        PPD__B("]}");
    } else PPD__B("null}");
#undef PPD__B
    if (len >= blkcap) ok = 0;
    if (ok && ppd_model_meta_json(&om->model, seed, n_rows, n_redraws, info, blk, buf, cap, err) != PPD_OK) {
        ppd_free(NULL, blk); ppd_free(NULL, tmp); return err ? err->status : PPD_ERR_INVALID_ARG;
    }
    /* d, l, names/units/scales/lo/hi (+ nuisances), the grid */
#define PPD__R(key, repl, app) do { if (ok) { ok = ppd__obs_jreplace(buf, key, repl, app, tmp, cap); if (ok) strcpy(buf, tmp); } } while (0)
    snprintf(small, sizeof small, "%d", om->d_theta); PPD__R("d", small, 0);
    snprintf(small, sizeof small, "%d", om->n_pix); PPD__R("l", small, 0);
    {
        const char *keys[5] = { "names", "units", "scales", "lo", "hi" };
        int q;
        for (q = 0; q < 5 && ok && om->n_nuis > 0; q++) {
            len = 0;
            for (j = 0; j < om->n_nuis; j++) {
                const ppd_param_info *pi = &om->nuis_info[j];
                if (q == 0) ppd__jput(blk, blkcap, &len, ", \"%s\"", pi->name);
                else if (q == 1) ppd__jput(blk, blkcap, &len, ", \"%s\"", pi->unit);
                else if (q == 2) ppd__jput(blk, blkcap, &len, ", \"linear\"");
                else ppd__jput(blk, blkcap, &len, ", %.17g", q == 3 ? pi->lo : pi->hi);
            }
            PPD__R(keys[q], blk, 1);
        }
    }
    snprintf(small, sizeof small, "%.17g", om->v_lo); PPD__R("v_min_kms", small, 0);
    snprintf(small, sizeof small, "%.17g", om->v_lo + om->n_pix * om->dv); PPD__R("v_max_kms", small, 0);
    snprintf(small, sizeof small, "%.17g", om->dv); PPD__R("dv_kms", small, 0);
    len = 0;
    ppd__jput(blk, blkcap, &len, "[");
    for (k = 0; k < om->n_pix; k++) ppd__jput(blk, blkcap, &len, "%s%.6f", k ? (k % 10 ? ", " : ",\n    ") : "", ppd_obs_vpix(om, k));
    ppd__jput(blk, blkcap, &len, "]");
    PPD__R("velocity_kms", blk, 0);
#undef PPD__R
    ppd_free(NULL, blk); ppd_free(NULL, tmp);
    if (!ok) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_meta_json: buffer of %zu bytes too small", cap);
    return PPD_OK;
}

static int ppd__obs_jnum(const char *js, const char *key, double *v) {
    const char *p = ppd_io_json_find(js, key);
    char *e;
    double x;
    if (!p) return 0;
    x = strtod(p, &e);
    if (e == p || !isfinite(x)) return -1;
    *v = x;
    return 1;
}
static int ppd__obs_jpair(const char *js, const char *key, double *a, double *b) {
    const char *p = ppd_io_json_find(js, key);
    char *e;
    if (!p) return 0;
    if (*p != '[') return -1;
    *a = strtod(p + 1, &e);
    if (e == p + 1) return -1;
    while (*e == ' ') e++;
    if (*e != ',') return -1;
    p = e + 1;
    *b = strtod(p, &e);
    if (e == p || !isfinite(*a) || !isfinite(*b)) return -1;
    return 1;
}

PPD_API ppd_status ppd_obs_desc_from_meta(const char *json, ppd_model_desc *md, ppd_obs_desc *od,
                                          float **sigma_pix_out, ppd_err *err) {
    const char *ob, *p;
    double v, a, b;
    char *blk = NULL;
    size_t bl;
    int depth;
    if (!json || !md || !od) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_desc_from_meta: NULL argument");
    memset(md, 0, sizeof *md); memset(od, 0, sizeof *od);
    if (sigma_pix_out) *sigma_pix_out = NULL;
    /* The physical model: every constant from the "physics" object (refusing
       other physics); the observation block below adds the instrument. */
    if (strstr(json, "\"physics\"")) {
        ppd_status st = ppd_model_desc_from_meta_json(json, md, err);
        if (st != PPD_OK) return st;
    }
    /* the top-level keys come before the observation block in our writer */
    if (ppd__obs_jnum(json, "l", &v) == 1) md->line.n_bins = (int)v;
    if (ppd__obs_jnum(json, "v_max_kms", &v) == 1) md->line.v_max = v;
    if (ppd__obs_jnum(json, "sigma_inst_kms", &v) == 1 && v > 0) md->line.sigma_inst = v;
    if (ppd__obs_jnum(json, "n_rays", &v) == 1) md->line.n_rays = (int)v;
    if (ppd__obs_jnum(json, "n_r", &v) == 1) md->line.n_r = (int)v;
    p = ppd_io_json_find(json, "norm");
    if (p && !strncmp(p, "\"luminosity\"", 12)) md->norm = PPD_NORM_LUMINOSITY;
    else if (p && !strncmp(p, "\"area\"", 6)) md->norm = PPD_NORM_AREA;
    ob = ppd_io_json_find(json, "observation");
    if (!ob || *ob != '{') return PPD_OK;
    for (p = ob, depth = 0; *p; p++) {
        if (*p == '{') depth++;
        else if (*p == '}' && --depth == 0) break;
    }
    if (!*p) return ppd_err_set(err, PPD_ERR_FORMAT, "meta: observation block is not closed");
    bl = (size_t)(p - ob) + 1;
    blk = (char *)ppd_malloc(NULL, bl + 1);
    if (!blk) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "meta: observation block");
    memcpy(blk, ob, bl); blk[bl] = 0;
#define PPD__NEED(call, what) do { if ((call) != 1) { ppd_free(NULL, blk); \
        return ppd_err_set(err, PPD_ERR_FORMAT, "meta: observation block: '%s' missing or malformed", what); } } while (0)
    PPD__NEED(ppd__obs_jnum(blk, "model_n_bins", &v), "model_n_bins"); md->line.n_bins = (int)v;
    PPD__NEED(ppd__obs_jnum(blk, "model_v_max_kms", &v), "model_v_max_kms"); md->line.v_max = v;
    p = ppd_io_json_find(blk, "lsf");
    PPD__NEED(ppd__obs_jpair(blk, "lsf_sigma_kms", &a, &b), "lsf_sigma_kms");
    if (p && !strncmp(p, "\"gaussian sigma\"", 16)) { od->lsf_sigma_lo = a; od->lsf_sigma_hi = b; }
    else if (p && !strncmp(p, "\"model sigma_inst\"", 18)) md->line.sigma_inst = a;
    PPD__NEED(ppd__obs_jpair(blk, "lsf_R", &a, &b), "lsf_R"); od->lsf_R_lo = a; od->lsf_R_hi = b;
    PPD__NEED(ppd__obs_jnum(blk, "grid_v_lo_kms", &a), "grid_v_lo_kms");
    PPD__NEED(ppd__obs_jnum(blk, "grid_dv_kms", &b), "grid_dv_kms");
    PPD__NEED(ppd__obs_jnum(blk, "n_pix", &v), "n_pix");
    od->v_lo = a; od->dv = b; od->v_hi = a + v * b;
    if (fabs(od->dv - 2.0 * md->line.v_max / md->line.n_bins) < 1e-12 * od->dv && fabs(od->v_lo + md->line.v_max) < 1e-9)
        od->v_lo = od->v_hi = od->dv = 0.0;   /* the model's own grid */
    PPD__NEED(ppd__obs_jpair(blk, "snr", &a, &b), "snr"); od->snr_lo = a; od->snr_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "rv_kms", &a, &b), "rv_kms"); od->rv_lo = a; od->rv_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "cont", &a, &b), "cont"); od->cont_lo = a; od->cont_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "slope_per_100kms", &a, &b), "slope_per_100kms"); od->slope_lo = a; od->slope_hi = b;
    PPD__NEED(ppd__obs_jpair(blk, "veil", &a, &b), "veil"); od->veil_lo = a; od->veil_hi = b;
    PPD__NEED(ppd__obs_jnum(blk, "shape", &v), "shape"); od->shape = (int)v;
    {   /* optional: older files have no cont_fit_kms (= 0, no fit) */
        int q = ppd__obs_jnum(blk, "cont_fit_kms", &v);
        PPD__NEED(q >= 0 ? 1 : 0, "cont_fit_kms");
        if (q == 1 && v != 0) { od->cont_fit = 1; od->cont_fit_v = v; }
    }
#undef PPD__NEED
    p = ppd_io_json_find(blk, "sigma_pix");
    if (p && *p == '[') {
        int n = (int)(od->v_hi > od->v_lo ? floor((od->v_hi - od->v_lo) / od->dv + 0.5) : md->line.n_bins), k;
        float *s = (float *)ppd_malloc(NULL, sizeof(float) * (size_t)(n > 0 ? n : 1));
        const char *q = p + 1;
        if (!s) { ppd_free(NULL, blk); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "meta: sigma_pix"); }
        for (k = 0; k < n; k++) {
            char *e;
            s[k] = (float)strtod(q, &e);
            if (e == q) { ppd_free(NULL, s); ppd_free(NULL, blk); return ppd_err_set(err, PPD_ERR_FORMAT, "meta: sigma_pix entry %d", k); }
            q = e; while (*q == ',' || *q == ' ' || *q == '\n') q++;
        }
        od->sigma_pix = s; od->n_sigma_pix = n;
        if (sigma_pix_out) *sigma_pix_out = s; else { ppd_free(NULL, s); od->sigma_pix = NULL; od->n_sigma_pix = 0; }
    }
    ppd_free(NULL, blk);
    return PPD_OK;
}

/* ---- wavelengths ---- */
PPD_API double ppd_obs_vac_to_air(double lam_vac) {
    double s2 = 1e4 / lam_vac, n;
    s2 *= s2;
    n = 1.0 + 8.34254e-5 + 2.406147e-2 / (130.0 - s2) + 1.5998e-4 / (38.9 - s2);
    return lam_vac / n;
}
PPD_API double ppd_obs_air_to_vac(double lam_air) {
    double lv = lam_air;
    int it;
    for (it = 0; it < 8; it++) lv = lam_air * lv / ppd_obs_vac_to_air(lv);   /* lv = lam_air n(lv) */
    return lv;
}
PPD_API double ppd_obs_doppler(double lam_vac, double lam0_vac) {
    double s = lam_vac / lam0_vac;
    s *= s;
    return PPD_LINE_CLIGHT_KMS * (s - 1.0) / (s + 1.0);
}

/* ---- readers ---- */
PPD_API void ppd_obs_spectrum_free(ppd_obs_spectrum *sp) {
    if (!sp) return;
    ppd_free(NULL, sp->wave); ppd_free(NULL, sp->flux); ppd_free(NULL, sp->err);
    memset(sp, 0, sizeof *sp);
}

static ppd_status ppd__obs_push(ppd_obs_spectrum *sp, int *cap, double w, double f, double e, ppd_err *err) {
    if (sp->n == *cap) {
        int nc = *cap ? 2 * *cap : 1024;
        double *a = (double *)ppd_realloc(NULL, sp->wave, sizeof(double) * (size_t)nc);
        if (a) sp->wave = a;
        a = a ? (double *)ppd_realloc(NULL, sp->flux, sizeof(double) * (size_t)nc) : NULL;
        if (a) sp->flux = a;
        a = a ? (double *)ppd_realloc(NULL, sp->err, sizeof(double) * (size_t)nc) : NULL;
        if (a) sp->err = a;
        if (!a) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_read: %d rows", nc);
        *cap = nc;
    }
    sp->wave[sp->n] = w; sp->flux[sp->n] = f; sp->err[sp->n] = e;
    sp->n++;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_read_text(const char *buf, size_t len, int err_col, ppd_obs_spectrum *sp, ppd_err *err) {
    size_t i = 0;
    long line = 0;
    int cap = 0, ncol = -1;
    ppd_status st;
    if (!sp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: NULL spectrum");
    memset(sp, 0, sizeof *sp);
    if (!buf && len) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: NULL buffer");
    if (err_col < 0 || err_col == 1 || err_col == 2 || err_col > 64)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_text: error column %d, want 0 (none) or 3..64", err_col);
    while (i < len) {
        double vals[64];
        int nv = 0;
        line++;
        while (i < len && buf[i] != '\n') {
            char tok[80];
            size_t tl = 0;
            char c = buf[i];
            if (c == '#') { while (i < len && buf[i] != '\n') i++; break; }
            if (c == ' ' || c == '\t' || c == ',' || c == '\r' || c == ';') { i++; continue; }
            while (i < len && buf[i] != '\n' && buf[i] != ' ' && buf[i] != '\t' && buf[i] != ',' && buf[i] != '\r' &&
                   buf[i] != ';' && buf[i] != '#') {
                if (tl + 1 >= sizeof tok) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: field longer than %d characters", line, (int)sizeof tok - 2); }
                tok[tl++] = buf[i++];
            }
            tok[tl] = 0;
            {
                char *e;
                double x = strtod(tok, &e);
                if (e == tok || *e) {
                    char shown[24];
                    size_t q;
                    for (q = 0; q < 20 && tok[q]; q++) shown[q] = (tok[q] >= 32 && tok[q] < 127) ? tok[q] : '?';
                    shown[q] = 0;
                    ppd_obs_spectrum_free(sp);
                    return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: field %d '%s' is not a number", line, nv + 1, shown);
                }
                if (nv >= 64) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: more than 64 columns", line); }
                vals[nv++] = x;
            }
        }
        if (i < len) i++;   /* the newline */
        if (nv == 0) continue;
        if (ncol < 0) {
            ncol = nv;
            if (ncol < 2) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: %d column; want wavelength, flux[, error]", line, nv); }
            if (err_col > ncol) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "error column %d but the file has %d columns (line %ld)", err_col, ncol, line); }
        } else if (nv != ncol) {
            ppd_obs_spectrum_free(sp);
            return ppd_err_set(err, PPD_ERR_FORMAT, "line %ld: %d columns, the first data row had %d", line, nv, ncol);
        }
        if (sp->n >= 10000000) { ppd_obs_spectrum_free(sp); return ppd_err_set(err, PPD_ERR_FORMAT, "more than 1e7 rows"); }
        st = ppd__obs_push(sp, &cap, vals[0], vals[1], err_col ? vals[err_col - 1] : 0.0, err);
        if (st != PPD_OK) { ppd_obs_spectrum_free(sp); return st; }
    }
    if (sp->n < 8) {
        int n = sp->n;
        ppd_obs_spectrum_free(sp);
        return ppd_err_set(err, PPD_ERR_FORMAT, "%d data rows; want at least 8 (wavelength, flux[, error])", n);
    }
    sp->n_cols = ncol;
    sp->has_err = err_col > 0;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_read_file(const char *path, int err_col, ppd_obs_spectrum *sp, ppd_err *err) {
    void *data = NULL;
    size_t n = 0;
    ppd_status st;
    if (!path || !sp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_read_file: NULL argument");
    memset(sp, 0, sizeof *sp);
    PPD__TRY(ppd_io_read_file(path, &data, &n, NULL, err));
    if (n >= 6 && !memcmp(data, "\x93NUMPY", 6)) {
        ppd_array a;
        int cap = 0;
        size_t i, K;
        st = ppd_npy_parse(data, n, &a, NULL, err);
        ppd_free(NULL, data);
        if (st != PPD_OK) return st;
        if (a.ndim != 2 || a.shape[1] < 2 || a.shape[0] < 8 || a.shape[0] > 10000000) {
            ppd_array_free(&a, NULL);
            return ppd_err_set(err, PPD_ERR_FORMAT, "%s: .npy spectrum must be (N >= 8, K >= 2): wavelength, flux[, error]", path);
        }
        K = a.shape[1];
        if (err_col > (int)K) { ppd_array_free(&a, NULL); return ppd_err_set(err, PPD_ERR_FORMAT, "%s: error column %d but %d columns", path, err_col, (int)K); }
        for (i = 0; i < a.shape[0]; i++) {
            st = ppd__obs_push(sp, &cap, a.data[i * K], a.data[i * K + 1], err_col ? (double)a.data[i * K + (size_t)err_col - 1] : 0.0, err);
            if (st != PPD_OK) { ppd_array_free(&a, NULL); ppd_obs_spectrum_free(sp); return st; }
        }
        sp->n_cols = (int)K; sp->has_err = err_col > 0;
        ppd_array_free(&a, NULL);
        return PPD_OK;
    }
    st = ppd_obs_read_text((const char *)data, n, err_col, sp, err);
    ppd_free(NULL, data);
    if (st != PPD_OK && err) {
        char tmp[sizeof err->msg];
        snprintf(tmp, sizeof tmp, "%s", err->msg);
        ppd_err_set(err, st, "%s: %s", path, tmp);
    }
    return st;
}

static int ppd__obs_cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}
static double ppd__obs_median(double *v, int n) {
    qsort(v, (size_t)n, sizeof *v, ppd__obs_cmpd);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* Long because: the reduction is one sequence over a dozen per-row arrays
   allocated together (velocities of centres and edges, values, variances,
   bad flags, the window mask, the rebinned output): checks, star-frame
   velocities, the 3-pass continuum fit, the noise estimate, rebinning onto
   the model grid and in-painting each read what the step before wrote,
   and each step's error names the rows it saw. */
PPD_API ppd_status ppd_obs_reduce(const ppd_obs_spectrum *sp, const ppd_obs_reduce_desc *rdesc, int n_pix, double v_lo,
                                  double dv, float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                  ppd_err *err) {
    ppd_obs_reduce_desc rd;
    ppd_obs_reduce_info inf;
    int n, i, k, rev, ng = 0, nc;
    double lam0 = ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR), lo_line, hi_line, maxup, v_hi = v_lo + n_pix * dv;
    double *lv = NULL, *vc = NULL, *ve = NULL, *val = NULL, *var = NULL, *ov = NULL, *ovar = NULL, *tmp = NULL;
    unsigned char *bad = NULL, *obad = NULL, *inw = NULL;
    double a, b, rms = 0.0, med_sig, sdiff;
    ppd_status st = PPD_OK;
    ppd_rng rng;
    if (!sp || !x || !sigma || !mask) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: NULL argument");
    if (n_pix < 2 || !(dv > 0) || !isfinite(v_lo) || !isfinite(dv))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: grid of %d pixels from %g step %g", n_pix, v_lo, dv);
    if (rdesc) rd = *rdesc; else memset(&rd, 0, sizeof rd);
    memset(&inf, 0, sizeof inf);
    n = sp->n;
    if (n < 8 || !sp->wave || !sp->flux) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d rows, want >= 8", n);
    if (!isfinite(rd.rv) || fabs(rd.rv) > 1e4) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: rv = %g km/s", rd.rv);
    if (rd.n_mask < 0 || rd.n_mask > PPD_OBS_MAX_MASK || rd.n_cont < 0 || rd.n_cont > PPD_OBS_MAX_MASK)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d masks / %d continuum windows (max %d)", rd.n_mask, rd.n_cont, PPD_OBS_MAX_MASK);
    if (rd.n_cont == 0) { rd.n_cont = 2; rd.cont_lo[0] = -400; rd.cont_hi[0] = -150; rd.cont_lo[1] = 150; rd.cont_hi[1] = 400; }
    for (i = 0; i < rd.n_mask; i++)
        if (!(rd.mask_hi[i] > rd.mask_lo[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: mask %d [%g, %g] is empty", i, rd.mask_lo[i], rd.mask_hi[i]);
    for (i = 0; i < rd.n_cont; i++)
        if (!(rd.cont_hi[i] > rd.cont_lo[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: continuum window %d [%g, %g] is empty", i, rd.cont_lo[i], rd.cont_hi[i]);
    lo_line = rd.line_lo; hi_line = rd.line_hi;
    if (lo_line == 0 && hi_line == 0) { lo_line = -100; hi_line = 100; }
    if (!(hi_line > lo_line)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: line window [%g, %g]", lo_line, hi_line);
    lo_line = PPD__MAX(lo_line, v_lo); hi_line = PPD__MIN(hi_line, v_hi);
    maxup = rd.max_upsample > 0 ? rd.max_upsample : 1.1;
    /* monotonic wavelengths */
    for (i = 0; i < n; i++)
        if (!isfinite(sp->wave[i]) || !(sp->wave[i] > 2000.0) || sp->wave[i] > 1e6)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: row %d: wavelength %g is not a wavelength in Angstrom (2000..1e6)", i + 1, sp->wave[i]);
    rev = sp->wave[1] < sp->wave[0];
    for (i = 1; i < n; i++) {
        double d0 = sp->wave[i] - sp->wave[i - 1];
        if (d0 == 0) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: rows %d and %d have the same wavelength %.6f", i, i + 1, sp->wave[i]);
        if ((d0 < 0) != rev)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: wavelengths not monotonic at row %d (%.6f after %.6f)", i + 1, sp->wave[i], sp->wave[i - 1]);
    }
    lv = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n + 1));
    vc = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    ve = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n + 1));
    val = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    var = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n);
    tmp = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n > n_pix ? n : n_pix));
    bad = (unsigned char *)ppd_calloc(NULL, (size_t)n, 1);
    inw = (unsigned char *)ppd_calloc(NULL, (size_t)n, 1);
    ov = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)(n_pix + 1));
    ovar = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)n_pix);
    obad = (unsigned char *)ppd_calloc(NULL, (size_t)n_pix, 1);
    if (!lv || !vc || !ve || !val || !var || !tmp || !bad || !inw || !ov || !ovar || !obad) { st = ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_reduce: %d rows", n); goto done; }
    /* velocities (star frame) of centres and edges, increasing */
    for (i = 0; i < n; i++) {
        int r = rev ? n - 1 - i : i;
        double l = sp->wave[r];
        lv[i] = rd.vacuum ? l : ppd_obs_air_to_vac(l);
        val[i] = sp->flux[r];
        var[i] = sp->has_err ? sp->err[r] : 0.0;
        if (!isfinite(val[i]) || (sp->has_err && (!isfinite(var[i]) || !(var[i] > 0)))) { bad[i] = 1; inf.n_nan++; }
    }
    for (i = 0; i < n; i++) vc[i] = ppd_obs_doppler(lv[i], lam0) - rd.rv;
    ve[0] = ppd_obs_doppler(lv[0] - 0.5 * (lv[1] - lv[0]), lam0) - rd.rv;
    ve[n] = ppd_obs_doppler(lv[n - 1] + 0.5 * (lv[n - 1] - lv[n - 2]), lam0) - rd.rv;
    for (i = 1; i < n; i++) ve[i] = ppd_obs_doppler(0.5 * (lv[i - 1] + lv[i]), lam0) - rd.rv;
    for (i = 0; i < n; i++) {
        int q;
        for (q = 0; q < rd.n_mask; q++)
            if (ve[i + 1] > rd.mask_lo[q] && ve[i] < rd.mask_hi[q]) { if (!bad[i]) inf.n_user_masked++; bad[i] = 1; break; }
    }
    inf.n_in = n;
    inf.file_v_lo = ve[0]; inf.file_v_hi = ve[n];
    if (!(ve[0] <= lo_line && ve[n] >= hi_line)) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG,
                         "obs_reduce: the line window [%g, %g] km/s is not inside the file's range [%.1f, %.1f] km/s "
                         "(star frame, rv %g, %s wavelengths about %.3f A air)", lo_line, hi_line, ve[0], ve[n], rd.rv,
                         rd.vacuum ? "vacuum" : "air", PPD_OBS_LAMBDA0_AIR);
        goto done;
    }
    for (i = 0, k = 0; i < n; i++) if (vc[i] >= lo_line && vc[i] <= hi_line) tmp[k++] = ve[i + 1] - ve[i];
    if (k == 0) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: no file pixel in the line window [%g, %g] km/s", lo_line, hi_line); goto done; }
    inf.file_dv_line = ppd__obs_median(tmp, k);
    if (inf.file_dv_line > maxup * dv) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG,
                         "obs_reduce: the file's pixels (%.3g km/s in the line window) are coarser than the model grid's "
                         "(%.3g km/s): resampling would invent structure; use a model with pixels >= %.3g km/s",
                         inf.file_dv_line, dv, inf.file_dv_line);
        goto done;
    }
    /* continuum: least squares a + b v over good pixels in the windows, 3 passes
       rejecting pixels > 3 rms from the fit (photospheric / telluric lines) */
    for (i = 0; i < n; i++) {
        int q, in = 0;
        for (q = 0; q < rd.n_cont; q++) if (vc[i] >= rd.cont_lo[q] && vc[i] <= rd.cont_hi[q]) in = 1;
        inw[i] = (unsigned char)(in && !bad[i]);
    }
    for (i = 0; i < n; i++) tmp[i] = var[i];   /* the errors, as weights */
    ng = ppd__obs_contfit(vc, val, sp->has_err ? tmp : NULL, inw, n, &a, &b, &rms);
    if (ng < 0) {
        for (i = 0, ng = 0; i < n; i++) ng += inw[i];
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d good pixels in the continuum windows (want >= 8 spread in velocity)", ng);
        goto done;
    }
    inf.n_cont_pix = ng;
    /* noise from first differences of neighbouring window pixels (robust MAD):
       insensitive to absorption lines resolved over several pixels */
    for (i = 1, nc = 0; i < n; i++)
        if (inw[i] && inw[i - 1]) tmp[nc++] = (val[i] - (a + b * vc[i])) - (val[i - 1] - (a + b * vc[i - 1]));
    if (nc >= 8) {
        for (i = 0; i < nc; i++) tmp[i] = fabs(tmp[i]);
        sdiff = 1.482602218505602 * ppd__obs_median(tmp, nc) / sqrt(2.0);
    } else sdiff = rms;
    inf.cont_level = a; inf.cont_slope = b * 100.0 / (a != 0 ? a : 1.0); inf.cont_rms = rms;
    inf.cont_noise = sdiff;
    inf.snr_file = sdiff > 0 ? a / sdiff : 0.0;
    inf.used_errors = sp->has_err;
    if (!(a > 0) || !(sdiff > 0 || sp->has_err)) {
        st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: continuum level %g (rms %g) in the windows: want > 0", a, rms);
        goto done;
    }
    for (i = 0; i < n; i++) {
        double c = a + b * vc[i];
        if (bad[i]) { val[i] = 0; var[i] = 0; continue; }
        if (!(c > 0)) { bad[i] = 1; val[i] = 0; var[i] = 0; continue; }
        {
            double s = sp->has_err ? var[i] : sdiff;
            val[i] /= c; var[i] = (s / c) * (s / c);
        }
    }
    for (k = 0; k <= n_pix; k++) ov[k] = v_lo + k * dv;
    st = ppd_obs_rebin(ve, val, var, bad, n, ov, n_pix, tmp, ovar, obad, err);
    if (st != PPD_OK) goto done;
    for (k = 0; k < n_pix; k++) {
        x[k] = (float)tmp[k];
        sigma[k] = (float)sqrt(ovar[k]);
        mask[k] = obad[k];
        if (obad[k]) { inf.n_out_masked++; if (v_lo + (k + 1) * dv <= ve[0] || v_lo + k * dv >= ve[n]) inf.n_out_uncovered++; }
    }
    for (k = 0, ng = 0; k < n_pix; k++) if (!mask[k]) tmp[ng++] = sigma[k];
    if (ng < 2) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: %d of %d model pixels have data", ng, n_pix); goto done; }
    med_sig = ppd__obs_median(tmp, ng);
    inf.snr_pix = med_sig > 0 ? 1.0 / med_sig : 0.0;
    /* in-paint masked runs: linear between the good neighbours (1 beyond the file) + noise */
    ppd_rng_seed(&rng, rd.seed, 0x0b5e);
    for (k = 0; k < n_pix;) {
        int e, q;
        double yl, yr;
        if (!mask[k]) { k++; continue; }
        for (e = k; e < n_pix && mask[e]; e++) {}
        yl = k > 0 ? (double)x[k - 1] : 1.0;
        yr = e < n_pix ? (double)x[e] : 1.0;
        for (q = k; q < e; q++) {
            double f = (q - k + 1.0) / (e - k + 1.0);
            x[q] = (float)(yl + (yr - yl) * f + med_sig * ppd_rng_normal(&rng));
            sigma[q] = (float)med_sig;
        }
        k = e;
    }
    {
        double F = 0.0, sF = 0.0;
        for (k = 0; k < n_pix; k++) { F += ((double)x[k] - 1.0) * dv; sF += (double)sigma[k] * (double)sigma[k]; }
        sF = sqrt(sF) * dv;
        inf.line_flux = F;
        if (rd.shape) {
            if (!(F > 3.0 * sF)) { st = ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_reduce: shape mode: line flux %g km/s is below 3 sigma (%g)", F, sF); goto done; }
            for (k = 0; k < n_pix; k++) { x[k] = (float)(((double)x[k] - 1.0) / F); sigma[k] = (float)((double)sigma[k] / F); }
        }
    }
    for (k = 0; k < n_pix; k++)
        if (!isfinite(x[k]) || !isfinite(sigma[k])) { st = ppd_err_set(err, PPD_ERR_NOT_FINITE, "obs_reduce: pixel %d = %g", k, (double)x[k]); goto done; }
done:
    if (info) *info = inf;
    ppd_free(NULL, lv); ppd_free(NULL, vc); ppd_free(NULL, ve); ppd_free(NULL, val); ppd_free(NULL, var);
    ppd_free(NULL, tmp); ppd_free(NULL, bad); ppd_free(NULL, inw); ppd_free(NULL, ov); ppd_free(NULL, ovar); ppd_free(NULL, obad);
    return st;
}

PPD_API ppd_status ppd_obs_stats_compute(const float *y, const unsigned char *mask, int n, double v_lo, double dv,
                                         double base, ppd_obs_stats *st, ppd_err *err) {
    int k, kp = -1, kl, kr;
    double peak = 0.0, s = 0.0, vl, vr;
    if (!y || !st || n < 2 || !(dv > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_stats: NULL argument or n = %d", n);
    memset(st, 0, sizeof *st);
    for (k = 0; k < n; k++) {
        double v = (double)y[k] - base;
        s += v;
        if ((!mask || !mask[k]) && (kp < 0 || v > peak)) { peak = v; kp = k; }
    }
    st->ew = s * dv * (base == 1.0 ? PPD_LINE_LAMBDA_6300 / PPD_LINE_CLIGHT_KMS : 1.0);
    if (kp < 0 || !(peak > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_stats: no line above the base %g", base);
    st->peak = peak;
    st->v_peak = v_lo + (kp + 0.5) * dv;
    for (kl = kp; kl > 0 && (double)y[kl - 1] - base >= 0.5 * peak; kl--) {}
    for (kr = kp; kr < n - 1 && (double)y[kr + 1] - base >= 0.5 * peak; kr++) {}
    vl = v_lo + (kl + 0.5) * dv; vr = v_lo + (kr + 0.5) * dv;
    if (kl > 0) { double a0 = (double)y[kl - 1] - base, b0 = (double)y[kl] - base; vl -= dv * (b0 - 0.5 * peak) / (b0 - a0); }
    if (kr < n - 1) { double a0 = (double)y[kr + 1] - base, b0 = (double)y[kr] - base; vr += dv * (b0 - 0.5 * peak) / (b0 - a0); }
    st->fwhm = vr - vl;
    return PPD_OK;
}

/* ---- one call: reduce, check, report ---- */
PPD_API ppd_status ppd_obs_model_lsf(const ppd_obs_model *om, double *sigma_lo, double *sigma_hi, ppd_err *err) {
    const double f = 2.3548200450309493;   /* FWHM / sigma = 2 sqrt(2 ln 2) */
    if (!om || !sigma_lo || !sigma_hi) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_model_lsf: NULL argument");
    if (om->active && om->d.lsf_R_lo != 0) {
        *sigma_lo = PPD_LINE_CLIGHT_KMS / (f * om->d.lsf_R_hi);
        *sigma_hi = PPD_LINE_CLIGHT_KMS / (f * om->d.lsf_R_lo);
    } else if (om->active && om->d.lsf_sigma_lo != 0) {
        *sigma_lo = om->d.lsf_sigma_lo;
        *sigma_hi = om->d.lsf_sigma_hi;
    } else *sigma_lo = *sigma_hi = om->model.d.line.no_instrument ? 0.0 : om->model.d.line.sigma_inst;
    return PPD_OK;
}

/* The report text into buf (cap bytes; buf NULL, cap 0: only measure); returns its length. */
static size_t ppd__obs_report(char *buf, size_t cap, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                              const ppd_obs_reduce_desc *rd, const ppd_obs_reduce_info *inf, const float *sigma,
                              const unsigned char *mask) {
    const double f = 2.3548200450309493;
    const char *in = od->input ? od->input : "", *q;
    double slo = 0.0, shi = 0.0, xs = od->lsf_sigma > 0 ? od->lsf_sigma : (od->R > 0 ? PPD_LINE_CLIGHT_KMS / (f * od->R) : 0.0);
    size_t len = 0;
    int k;
#define PPD__J(...) ppd__jput(buf, cap, &len, __VA_ARGS__)
    (void)ppd_obs_model_lsf(om, &slo, &shi, NULL);
    PPD__J("{\n  \"format\": \"ppdsbi-observed\",\n  \"version\": \"%s\",\n  \"input\": \"", ppd_version_string());
    for (q = in; *q && q - in < 2000; q++) {   /* a JSON string: quotes and backslashes escaped, controls replaced */
        if (*q == '"' || *q == '\\') PPD__J("\\");
        PPD__J("%c", (unsigned char)*q < 32 ? '?' : *q);
    }
    PPD__J("\",\n  \"rows\": %d,\n", inf->n_in);
    PPD__J("  \"wavelengths\": \"%s\",\n  \"lambda0_air_A\": %.3f,\n  \"lambda0_vacuum_A\": %.4f,\n", rd->vacuum ? "vacuum" : "air",
           PPD_OBS_LAMBDA0_AIR, ppd_obs_air_to_vac(PPD_OBS_LAMBDA0_AIR));
    PPD__J("  \"conversion\": \"air -> vacuum by Morton (2000) eq. 8; v = c (s^2-1)/(s^2+1), s = lambda_vac/lambda0_vac; v_star = v - rv\",\n");
    PPD__J("  \"rv_kms\": %.6g,\n  \"file_range_kms\": [%.3f, %.3f],\n  \"file_pixel_kms_in_line\": %.5g,\n", rd->rv, inf->file_v_lo,
           inf->file_v_hi, inf->file_dv_line);
    PPD__J("  \"continuum_windows_kms\": [");
    if (rd->n_cont == 0) PPD__J("[-400, -150], [150, 400]");
    for (k = 0; k < rd->n_cont; k++) PPD__J("%s[%.17g, %.17g]", k ? ", " : "", rd->cont_lo[k], rd->cont_hi[k]);   /* exact: posterior compares them */
    PPD__J("],\n  \"continuum_fit\": {\"level_at_v0\": %.8g, \"slope_per_100kms\": %.6g, \"rms\": %.6g, \"pixels\": %d},\n",
           inf->cont_level, inf->cont_slope, inf->cont_rms, inf->n_cont_pix);
    PPD__J("  \"errors\": \"%s\",\n  \"err_col\": %d,\n  \"snr_file_pixel\": %.5g,\n  \"snr_pix\": %.5g,\n",
           inf->used_errors ? "from the error column" : "from the continuum scatter (constant per file pixel)", od->err_col,
           inf->snr_file, inf->snr_pix);
    PPD__J("  \"nan_pixels_masked\": %d,\n  \"user_masked_pixels\": %d,\n  \"masks_kms\": [", inf->n_nan, inf->n_user_masked);
    for (k = 0; k < rd->n_mask; k++) PPD__J("%s[%g, %g]", k ? ", " : "", rd->mask_lo[k], rd->mask_hi[k]);
    PPD__J("],\n  \"grid_v_lo_kms\": %.17g,\n  \"grid_dv_kms\": %.17g,\n  \"n_pix\": %d,\n", om->v_lo, om->dv, om->n_pix);
    PPD__J("  \"grid_coverage\": {\"inpainted_pixels\": %d, \"outside_file\": %d, \"inpainting\": \"linear between good neighbours "
           "(continuum 1 beyond the file) + Gaussian noise of the median sigma\"},\n", inf->n_out_masked, inf->n_out_uncovered);
    PPD__J("  \"instrument_lsf_sigma_kms\": %.6g,\n  \"instrument_R\": %.6g,\n  \"model_lsf_sigma_kms\": [%.6g, %.6g],\n", xs,
           xs > 0 ? PPD_LINE_CLIGHT_KMS / (f * xs) : 0.0, slo, shi);
    PPD__J("  \"shape\": %d,\n  \"line_flux_kms\": %.6g,\n  \"seed\": %llu,\n  \"mask\": \"", rd->shape, inf->line_flux,
           (unsigned long long)rd->seed);
    for (k = 0; k < om->n_pix; k++) PPD__J("%c", mask[k] ? '1' : '0');
    PPD__J("\",\n  \"sigma\": [");
    for (k = 0; k < om->n_pix; k++) PPD__J("%s%.6g", k ? (k % 10 ? ", " : ",\n    ") : "", (double)sigma[k]);
    PPD__J("]\n}\n");
#undef PPD__J
    return len;
}

PPD_API int ppd_obs_model_cont_windows(const ppd_obs_model *om, ppd_obs_reduce_desc *rd) {
    if (!om || !rd || !om->active || !om->d.cont_fit) return 0;
    rd->n_cont = 2;
    rd->cont_lo[0] = om->v_lo; rd->cont_hi[0] = -om->d.cont_fit_v;
    rd->cont_lo[1] = om->d.cont_fit_v; rd->cont_hi[1] = om->v_lo + om->n_pix * om->dv;
    return 1;
}

PPD_API ppd_status ppd_obs_observe(const ppd_obs_spectrum *sp, const ppd_obs_model *om, const ppd_obs_observe_desc *od,
                                   float *x, float *sigma, unsigned char *mask, ppd_obs_reduce_info *info,
                                   char **report, size_t *report_len, ppd_err *err) {
    ppd_obs_reduce_desc rd;
    ppd_obs_reduce_info inf;
    ppd_status st;
    size_t len;
    char *js;
    if (report) *report = NULL;
    if (report_len) *report_len = 0;
    if (!sp || !om || !od || !x || !sigma || !mask) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: NULL argument");
    if (!(od->R >= 0) || !(od->lsf_sigma >= 0) || !isfinite(od->R) || !isfinite(od->lsf_sigma) || (od->R > 0 && od->lsf_sigma > 0) ||
        (od->R > 0 && od->R < 100) || od->err_col < 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: R = %g, lsf_sigma = %g, err_col = %d: want R >= 100 or lsf_sigma > 0 "
                           "(one of them, or neither) and err_col >= 0", od->R, od->lsf_sigma, od->err_col);
    rd = od->reduce;
    rd.shape = om->active ? om->d.shape : 0;
    if (rd.n_cont == 0) (void)ppd_obs_model_cont_windows(om, &rd);
    if ((st = ppd_obs_reduce(sp, &rd, om->n_pix, om->v_lo, om->dv, x, sigma, mask, &inf, err)) != PPD_OK) return st;
    if (info) *info = inf;
    if (inf.n_out_masked > om->n_pix / 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_observe: %d of %d model pixels would be in-painted (masked or outside the "
                           "file): the data do not constrain the model's grid", inf.n_out_masked, om->n_pix);
    if (!report) return PPD_OK;
    len = ppd__obs_report(NULL, 0, om, od, &rd, &inf, sigma, mask);
    js = (char *)ppd_malloc(NULL, len + 1);
    if (!js) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "obs_observe: report of %zu bytes", len + 1);
    (void)ppd__obs_report(js, len + 1, om, od, &rd, &inf, sigma, mask);
    *report = js;
    if (report_len) *report_len = len;
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_report_path(const char *xpath, char *out, size_t cap, ppd_err *err) {
    size_t n;
    int w;
    if (!xpath || !out || !cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_report_path: NULL argument");
    n = strlen(xpath);
    if (n > 4 && !strcmp(xpath + n - 4, ".npy")) w = snprintf(out, cap, "%.*s.json", (int)(n - 4), xpath);
    else w = snprintf(out, cap, "%s.json", xpath);
    if (w < 0 || (size_t)w >= cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_report_path: %s: path too long", xpath);
    return PPD_OK;
}

PPD_API ppd_status ppd_obs_save(const char *xpath, const float *x, int n_pix, const char *report, size_t report_len,
                                ppd_err *err) {
    char jp[4200];
    size_t shp[1];
    ppd_status st;
    if (!xpath || !x || !report || n_pix < 1) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "obs_save: NULL argument or n_pix < 1");
    if ((st = ppd_obs_report_path(xpath, jp, sizeof jp, err)) != PPD_OK) return st;
    if ((st = ppd_io_check_writable(xpath, err)) != PPD_OK || (st = ppd_io_check_writable(jp, err)) != PPD_OK) return st;
    shp[0] = (size_t)n_pix;
    if ((st = ppd_npy_save(xpath, x, 1, shp, err)) != PPD_OK) return st;
    if ((st = ppd_io_write_atomic(jp, report, report_len, err)) != PPD_OK) { remove(xpath); return st; }
    return PPD_OK;
}
