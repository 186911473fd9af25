/* =========================================================================
   >>model (implementation)
   ========================================================================= */
#if defined(_OPENMP)
#include <omp.h>
#define PPD__THREAD_ID() omp_get_thread_num()
#else
#define PPD__THREAD_ID() 0
#endif

#define PPD__MU_DEFAULT 1.27
/* c_s [km/s] at T [K] for mu = 1.27 (the prior's conversion) */
static double ppd__cs_of_T(double T) { return sqrt(PPD_LINE_KB * T / (PPD__MU_DEFAULT * PPD_LINE_MH)) * 1e-5; }

static const ppd_param_info ppd__params[PPD_NPARAM] = {
    { "v_A",     "V_K0",  "log10",  -1.5228787452803376, 0.0 },
    { "c_s",     "km/s",  "linear", 5.699076200464778, 8.059710855695016 },   /* c_s(5000 K), c_s(1e4 K), mu = 1.27 */
    { "theta_B", "deg",   "linear", 20.0,                 70.0 },
    { "R_in",    "au",    "log10",  -1.3979400086720377,  0.47712125471966244 },
    { "L_stell", "L_sun", "log10",  -1.0,                 1.0 },
    { "L_FUV",   "erg/s", "log10",  29.0,                 33.0 },
    { "L_EUV",   "s^-1",  "log10",  39.0,                 43.0 },
    { "L_Xray",  "erg/s", "log10",  28.0,                 32.0 },
    { "inc",     "deg",   "linear", 0.0,                  90.0 } };
static const int ppd__param_log[PPD_NPARAM] = { 1, 0, 0, 1, 1, 1, 1, 1, 0 };
/* The prior, one row per parameter (paper sec. 2): the kind of each
   marginal and its shape constants; the support is ppd__params[i].lo/hi.
   ppd_prior_sample and ppd_prior_log_prob both read only these two tables.
     UNIFORM    uniform on [lo, hi]
     UNIFORM_T  c_s with T = mu m_H c_s^2 / k_B uniform on [a, b] K
     TRUNCNORM  normal (a = mean, b = sd) truncated to [lo, hi]
     MIXTURE    w N(a, b^2) + (1 - w) U[c, d], truncated to [lo, hi]
                (R_in: primordial disks near 0.06 au, cavities 0.5-3 au) */
enum { PPD__PRIOR_UNIFORM, PPD__PRIOR_UNIFORM_T, PPD__PRIOR_TRUNCNORM, PPD__PRIOR_MIXTURE };
typedef struct ppd__prior_row { int kind; double a, b, w, c, d; } ppd__prior_row;
static const ppd__prior_row ppd__prior[PPD_NPARAM] = {
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM_T, 5000.0, 10000.0, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 },
    { PPD__PRIOR_MIXTURE,   -1.2218487496163564 /* log10 0.06 */, 0.15, 0.7,
                            -0.3010299956639812 /* log10 0.5 */, 0.47712125471966244 /* log10 3 */ },
    { PPD__PRIOR_TRUNCNORM, 0.0, 0.3, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 31.5, 0.5, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 41.5, 0.5, 0, 0, 0 },
    { PPD__PRIOR_TRUNCNORM, 30.3, 0.5, 0, 0, 0 },
    { PPD__PRIOR_UNIFORM,   0, 0, 0, 0, 0 } };

PPD_API const ppd_param_info *ppd_param(int i) {
    return (i >= 0 && i < PPD_NPARAM) ? &ppd__params[i] : NULL;
}
PPD_API void ppd_param_physical(const double *theta, double *phys) {
    int i;
    for (i = 0; i < PPD_NPARAM; i++) phys[i] = ppd__param_log[i] ? pow(10.0, theta[i]) : theta[i];
}


static double ppd__Phi(double z) { return 0.5 * erfc(-z / sqrt(2.0)); }

/* One draw of parameter i (rejection for the truncated kinds). */
static double ppd__prior_draw(int i, ppd_rng *rng) {
    const ppd_param_info *p = &ppd__params[i];
    const ppd__prior_row *q = &ppd__prior[i];
    double v;
    switch (q->kind) {
    case PPD__PRIOR_UNIFORM_T:
        v = ppd__cs_of_T(q->a + (q->b - q->a) * ppd_rng_uniform(rng));
        return v < p->lo ? p->lo : (v > p->hi ? p->hi : v);
    case PPD__PRIOR_TRUNCNORM:
        for (;;) { v = q->a + q->b * ppd_rng_normal(rng); if (v >= p->lo && v <= p->hi) return v; }
    case PPD__PRIOR_MIXTURE:
        for (;;) {
            if (ppd_rng_uniform(rng) < q->w) v = q->a + q->b * ppd_rng_normal(rng);
            else v = q->c + (q->d - q->c) * ppd_rng_uniform(rng);
            if (v >= p->lo && v <= p->hi) return v;
        }
    default:
        return p->lo + (p->hi - p->lo) * ppd_rng_uniform(rng);
    }
}

/* log density of parameter i at v (inside its support). */
static double ppd__prior_logpdf(int i, double v) {
    const ppd_param_info *p = &ppd__params[i];
    const ppd__prior_row *q = &ppd__prior[i];
    switch (q->kind) {
    case PPD__PRIOR_UNIFORM_T: {   /* p(c) = dT/dc / (b - a) with T = K c^2 */
        double K = PPD__MU_DEFAULT * PPD_LINE_MH * 1e10 / PPD_LINE_KB;
        return log(2.0 * K * v / (q->b - q->a)); }
    case PPD__PRIOR_TRUNCNORM: {
        double z = (v - q->a) / q->b, Z = ppd__Phi((p->hi - q->a) / q->b) - ppd__Phi((p->lo - q->a) / q->b);
        return -0.5 * z * z - log(q->b * sqrt(2.0 * PPD__PI)) - log(Z); }
    case PPD__PRIOR_MIXTURE: {
        double z = (v - q->a) / q->b, pa, pb, Z;
        pa = exp(-0.5 * z * z) / (q->b * sqrt(2.0 * PPD__PI));
        pb = (v >= q->c) ? 1.0 / (q->d - q->c) : 0.0;
        Z = q->w * (ppd__Phi((p->hi - q->a) / q->b) - ppd__Phi((p->lo - q->a) / q->b)) + (1.0 - q->w);
        return log((q->w * pa + (1.0 - q->w) * pb) / Z); }
    default:
        return -log(p->hi - p->lo);
    }
}

PPD_API ppd_status ppd_prior_sample(ppd_rng *rng, double *theta) {
    int i;
    if (!rng || !theta) return PPD_ERR_INVALID_ARG;
    for (i = 0; i < PPD_NPARAM; i++) theta[i] = ppd__prior_draw(i, rng);
    return PPD_OK;
}

PPD_API ppd_status ppd_prior_fn_default(void *user, ppd_rng *rng, double *theta, int d) {
    (void)user;
    if (d != PPD_NPARAM) return PPD_ERR_SHAPE;
    return ppd_prior_sample(rng, theta);
}

PPD_API ppd_status ppd_prior_log_prob(const double *theta, double *lp, ppd_err *err) {
    const ppd_param_info *p = ppd__params;
    double s = 0.0;
    int i;
    if (!theta || !lp) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior_log_prob: NULL argument");
    *lp = -HUGE_VAL;
    for (i = 0; i < PPD_NPARAM; i++) {
        if (isnan(theta[i])) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "prior_log_prob: theta[%d] (%s) is NaN", i, p[i].name);
        if (!(theta[i] >= p[i].lo && theta[i] <= p[i].hi))
            return ppd_err_set(err, PPD_ERR_OUT_OF_PRIOR, "prior: theta[%d] (%s) = %g outside [%g, %g]", i, p[i].name,
                               theta[i], p[i].lo, p[i].hi);
    }
    for (i = 0; i < PPD_NPARAM; i++) s += ppd__prior_logpdf(i, theta[i]);
    *lp = s;
    return PPD_OK;
}

/* ---- model ---- */
PPD_API ppd_status ppd_model_desc_defaults(ppd_model_desc *d, ppd_err *err) {
    if (!d) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: desc is NULL");
    if (d->line.n_rays == 0) d->line.n_rays = d->line.paper_rays ? 121 : 48;
    if (d->line.n_r == 0) d->line.n_r = 96;
    PPD__TRY(ppd_line_desc_defaults(&d->line, err));
    if (d->z0 == 0) d->z0 = 0.15;
    if (d->q == 0) d->q = 0.5;
    if (d->M_star == 0) d->M_star = 1.0;
    if (d->mu == 0) d->mu = PPD__MU_DEFAULT;
    if (d->temp_law == PPD_TEMP_DEFAULT) d->temp_law = PPD_MODEL_TEMP_LAW;
    if ((int)d->temp_law < 1 || (int)d->temp_law > 2)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: temp_law = %d, want 0..2", (int)d->temp_law);
    if (d->n_ref == 0) d->n_ref = d->temp_law == PPD_TEMP_BALANCE ? PPD_MODEL_NREF_BALANCE : PPD_MODEL_NREF;
    if (d->T_max == 0) d->T_max = PPD_MODEL_TMAX;
    if (d->T_slope == 0) d->T_slope = PPD_MODEL_TSLOPE;
    if (d->T_floor == 0) d->T_floor = PPD_MODEL_TFLOOR;
    if (d->lambda_max == 0) d->lambda_max = 1e3;
    if (d->min_L6300 == 0) d->min_L6300 = 1e-10;
    if ((int)d->norm < 0 || (int)d->norm > (int)PPD_NORM_AREA)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model: norm = %d, want 0..2", (int)d->norm);
    if (!(d->z0 > 0) || !(d->q > 0 && d->q <= 1) || !(d->M_star > 0) || !(d->mu > 0) || !(d->n_ref > 0) ||
        !(d->T_max > 0) || !(d->T_floor > 0) || !(d->lambda_max > 1) || d->wind_n_table < 0)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model: z0 %g q %g M_star %g mu %g n_ref %g T_max %g T_floor %g lambda_max %g n_table %d out of range",
                           d->z0, d->q, d->M_star, d->mu, d->n_ref, d->T_max, d->T_floor, d->lambda_max, d->wind_n_table);
    return PPD_OK;
}

PPD_API ppd_status ppd_model_init(ppd_model *m, const ppd_model_desc *desc, ppd_err *err) {
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_init: model is NULL");
    memset(m, 0, sizeof *m);
    if (desc) m->d = *desc;
    return ppd_model_desc_defaults(&m->d, err);
}
PPD_API int ppd_model_nx(const ppd_model *m) { return m->d.line.n_bins; }
PPD_API double ppd_model_vbin(const ppd_model *m, int k) { return ppd_line_vbin(&m->d.line, k); }

/* bump arena for the wind's arrays: 16-byte header holding the size */
static void *ppd__arena_alloc(size_t sz, void *user) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    size_t need = ((sz + 15) / 16) * 16 + 16;
    unsigned char *p;
    if (w->arena && w->arena_used + need <= w->arena_cap) {
        p = w->arena + w->arena_used;
        w->arena_used += need;
    } else {
        p = (unsigned char *)ppd_malloc(&w->line.allocator, need);
        if (!p) return NULL;
        w->arena_fallbacks++;
    }
    memcpy(p, &sz, sizeof sz);
    return p + 16;
}
static void ppd__arena_free(void *ptr, void *user) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    unsigned char *p = (unsigned char *)ptr;
    if (!p) return;
    if (w->arena && p >= w->arena && p < w->arena + w->arena_cap) return;
    ppd_free(&w->line.allocator, p - 16);
}
static void *ppd__arena_realloc(void *ptr, size_t sz, void *user) {
    void *q;
    size_t old;
    if (!ptr) return ppd__arena_alloc(sz, user);
    memcpy(&old, (unsigned char *)ptr - 16, sizeof old);
    q = ppd__arena_alloc(sz, user);
    if (!q) return NULL;
    memcpy(q, ptr, old < sz ? old : sz);
    ppd__arena_free(ptr, user);
    return q;
}

PPD_API void ppd_sim_work_destroy(ppd_sim_work *w) {
    if (!w) return;
    ppd_free(&w->line.allocator, w->prof);
    ppd_free(&w->line.allocator, w->arena);
    ppd_line_work_destroy(&w->line);
    memset(w, 0, sizeof *w);
}
PPD_API void ppd_sim_work_bind(ppd_sim_work *w, const ppd_model *m) { w->model = m; }

PPD_API ppd_status ppd_sim_work_create(ppd_sim_work *w, const ppd_model *m, ppd_err *err) {
    ppd_allocator al;
    if (!w || !m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "sim_work_create: NULL argument");
    memset(w, 0, sizeof *w);
    PPD__TRY(ppd_line_work_create(&w->line, &m->d.line, err));
    al = w->line.allocator;
    w->prof = (double *)ppd_malloc(&al, sizeof(double) * (size_t)m->d.line.n_bins);
    w->arena_cap = (size_t)1 << 20;
    w->arena = (unsigned char *)ppd_malloc(&al, w->arena_cap);
    if (!w->prof || !w->arena) {
        ppd_sim_work_destroy(w);
        return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "sim_work_create: %d bins + 1 MiB arena", m->d.line.n_bins);
    }
    w->arena_alloc.alloc_fn = ppd__arena_alloc;
    w->arena_alloc.realloc_fn = ppd__arena_realloc;
    w->arena_alloc.free_fn = ppd__arena_free;
    w->arena_alloc.user = w;
    w->model = m;
    return PPD_OK;
}

PPD_API ppd_status ppd_simulate(const ppd_model *m, const double *theta, float *x, ppd_sim_work *w,
                                ppd_sim_info *info, ppd_err *err) {
    const ppd_model_desc *md;
    double phys[PPD_NPARAM], vk01, lost = 0.0, Lc, dv;
    ppd_wind_desc wd;
    ppd_wind_sol sol;
    ppd_line_field f;
    ppd_line_src src;
    ppd_line_result res;
    ppd_status st;
    int i, nb;
    if (!m || !theta || !x || !w || !w->prof) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate: NULL argument");
    md = &m->d;
    {
        const ppd_line_desc *a = &w->line.d, *b = &md->line;
        if (a->n_bins != b->n_bins || a->n_rays != b->n_rays || a->n_r != b->n_r || a->v_max != b->v_max ||
            a->paper_rays != b->paper_rays || a->sigma_inst != b->sigma_inst || a->no_instrument != b->no_instrument ||
            a->n_tclass != b->n_tclass || a->n_phi != b->n_phi || a->r_min_au != b->r_min_au || a->r_max_au != b->r_max_au)
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate: workspace was made for another model (n_bins %d vs %d)",
                               a->n_bins, b->n_bins);
    }
    for (i = 0; i < PPD_NPARAM; i++) {
        const ppd_param_info *p = &ppd__params[i];
        if (!(theta[i] >= p->lo && theta[i] <= p->hi))
            return ppd_err_set(err, isnan(theta[i]) ? PPD_ERR_INVALID_ARG : PPD_ERR_OUT_OF_PRIOR,
                               "simulate: theta[%d] (%s) = %g outside [%g, %g]", i, p->name, theta[i], p->lo, p->hi);
    }
    ppd_param_physical(theta, phys);
    vk01 = PPD_LINE_VK_AU_KMS * sqrt(md->M_star / 0.1);
    memset(&wd, 0, sizeof wd);
    wd.theta_deg = phys[2];
    wd.z0 = md->z0;
    wd.q = md->q;
    wd.va0 = phys[0];
    wd.cs = phys[1] / vk01;
    wd.lambda_max = md->lambda_max;
    wd.n_table = md->wind_n_table;
    wd.allocator = w->arena_alloc;
    w->arena_used = 0;
    st = ppd_wind_solve(&wd, &sol, err);
    if (st != PPD_OK) return st;
    f.n = sol.n; f.s = sol.s; f.rho = sol.rho; f.vp = sol.vp; f.vphi = sol.vphi;
    f.theta_deg = phys[2]; f.z0 = md->z0;
    memset(&src, 0, sizeof src);
    src.R_in_au = phys[3];
    src.M_star = md->M_star;
    src.n_ref = md->n_ref;
    src.T_ref = md->mu * PPD_LINE_MH * (phys[1] * 1e5) * (phys[1] * 1e5) / PPD_LINE_KB;
    src.T_slope = md->T_slope;
    src.T_max = md->T_max;
    /* the floor scales with T_ref (so with c_s^2): c_s is the temperature of
       the line-emitting region [P], cavity disks included (see >>model) */
    src.T_floor = md->T_floor * src.T_ref / PPD_MODEL_TFLOOR_TREF;
    src.L_stell = phys[4];
    src.L_FUV = phys[5];
    src.Phi_EUV = phys[6];
    src.L_X = phys[7];
    src.thermal = md->temp_law == PPD_TEMP_BALANCE;
    st = ppd_line_emit(&w->line, &f, &src, &res, err);
    if (info) {
        /* launch mass flux through the base cone z = z0 R of parallel lines,
           rho0 = 1.4 m_H n_ref (R0/au)^-3/2, v_p0 = V_K0 vp_hat(0): per unit
           ln R0 constant, so Mdot = 2 (hemispheres) 2 pi 1.4 m_H n_ref au^2
           V_K(1 au) vp_hat(0) rho_hat(0) (sin t' - z0 cos t') ln(R_out/R_in) */
        double tb = phys[2] * PPD__PI / 180.0, gs = 1.0;
        double fl = 4.0 * PPD__PI * 1.4 * PPD_LINE_MH * md->n_ref * PPD_LINE_AU_CM * PPD_LINE_AU_CM *
                    PPD_LINE_VK_AU_KMS * 1e5 * sqrt(md->M_star) * sol.vp[0] * sol.rho[0] * (sin(tb) - md->z0 * cos(tb));
        double lr = md->line.R_out_au > phys[3] ? log(md->line.R_out_au / phys[3]) : 0.0;
        info->mdot = fl * lr * 3.15576e7 / 1.98841e33 * gs;
        info->lambda = sol.lambda; info->k = sol.k;
    }
    ppd_wind_sol_free(&sol);
    if (st != PPD_OK) return st;
    if (!(res.L6300 >= md->min_L6300))
        return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "simulate: no [O I] emission (L6300 = %g L_sun < %g)", res.L6300,
                           md->min_L6300);
    PPD__TRY(ppd_line_profile(&w->line, w->line.cells, w->line.n_cells, phys[8], w->prof, &lost, err));
    nb = md->line.n_bins;
    dv = 2.0 * md->line.v_max / nb;
    Lc = ppd_line_continuum(phys[4], md->line.T_eff_star);
    for (i = 0; i < nb; i++) {
        double p = w->prof[i], v;
        if (md->norm == PPD_NORM_CONTINUUM) v = 1.0 + res.L6300 * p / Lc;
        else if (md->norm == PPD_NORM_LUMINOSITY) v = res.L6300 * p;
        else v = p;
        if (!isfinite(v)) return ppd_err_set(err, PPD_ERR_NOT_FINITE, "simulate: x[%d] = %g", i, v);
        w->prof[i] = v;
    }
    for (i = 0; i < nb; i++) x[i] = (float)w->prof[i];
    if (info) {
        info->L6300 = res.L6300; info->L5577 = res.L5577; info->L6363 = res.L6363;
        info->EW = res.L6300 / Lc * PPD_LINE_LAMBDA_6300 / PPD_LINE_CLIGHT_KMS;
        info->lost = lost;
        info->lum_ne = res.lum_ne; info->lum_T = res.lum_T; info->lum_r = res.lum_r;
        info->n_tcell = res.n_tcell; info->n_teval = res.n_teval;
        info->budget = res.budget; info->xray_absorbed = res.xray_absorbed;
    }
    (void)dv;
    return PPD_OK;
}

PPD_API ppd_status ppd_model_simulator(void *user, const double *theta, int d, float *x, int l, ppd_rng *rng,
                                       ppd_err *err) {
    ppd_sim_work *w = (ppd_sim_work *)user;
    (void)rng;
    if (!w || !w->model) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_simulator: work not bound to a model");
    if (d != PPD_NPARAM || l != w->model->d.line.n_bins)
        return ppd_err_set(err, PPD_ERR_SHAPE, "model_simulator: d = %d, l = %d, model wants 9, %d", d, l,
                           w->model->d.line.n_bins);
    return ppd_simulate(w->model, theta, x, w, NULL, err);
}

PPD_API ppd_status ppd_spec_stats_compute(const ppd_model *m, const float *x, ppd_spec_stats *st, ppd_err *err) {
    int nb, k, kp = 0, kl, kr, ncand = 0, i;
    double base, peak = 0.0, s0 = 0.0, s1 = 0.0, vl, vr, dv;
    int cand[64];
    if (!m || !x || !st) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_stats: NULL argument");
    memset(st, 0, sizeof *st);
    nb = m->d.line.n_bins;
    dv = 2.0 * m->d.line.v_max / nb;
    base = m->d.norm == PPD_NORM_CONTINUUM ? 1.0 : 0.0;
    for (k = 0; k < nb; k++) {
        double y = (double)x[k] - base, v = ppd_line_vbin(&m->d.line, k);
        s0 += y; s1 += y * v;
        if (y > peak) { peak = y; kp = k; }
    }
    if (!(peak > 0)) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "spec_stats: no line above the continuum");
    st->centroid = s1 / s0;
    st->v_peak = ppd_line_vbin(&m->d.line, kp);
    for (kl = 0; kl < nb && (double)x[kl] - base < 0.5 * peak; kl++) {}
    for (kr = nb - 1; kr >= 0 && (double)x[kr] - base < 0.5 * peak; kr--) {}
    vl = ppd_line_vbin(&m->d.line, kl);
    vr = ppd_line_vbin(&m->d.line, kr);
    if (kl > 0) { double a = (double)x[kl - 1] - base, b = (double)x[kl] - base; vl -= dv * (b - 0.5 * peak) / (b - a); }
    if (kr < nb - 1) { double a = (double)x[kr + 1] - base, b = (double)x[kr] - base; vr += dv * (b - 0.5 * peak) / (b - a); }
    st->fwhm = vr - vl;
    /* significant local maxima, merged unless separated by a real dip */
    for (k = 1; k < nb - 1 && ncand < 64; k++) {
        double y = (double)x[k] - base;
        if (y >= 0.2 * peak && y >= (double)x[k - 1] - base && y > (double)x[k + 1] - base) {
            if (ncand > 0) {
                int a = cand[ncand - 1], j;
                double lo = 1e300, ya = (double)x[a] - base;
                for (j = a; j <= k; j++) if ((double)x[j] - base < lo) lo = (double)x[j] - base;
                if (lo >= 0.9 * PPD__MIN(ya, y)) { if (y > ya) cand[ncand - 1] = k; continue; }
            }
            cand[ncand++] = k;
        }
    }
    st->n_peaks = ncand;
    st->double_peaked = ncand >= 2;
    (void)i;
    return PPD_OK;
}

/* ---- batch driver ---- */
typedef struct ppd__batch_fail { long row; ppd_status status; char msg[256]; } ppd__batch_fail;
PPD_API ppd_status ppd_simulate_batch(const ppd_batch_desc *bd, float *theta_out, float *x_out,
                                      ppd_batch_info *info, ppd_err *err) {
    long n, done = 0;
    int nt, d, l, maxr, fail_flag = 0;
    long fail_row = -1;
    ppd__batch_fail *fails;
    long *counts;   /* per thread: PPD_STATUS_COUNT + 2 */
    ppd_prior_fn prior;
    ppd_status fail_status = PPD_OK;
    char fail_msg[256];
    int t, s;
    if (!bd || !bd->sim || !theta_out || !x_out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_batch: NULL argument");
    n = bd->i1 - bd->i0;
    d = bd->d; l = bd->l;
    if (n < 0 || bd->i0 < 0 || d < 1 || l < 1)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_batch: rows [%ld, %ld), d = %d, l = %d", bd->i0, bd->i1, d, l);
    nt = bd->n_threads > 0 ? bd->n_threads : 1;
    prior = bd->prior ? bd->prior : ppd_prior_fn_default;
    if (!bd->prior && d != PPD_NPARAM) return ppd_err_set(err, PPD_ERR_SHAPE, "simulate_batch: default prior needs d = 9, got %d", d);
    maxr = bd->max_redraws > 0 ? bd->max_redraws : 10000;
    counts = (long *)ppd_calloc(NULL, (size_t)nt * (PPD_STATUS_COUNT + 2), sizeof(long));
    fails = (ppd__batch_fail *)ppd_calloc(NULL, (size_t)nt, sizeof *fails);
    if (!counts || !fails) { ppd_free(NULL, counts); ppd_free(NULL, fails); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "simulate_batch: counters"); }
    for (t = 0; t < nt; t++) fails[t].row = -1;
    fail_msg[0] = 0;
    PPD__OMP(omp parallel num_threads(nt))
    {
        int tid = PPD__THREAD_ID();
        void *u = bd->user_per_thread ? bd->user_per_thread[tid] : bd->user;
        long *cnt = counts + (size_t)tid * (PPD_STATUS_COUNT + 2);
        double *th = (double *)ppd_malloc(NULL, sizeof(double) * (size_t)d);
        long i;
        PPD__OMP(omp for schedule(dynamic, 4))
        for (i = 0; i < n; i++) {
            ppd_rng r;
            ppd_err e;
            float *xr = x_out + (size_t)i * (size_t)l, *tr = theta_out + (size_t)i * (size_t)d;
            int tries, ok = 0, k;
            long dn;
            if (!th) { cnt[PPD_ERR_OUT_OF_MEMORY]++; continue; }
            ppd_rng_seed(&r, bd->seed, (uint64_t)(bd->i0 + i));
            for (tries = 0; tries < maxr && !ok; tries++) {
                ppd_status ps = prior(bd->prior_user, &r, th, d), ss;
                ppd_err_clear(&e);
                if (ps != PPD_OK) { cnt[ps]++; continue; }
                ss = bd->sim(u, th, d, xr, l, &r, &e);
                if (ss != PPD_OK) { if ((int)ss > 0 && (int)ss < PPD_STATUS_COUNT) cnt[ss]++; continue; }
                for (k = 0; k < l; k++) if (!isfinite(xr[k])) break;
                if (k < l) { cnt[PPD_STATUS_COUNT]++; continue; }
                for (k = 0; k < d; k++) tr[k] = (float)th[k];
                ok = 1;
            }
            cnt[PPD_STATUS_COUNT + 1] += tries - 1;
            if (!ok) {
                for (k = 0; k < l; k++) xr[k] = 0.0f;
                for (k = 0; k < d; k++) tr[k] = 0.0f;
                if (fails[tid].row < 0 || bd->i0 + i < fails[tid].row) {   /* per thread: no locks */
                    fails[tid].row = bd->i0 + i; fails[tid].status = e.status;
                    memcpy(fails[tid].msg, e.msg, sizeof fails[tid].msg);
                }
            }
            PPD__OMP(omp atomic capture)
            dn = ++done;
            if (tid == 0 && (bd->logger.progress || bd->logger.fn) && (dn % 16 == 0 || dn == n))
                ppd_log_progress(&bd->logger, "simulate", dn, n, "rows");
        }
        ppd_free(NULL, th);
    }
    if (info) {
        memset(info, 0, sizeof *info);
        info->n_rows = n;
        for (t = 0; t < nt; t++) {
            long *cnt = counts + (size_t)t * (PPD_STATUS_COUNT + 2);
            for (s = 0; s < PPD_STATUS_COUNT; s++) info->by_status[s] += cnt[s];
            info->nonfinite += cnt[PPD_STATUS_COUNT];
            info->n_redraws += cnt[PPD_STATUS_COUNT + 1];
        }
    }
    for (t = 0; t < nt; t++)
        if (fails[t].row >= 0 && (!fail_flag || fails[t].row < fail_row)) {
            fail_flag = 1; fail_row = fails[t].row; fail_status = fails[t].status;
            memcpy(fail_msg, fails[t].msg, sizeof fail_msg);
        }
    ppd_free(NULL, counts);
    ppd_free(NULL, fails);
    if (done == n && (bd->logger.progress || bd->logger.fn)) ppd_log_progress(&bd->logger, "simulate", n, n, "rows");
    if (fail_flag)
        return ppd_err_set(err, PPD_ERR_NO_SOLUTION, "simulate_batch: row %ld failed %d draws (last: %s: %s)", fail_row, maxr,
                           ppd_status_str(fail_status), fail_msg);
    return PPD_OK;
}

/* The body of ppd_simulate_dataset and ppd_obs_simulate_dataset: n_threads
   private workspaces of ws_size bytes each, made by make(ws, src, err) and
   released by drop(ws), passed as bd's user_per_thread. */
typedef ppd_status (*ppd__ws_make_fn)(void *ws, const void *src, ppd_err *err);
typedef void (*ppd__ws_drop_fn)(void *ws);
static ppd_status ppd__simulate_per_thread(ppd_batch_desc *bd, int n_threads, size_t ws_size, ppd__ws_make_fn make,
                                           ppd__ws_drop_fn drop, const void *src, float *theta_out, float *x_out,
                                           ppd_batch_info *info, const ppd_logger *logger, const char *what, ppd_err *err) {
    int nt = n_threads > 0 ? n_threads : 1, t;
    unsigned char *ws;
    void **users;
    ppd_status st = PPD_OK;
    ws = (unsigned char *)ppd_calloc(NULL, (size_t)nt, ws_size);
    users = (void **)ppd_calloc(NULL, (size_t)nt, sizeof *users);
    if (!ws || !users) { ppd_free(NULL, ws); ppd_free(NULL, users); return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "%s: %d workspaces", what, nt); }
    for (t = 0; t < nt && st == PPD_OK; t++) { users[t] = ws + (size_t)t * ws_size; st = make(users[t], src, err); }
    if (st == PPD_OK) {
        bd->user_per_thread = users;
        bd->n_threads = nt;
        if (logger) bd->logger = *logger;
        st = ppd_simulate_batch(bd, theta_out, x_out, info, err);
    }
    for (t = 0; t < nt; t++) drop(ws + (size_t)t * ws_size);   /* calloc'd: a workspace never made is zero */
    ppd_free(NULL, ws); ppd_free(NULL, users);
    return st;
}

/* The rows [i0, i1) of a dataset of sim: the batch fields every caller sets. */
static void ppd__batch_rows(ppd_batch_desc *bd, ppd_simulator_fn sim, int d, int l, uint64_t seed, long i0, long i1) {
    memset(bd, 0, sizeof *bd);
    bd->sim = sim; bd->d = d; bd->l = l;
    bd->seed = seed; bd->i0 = i0; bd->i1 = i1;
}

static ppd_status ppd__sim_ws_make(void *ws, const void *m, ppd_err *err) {
    return ppd_sim_work_create((ppd_sim_work *)ws, (const ppd_model *)m, err);
}
static void ppd__sim_ws_drop(void *ws) { ppd_sim_work_destroy((ppd_sim_work *)ws); }

PPD_API ppd_status ppd_simulate_dataset(const ppd_model *m, uint64_t seed, long i0, long i1, int n_threads,
                                        float *theta_out, float *x_out, ppd_batch_info *info,
                                        const ppd_logger *logger, ppd_err *err) {
    ppd_batch_desc bd;
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "simulate_dataset: model is NULL");
    ppd__batch_rows(&bd, ppd_model_simulator, PPD_NPARAM, m->d.line.n_bins, seed, i0, i1);
    return ppd__simulate_per_thread(&bd, n_threads, sizeof(ppd_sim_work), ppd__sim_ws_make, ppd__sim_ws_drop, m,
                                    theta_out, x_out, info, logger, "simulate_dataset", err);
}

/* ---- meta.json ---- */
static void ppd__jput(char *buf, size_t cap, size_t *len, const char *fmt, ...) PPD__PRINTF(4, 5);
static void ppd__jput(char *buf, size_t cap, size_t *len, const char *fmt, ...) {
    va_list ap;
    int w;
    va_start(ap, fmt);
    w = *len < cap ? vsnprintf(buf + *len, cap - *len, fmt, ap) : vsnprintf(NULL, 0, fmt, ap);
    va_end(ap);
    if (w > 0) *len += (size_t)w;
}
static const char *ppd__norm_name(ppd_norm n) {
    return n == PPD_NORM_LUMINOSITY ? "luminosity" : (n == PPD_NORM_AREA ? "area" : "continuum");
}
PPD_API ppd_status ppd_model_meta_json(const ppd_model *m, uint64_t seed, long n_rows, long n_redraws,
                                       const ppd_batch_info *info, const char *extra, char *buf, size_t cap,
                                       ppd_err *err) {
    size_t len = 0;
    int i, nb;
    const ppd_model_desc *md;
    const char *xunit;
#define PPD__J(...) ppd__jput(buf, cap, &len, __VA_ARGS__)
    if (!m || !buf) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta_json: NULL argument");
    md = &m->d;
    nb = md->line.n_bins;
    xunit = md->norm == PPD_NORM_LUMINOSITY ? "L_sun per km/s" : (md->norm == PPD_NORM_AREA ? "per km/s (unit area)" :
            "continuum-normalised flux (1 = photosphere at 6300 A)");
    PPD__J("{\n  \"format\": \"ppdsbi-dataset\",\n  \"version\": \"%s\",\n  \"n\": %ld,\n  \"d\": %d,\n  \"l\": %d,\n",
           ppd_version_string(), n_rows, PPD_NPARAM, nb);
    PPD__J("  \"seed\": %llu,\n  \"theta_file\": \"theta.npy\",\n  \"x_file\": \"x.npy\",\n", (unsigned long long)seed);
    PPD__J("  \"theta_coordinates\": \"log10 of the parameters whose scale is log10, the value otherwise\",\n");
    PPD__J("  \"names\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].name);
    PPD__J("],\n  \"units\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].unit);
    PPD__J("],\n  \"scales\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s\"%s\"", i ? ", " : "", ppd__params[i].scale);
    PPD__J("],\n  \"lo\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s%.17g", i ? ", " : "", ppd__params[i].lo);
    PPD__J("],\n  \"hi\": [");
    for (i = 0; i < PPD_NPARAM; i++) PPD__J("%s%.17g", i ? ", " : "", ppd__params[i].hi);
    PPD__J("],\n  \"norm\": \"%s\",\n  \"x_unit\": \"%s\",\n", ppd__norm_name(md->norm), xunit);
    PPD__J("  \"lambda0_A\": %.3f,\n  \"v_min_kms\": %.17g,\n  \"v_max_kms\": %.17g,\n  \"dv_kms\": %.17g,\n",
           PPD_LINE_LAMBDA_6300, -md->line.v_max, md->line.v_max, 2.0 * md->line.v_max / nb);
    PPD__J("  \"sigma_inst_kms\": %g,\n", md->line.no_instrument ? 0.0 : md->line.sigma_inst);
    PPD__J("  \"model\": {\"n_ref\": %g, \"T_max\": %g, \"T_slope\": %g, \"q\": %g, \"z0\": %g, \"M_star\": %g, \"mu\": %g, "
           "\"n_rays\": %d, \"n_r\": %d, \"R_out_au\": %g, \"T_eff_star\": %g},\n",
           md->n_ref, md->T_max, md->T_slope, md->q, md->z0, md->M_star, md->mu, md->line.n_rays, md->line.n_r,
           md->line.R_out_au, md->line.T_eff_star);
    {   /* every forward-model constant, read back by ppd_model_from_meta_json */
        const ppd_line_desc *l = &md->line;
        PPD__J("  \"physics\": {\"physics_id\": \"%s\", \"temp_law\": \"%s\", \"norm\": \"%s\", ", PPD_MODEL_PHYSICS_ID,
               md->temp_law == PPD_TEMP_BALANCE ? "balance" : "prescribed", ppd__norm_name(md->norm));
        PPD__J("\"n_ref\": %.17g, \"T_max\": %.17g, \"T_slope\": %.17g, \"T_floor\": %.17g, \"T_floor_Tref\": %.17g, ",
               md->n_ref, md->T_max, md->T_slope, md->T_floor, PPD_MODEL_TFLOOR_TREF);
        PPD__J("\"q\": %.17g, \"z0\": %.17g, \"M_star\": %.17g, \"mu\": %.17g, \"lambda_max\": %.17g, \"wind_n_table\": %d, "
               "\"min_L6300\": %.17g,\n    ", md->q, md->z0, md->M_star, md->mu, md->lambda_max, md->wind_n_table, md->min_L6300);
        PPD__J("\"n_rays\": %d, \"paper_rays\": %d, \"n_r\": %d, \"r_min_au\": %.17g, \"r_max_au\": %.17g, \"R_out_au\": %.17g, "
               "\"n_bins\": %d, \"v_max\": %.17g, \"sigma_inst\": %.17g, \"no_instrument\": %d, \"no_thermal\": %d,\n    ",
               l->n_rays, l->paper_rays, l->n_r, l->r_min_au, l->r_max_au, l->R_out_au, l->n_bins, l->v_max, l->sigma_inst,
               l->no_instrument, l->no_thermal);
        PPD__J("\"n_tclass\": %d, \"n_phi\": %d, \"exact_azimuth\": %d, \"o_abund\": %.17g, \"c_abund\": %.17g, "
               "\"f_dust\": %.17g, \"T_eff_star\": %.17g, \"E_euv_exc\": %.17g, \"flow_work\": %d, \"xray_h_au\": %.17g, \"fs_escape\": %d},\n",
               l->n_tclass, l->n_phi, l->exact_azimuth, l->o_abund, l->c_abund, l->f_dust, l->T_eff_star, l->E_euv_exc,
               l->flow_work, l->xray_h_au, l->fs_escape);
    }
    PPD__J("  \"n_redraws\": %ld,\n  \"failures\": {", n_redraws);
    if (info) {
        int first = 1, s;
        for (s = 1; s < PPD_STATUS_COUNT; s++)
            if (info->by_status[s]) { PPD__J("%s\"%s\": %ld", first ? "" : ", ", ppd_status_str((ppd_status)s), info->by_status[s]); first = 0; }
        if (info->nonfinite) PPD__J("%s\"non-finite spectrum\": %ld", first ? "" : ", ", info->nonfinite);
    }
    PPD__J("},\n");
    if (extra && *extra) PPD__J("%s,\n", extra);
    PPD__J("  \"velocity_kms\": [");
    for (i = 0; i < nb; i++) PPD__J("%s%.6f", i ? (i % 10 ? ", " : ",\n    ") : "", ppd_line_vbin(&md->line, i));
    PPD__J("]\n}\n");
#undef PPD__J
    if (len >= cap) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "meta_json: buffer of %zu bytes too small (need %zu)", cap, len + 1);
    return PPD_OK;
}

/* ---- rebuilding the forward model from meta.json ---- */
/* value text of "key" inside [b, e) (after the colon and spaces), or NULL */
static const char *ppd__meta_find(const char *b, const char *e, const char *key) {
    size_t kl = strlen(key);
    const char *p = b;
    while (p && p < e) {
        const char *q = strstr(p, key);
        if (!q || q >= e) return NULL;
        if (q > b && q[-1] == '"' && q + kl < e && q[kl] == '"') {
            q += kl + 1;
            while (q < e && (*q == ' ' || *q == ':')) q++;
            return q;
        }
        p = q + 1;
    }
    return NULL;
}
static int ppd__meta_num(const char *b, const char *e, const char *key, double *v) {
    const char *p = ppd__meta_find(b, e, key);
    char *end;
    if (!p) return 0;
    *v = strtod(p, &end);
    return end != p && end <= e && isfinite(*v);
}
PPD_API ppd_status ppd_model_desc_from_meta_json(const char *meta, ppd_model_desc *out, ppd_err *err) {
    static const char *const dk[] = { "n_ref", "T_max", "T_slope", "T_floor", "T_floor_Tref", "q", "z0", "M_star", "mu",
                                      "lambda_max", "wind_n_table", "min_L6300", "n_rays", "paper_rays", "n_r", "r_min_au",
                                      "r_max_au", "R_out_au", "n_bins", "v_max", "sigma_inst", "no_instrument", "no_thermal",
                                      "n_tclass", "n_phi", "exact_azimuth", "o_abund", "c_abund", "f_dust", "T_eff_star",
                                      "E_euv_exc", "flow_work", "xray_h_au", "fs_escape" };
    enum { NOPT = 3 };   /* the last NOPT keys may be absent (older datasets): they had the defaults below */
    enum { NK = (int)(sizeof dk / sizeof dk[0]) };
    double v[NK];
    const char *b, *e, *p;
    ppd_model_desc md;
    int k;
    if (!meta || !out) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: NULL argument");
    b = strstr(meta, "\"physics\"");
    if (!b || !(b = strchr(b, '{')) || !(e = strchr(b, '}')))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model_from_meta: meta.json has no \"physics\" object (made by an older ppdsbi?): its forward model "
                           "cannot be rebuilt exactly, refusing to re-simulate");
    p = ppd__meta_find(b, e, "physics_id");
    if (!p || *p != '"' || strncmp(p + 1, PPD_MODEL_PHYSICS_ID, strlen(PPD_MODEL_PHYSICS_ID)) ||
        p[1 + strlen(PPD_MODEL_PHYSICS_ID)] != '"')
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "model_from_meta: dataset physics_id %.40s is not this build's \"%s\": refusing to re-simulate",
                           p ? p : "(missing)", PPD_MODEL_PHYSICS_ID);
    v[NK - 3] = PPD_FLOW_WORK_LOCAL;   /* flow_work absent: LOCAL */
    v[NK - 2] = 0.0;                   /* xray_h_au absent: X-rays from the star */
    v[NK - 1] = 0.0;                   /* fs_escape absent: optically thin fine-structure lines */
    for (k = 0; k < NK; k++)
        if (!ppd__meta_num(b, e, dk[k], &v[k]) && (k < NK - NOPT || ppd__meta_find(b, e, dk[k])))
            return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"physics\" lacks a finite \"%s\": refusing to re-simulate",
                               dk[k]);
    {   /* integer switches and counts: an integral value within int range, never a silently truncated cast
           (fs_escape 1.5 would read as 1; 1e300 would overflow the cast) */
        static const int ik[] = { 10, 12, 13, 14, 18, 21, 22, 23, 24, 25, 31, 33 };
        int j;
        for (j = 0; j < (int)(sizeof ik / sizeof ik[0]); j++)
            if (!(v[ik[j]] == floor(v[ik[j]]) && fabs(v[ik[j]]) <= 1e9))
                return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                                   "model_from_meta: \"physics\" \"%s\" = %.17g is not an integer: refusing to re-simulate",
                                   dk[ik[j]], v[ik[j]]);
    }
    if (v[4] != PPD_MODEL_TFLOOR_TREF)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: T_floor_Tref %g differs from this build's %g", v[4],
                           PPD_MODEL_TFLOOR_TREF);
    memset(&md, 0, sizeof md);
    p = ppd__meta_find(b, e, "temp_law");
    if (p && !strncmp(p, "\"balance\"", 9)) md.temp_law = PPD_TEMP_BALANCE;
    else if (p && !strncmp(p, "\"prescribed\"", 12)) md.temp_law = PPD_TEMP_PRESCRIBED;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"temp_law\" missing or unknown: refusing to re-simulate");
    p = ppd__meta_find(b, e, "norm");
    if (p && !strncmp(p, "\"continuum\"", 11)) md.norm = PPD_NORM_CONTINUUM;
    else if (p && !strncmp(p, "\"luminosity\"", 12)) md.norm = PPD_NORM_LUMINOSITY;
    else if (p && !strncmp(p, "\"area\"", 6)) md.norm = PPD_NORM_AREA;
    else return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: \"norm\" missing or unknown: refusing to re-simulate");
    md.n_ref = v[0]; md.T_max = v[1]; md.T_slope = v[2]; md.T_floor = v[3];
    md.q = v[5]; md.z0 = v[6]; md.M_star = v[7]; md.mu = v[8]; md.lambda_max = v[9]; md.wind_n_table = (int)v[10];
    md.min_L6300 = v[11];
    md.line.n_rays = (int)v[12]; md.line.paper_rays = (int)v[13]; md.line.n_r = (int)v[14];
    md.line.r_min_au = v[15]; md.line.r_max_au = v[16]; md.line.R_out_au = v[17]; md.line.n_bins = (int)v[18];
    md.line.v_max = v[19]; md.line.sigma_inst = v[20]; md.line.no_instrument = (int)v[21]; md.line.no_thermal = (int)v[22];
    md.line.n_tclass = (int)v[23]; md.line.n_phi = (int)v[24]; md.line.exact_azimuth = (int)v[25];
    md.line.o_abund = v[26]; md.line.c_abund = v[27]; md.line.f_dust = v[28]; md.line.T_eff_star = v[29];
    md.line.E_euv_exc = v[30]; md.line.flow_work = (int)v[31]; md.line.xray_h_au = v[32]; md.line.fs_escape = (int)v[33];
    *out = md;
    return PPD_OK;
}
PPD_API ppd_status ppd_model_from_meta_json(const char *meta, ppd_model *m, ppd_err *err) {
    ppd_model_desc md;
    ppd_status st;
    if (!m) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "model_from_meta: NULL argument");
    if ((st = ppd_model_desc_from_meta_json(meta, &md, err)) != PPD_OK) return st;
    return ppd_model_init(m, &md, err);
}

