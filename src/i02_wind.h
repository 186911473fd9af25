/* =========================================================================
   >>ode (implementation)  Dormand-Prince 5(4), FSAL, dense output (DOPRI5)
   ========================================================================= */
/* Butcher tableau (Dormand & Prince 1980; Hairer, Norsett & Wanner 1993, Table II.5.2). */
#define PPD__DP_C2 (1.0 / 5.0)
#define PPD__DP_C3 (3.0 / 10.0)
#define PPD__DP_C4 (4.0 / 5.0)
#define PPD__DP_C5 (8.0 / 9.0)

PPD_API void ppd_ode_dense(const ppd_ode_step *st, double t, double *y) {
    int i, n = st->n;
    double th = (st->h != 0.0) ? (t - st->t_old) / st->h : 0.0, th1 = 1.0 - th;
    const double *c = st->cont;
    for (i = 0; i < n; i++)
        y[i] = c[i] + th * (c[n + i] + th1 * (c[2 * n + i] + th * (c[3 * n + i] + th1 * c[4 * n + i])));
}

/* RMS error norm of the embedded estimate, scaled by atol + rtol max(|y|, |ynew|). */
static double ppd__ode_norm(int n, const double *e, const double *y0, const double *y1,
                            double rtol, double atol) {
    double s = 0.0;
    int i;
    for (i = 0; i < n; i++) {
        double sc = atol + rtol * PPD__MAX(fabs(y0[i]), fabs(y1[i]));
        double r = e[i] / sc;
        s += r * r;
    }
    return sqrt(s / (double)n);
}

/* Illinois regula falsi, the bracket update: c (f(c) = fc) replaces b when
   c_like_b (same sign as fb), else a; an end kept twice in a row has its f
   halved (Dowell & Jarratt 1971). side: 0 before the first update. Shared
   by the ODE event locator and >>line's thermal balance. */
static void ppd__illinois_keep(double *a, double *fa, double *b, double *fb, double c, double fc, int c_like_b,
                               int *side) {
    if (c_like_b) {
        *b = c; *fb = fc;
        if (*side == -1) *fa *= 0.5;
        *side = -1;
    } else {
        *a = c; *fa = fc;
        if (*side == 1) *fb *= 0.5;
        *side = 1;
    }
}

static int ppd__ode_finite(int n, const double *v) {
    int i;
    for (i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* Long by design (~220 lines): one Dormand-Prince 5(4) step loop whose
   Butcher tableau, PI step-size controller, event bracketing and dense
   output share the stage vectors and the controller state; split apart they
   would pass a dozen arrays and scalars through every call, as the
   reference codes (Hairer's DOPRI5) also keep them in one routine. */
PPD_API ppd_status ppd_ode_integrate(const ppd_ode_desc *d, double t0, double t1, double *y,
                                     double *work, size_t nwork, ppd_ode_stats *stats,
                                     ppd_err *err) {
    static const double a21 = 1.0 / 5.0;
    static const double a31 = 3.0 / 40.0, a32 = 9.0 / 40.0;
    static const double a41 = 44.0 / 45.0, a42 = -56.0 / 15.0, a43 = 32.0 / 9.0;
    static const double a51 = 19372.0 / 6561.0, a52 = -25360.0 / 2187.0, a53 = 64448.0 / 6561.0,
                        a54 = -212.0 / 729.0;
    static const double a61 = 9017.0 / 3168.0, a62 = -355.0 / 33.0, a63 = 46732.0 / 5247.0,
                        a64 = 49.0 / 176.0, a65 = -5103.0 / 18656.0;
    static const double a71 = 35.0 / 384.0, a73 = 500.0 / 1113.0, a74 = 125.0 / 192.0,
                        a75 = -2187.0 / 6784.0, a76 = 11.0 / 84.0;
    static const double e1 = 71.0 / 57600.0, e3 = -71.0 / 16695.0, e4 = 71.0 / 1920.0,
                        e5 = -17253.0 / 339200.0, e6 = 22.0 / 525.0, e7 = -1.0 / 40.0;
    static const double d1 = -12715105075.0 / 11282082432.0, d3 = 87487479700.0 / 32700410799.0,
                        d4 = -10690763975.0 / 1880347072.0, d5 = 701980252875.0 / 199316789632.0,
                        d6 = -1453857185.0 / 822651844.0, d7 = 69997945.0 / 29380423.0;
    ppd_ode_stats st;
    int n, i, fixed, last_rejected = 0, bad_evals = 0;
    double rtol, atol, hmin, hmax, safety, fmin, fmax, span, dir, t, h, g_old = 0.0;
    double *k1, *k2, *k3, *k4, *k5, *k6, *k7, *yt, *yn, *cont, *ye;
    long max_steps;
    ppd_ode_step step;

    memset(&st, 0, sizeof st);
    st.t = t0;
    if (stats) *stats = st;
    if (!d || !d->f || d->n < 1 || !y)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_ode_integrate: need desc with n >= 1, f and y");
    n = d->n;
    if (!work || nwork < PPD_ODE_WORK(n))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "ppd_ode_integrate: work has %lu doubles, need PPD_ODE_WORK(%d) = %lu",
                           (unsigned long)nwork, n, (unsigned long)PPD_ODE_WORK(n));
    if (!isfinite(t0) || !isfinite(t1) || !ppd__ode_finite(n, y))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_ode_integrate: non-finite t0, t1 or y0");
    rtol = d->rtol > 0 ? d->rtol : 1e-8;
    atol = d->atol > 0 ? d->atol : 1e-10;
    span = fabs(t1 - t0);
    dir = (t1 >= t0) ? 1.0 : -1.0;
    hmin = d->hmin > 0 ? d->hmin : 1e-14 * PPD__MAX(span, fabs(t0));
    hmax = d->hmax > 0 ? d->hmax : span;
    safety = d->safety > 0 ? d->safety : 0.9;
    fmin = d->fac_min > 0 ? d->fac_min : 0.2;
    fmax = d->fac_max > 0 ? d->fac_max : 5.0;
    max_steps = d->max_steps > 0 ? d->max_steps : 1000000L;
    fixed = d->fixed_h > 0;
    k1 = work; k2 = k1 + n; k3 = k2 + n; k4 = k3 + n; k5 = k4 + n; k6 = k5 + n; k7 = k6 + n;
    yt = k7 + n; yn = yt + n; cont = yn + n; ye = cont + 5 * n;
    if (span == 0.0) { if (stats) *stats = st; return PPD_OK; }

    t = t0;
    st.n_eval++;
    if (d->f(d->user, t, y, k1) || !ppd__ode_finite(n, k1))
        return ppd_err_set(err, PPD_ERR_NOT_FINITE, "ppd_ode_integrate: f(t0, y0) failed or is not finite");
    if (d->event) g_old = d->event(d->user, t, y);

    /* first step: fixed, user, or Hairer's estimate from ||y||, ||f|| and ||f'||. */
    if (fixed) h = d->fixed_h;
    else if (d->h0 > 0) h = d->h0;
    else {
        double dn0 = 0, dn1 = 0, dn2 = 0, h0, h1;
        for (i = 0; i < n; i++) {
            double sc = atol + rtol * fabs(y[i]);
            dn0 += (y[i] / sc) * (y[i] / sc);
            dn1 += (k1[i] / sc) * (k1[i] / sc);
        }
        dn0 = sqrt(dn0 / n); dn1 = sqrt(dn1 / n);
        h0 = (dn0 < 1e-5 || dn1 < 1e-5) ? 1e-6 : 0.01 * dn0 / dn1;
        h0 = PPD__MIN(h0, hmax);
        for (i = 0; i < n; i++) yt[i] = y[i] + dir * h0 * k1[i];
        st.n_eval++;
        if (d->f(d->user, t + dir * h0, yt, k2) || !ppd__ode_finite(n, k2)) h1 = h0 * 1e-3;
        else {
            for (i = 0; i < n; i++) {
                double sc = atol + rtol * fabs(y[i]);
                double v = (k2[i] - k1[i]) / sc;
                dn2 += v * v;
            }
            dn2 = sqrt(dn2 / n) / h0;
            if (PPD__MAX(dn1, dn2) <= 1e-15) h1 = PPD__MAX(1e-6, h0 * 1e-3);
            else h1 = pow(0.01 / PPD__MAX(dn1, dn2), 0.2);
        }
        h = PPD__MIN(100.0 * h0, h1);
    }
    h = PPD__MIN(h, hmax);
    h = PPD__MAX(h, hmin);

    for (;;) {
        double tn, en, hs;
        int fail = 0, last = 0;
        if (st.n_steps >= max_steps) {
            st.t = t;
            if (stats) *stats = st;
            return ppd_err_set(err, PPD_ERR_MAX_STEPS, "ppd_ode_integrate: %ld steps reached at t = %.17g",
                               max_steps, t);
        }
        if (fabs(t1 - t) <= h * (1.0 + 1e-12)) { h = fabs(t1 - t); last = 1; }
        hs = dir * h;
        st.n_steps++;
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * a21 * k1[i];
        fail |= d->f(d->user, t + PPD__DP_C2 * hs, yt, k2);
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * (a31 * k1[i] + a32 * k2[i]);
        fail |= d->f(d->user, t + PPD__DP_C3 * hs, yt, k3);
        for (i = 0; i < n; i++) yt[i] = y[i] + hs * (a41 * k1[i] + a42 * k2[i] + a43 * k3[i]);
        fail |= d->f(d->user, t + PPD__DP_C4 * hs, yt, k4);
        for (i = 0; i < n; i++)
            yt[i] = y[i] + hs * (a51 * k1[i] + a52 * k2[i] + a53 * k3[i] + a54 * k4[i]);
        fail |= d->f(d->user, t + PPD__DP_C5 * hs, yt, k5);
        for (i = 0; i < n; i++)
            yt[i] = y[i] + hs * (a61 * k1[i] + a62 * k2[i] + a63 * k3[i] + a64 * k4[i] + a65 * k5[i]);
        fail |= d->f(d->user, t + hs, yt, k6);
        for (i = 0; i < n; i++)
            yn[i] = y[i] + hs * (a71 * k1[i] + a73 * k3[i] + a74 * k4[i] + a75 * k5[i] + a76 * k6[i]);
        tn = last ? t1 : t + hs;
        fail |= d->f(d->user, tn, yn, k7);
        st.n_eval += 6;
        if (!fail && !ppd__ode_finite(n, yn)) fail = 1;
        if (!fail && !ppd__ode_finite(n, k7)) fail = 1;
        if (fail) {
            /* f refused or overflowed: shrink hard; give up below hmin. */
            st.n_reject++;
            bad_evals++;
            h *= 0.25;
            last_rejected = 1;
            if (h < hmin || bad_evals > 60) {
                st.t = t;
                if (stats) *stats = st;
                return ppd_err_set(err, PPD_ERR_NOT_FINITE,
                                   "ppd_ode_integrate: f failed or not finite near t = %.17g", t);
            }
            continue;
        }
        if (fixed) en = 0.0;
        else {
            for (i = 0; i < n; i++)
                yt[i] = hs * (e1 * k1[i] + e3 * k3[i] + e4 * k4[i] + e5 * k5[i] + e6 * k6[i] + e7 * k7[i]);
            en = ppd__ode_norm(n, yt, y, yn, rtol, atol);
        }
        if (en <= 1.0) {
            int stop = 0;
            double fac;
            bad_evals = 0;
            st.n_accept++;
            if (en > st.err_max) st.err_max = en;
            /* dense output coefficients for this step */
            if (d->event || d->on_step) {
                for (i = 0; i < n; i++) {
                    double ydiff = yn[i] - y[i], bspl = hs * k1[i] - ydiff;
                    cont[i] = y[i];
                    cont[n + i] = ydiff;
                    cont[2 * n + i] = bspl;
                    cont[3 * n + i] = ydiff - hs * k7[i] - bspl;
                    cont[4 * n + i] = hs * (d1 * k1[i] + d3 * k3[i] + d4 * k4[i] + d5 * k5[i] + d6 * k6[i] +
                                            d7 * k7[i]);
                }
                step.n = n; step.t_old = t; step.t_new = tn; step.h = hs;
                step.y_old = y; step.y_new = yn; step.cont = cont;
            }
            if (d->event) {
                double g_new = d->event(d->user, tn, yn);
                if ((g_old < 0 && g_new >= 0) || (g_old > 0 && g_new <= 0)) {
                    /* Illinois regula falsi on the dense output */
                    double ta = t, tb = tn, ga = g_old, gb = g_new, tc = tn;
                    double etol = d->event_tol > 0 ? d->event_tol : 1e-12 * (1.0 + fabs(tn));
                    int side = 0, it;
                    for (it = 0; it < 200 && fabs(tb - ta) > etol; it++) {
                        double gc;
                        tc = (gb - ga) != 0.0 ? tb - gb * (tb - ta) / (gb - ga) : 0.5 * (ta + tb);
                        if (!((tc - ta) * (tc - tb) <= 0)) tc = 0.5 * (ta + tb);
                        ppd_ode_dense(&step, tc, ye);
                        gc = d->event(d->user, tc, ye);
                        if (gc == 0.0) { ta = tb = tc; break; }
                        ppd__illinois_keep(&ta, &ga, &tb, &gb, tc, gc, (gc < 0) == (gb < 0), &side);
                    }
                    tc = (ta == tb) ? ta : ((fabs(ga) < fabs(gb)) ? ta : tb);
                    ppd_ode_dense(&step, tc, y);
                    st.t = tc;
                    st.h_last = hs;
                    st.stopped = 1;
                    if (stats) *stats = st;
                    return PPD_OK;
                }
                g_old = g_new;
            }
            if (d->on_step && d->on_step(d->user, &step)) stop = 1;
            memcpy(y, yn, (size_t)n * sizeof *y);
            memcpy(k1, k7, (size_t)n * sizeof *k1);   /* FSAL */
            t = tn;
            st.h_last = hs;
            if (stop) { st.t = t; st.stopped = 2; if (stats) *stats = st; return PPD_OK; }
            if (last) { st.t = t; if (stats) *stats = st; return PPD_OK; }
            if (!fixed) {
                fac = (en > 0) ? safety * pow(en, -0.2) : fmax;
                fac = PPD__MIN(fac, last_rejected ? 1.0 : fmax);
                fac = PPD__MAX(fac, fmin);
                h = PPD__MIN(h * fac, hmax);
            }
            last_rejected = 0;
        } else {
            double fac = PPD__MAX(fmin, safety * pow(en, -0.2));
            st.n_reject++;
            last_rejected = 1;
            h *= PPD__MIN(fac, 1.0);
            if (h < hmin) {
                st.t = t;
                if (stats) *stats = st;
                return ppd_err_set(err, PPD_ERR_STEP_TOO_SMALL,
                                   "ppd_ode_integrate: step %.3g below hmin %.3g at t = %.17g", h, hmin, t);
            }
        }
    }
}

/* =========================================================================
   >>wind (implementation)
   Nested bracketed solves (docs/wind.md), with fast paths:
     ridge   u*(s): root of Q = d eps/du at fixed s (monotone in u on each side
             of u = ln k^2), safeguarded Newton;
     slow    S(k, lambda) = max_s eps(u*(s), s): log scan + Brent on P = d eps/ds
             along the ridge, or Brent in a bracket around a hint;
     k       Brent in ln k on g = eps0 - S (warm-started from the previous lambda);
     lambda  F = max_{s > s_A} eps(u_f*(s), s) - eps0; coarse log scan (or a
             bracket around desc->lambda_guess), then Brent in ln lambda;
     table   eps(u, s) = eps0 on the monotone branch for each s.
   ========================================================================= */
typedef struct ppd__wnd {
    double ct, st, z0, q, a, c2, w, w2;
    double k, k2, lk2, lam;
    long nev;
} ppd__wnd;

typedef struct ppd__wgeo { double s, R, z, r, bp, dlnbp, rp; } ppd__wgeo;

static void ppd__wind_geo(const ppd__wnd *W, double s, ppd__wgeo *g) {
    double qq;
    g->s = s;
    g->R = 1.0 + s * W->ct;
    g->z = W->z0 + s * W->st;
    g->r = sqrt(g->R * g->R + g->z * g->z);
    qq = 1.0 + W->q * (g->R - 1.0);
    g->bp = W->a / (g->R * qq);
    g->dlnbp = -(1.0 / g->R + W->q / qq) * W->ct;
    g->rp = (g->R * W->ct + g->z * W->st) / g->r;
}

/* eps, Q = d eps/du, dQ/du and P = d eps/ds at (u = ln rho, s). Any output may be NULL. */
static void ppd__wind_ev(ppd__wnd *W, const ppd__wgeo *g, double u, double *eps, double *Q,
                         double *dQ, double *P) {
    double rho = exp(u), M2 = W->k2 / rho, D = 1.0 - M2;
    double vp2 = W->k2 * g->bp * g->bp / (rho * rho);
    double A = W->w * (g->R * g->R - W->lam) / g->R;
    double Wv = (W->w != 0.0) ? A * M2 / D : 0.0;
    W->nev++;
    /* W^2/2 - w^2 R^2/2 written as v_phi^2/2 - w R v_phi: no cancellation at large R */
    if (eps) {
        /* v_phi from its closed form: w R + W cancels badly at large R */
        double vphi = (W->w != 0.0) ? W->w * (g->R * g->R - M2 * W->lam) / (g->R * D) : 0.0;
        *eps = 0.5 * vp2 + 0.5 * vphi * vphi - W->w * g->R * vphi + W->c2 * u - 1.0 / g->r;
    }
    if (Q) *Q = W->c2 - vp2 - ((W->w != 0.0) ? Wv * Wv / D : 0.0);
    if (dQ) {
        double D2 = D * D;
        *dQ = 2.0 * vp2 + ((W->w != 0.0) ? A * A * M2 * M2 * (2.0 + M2) / (D2 * D2) : 0.0);
    }
    if (P)
        *P = vp2 * g->dlnbp +
             ((W->w != 0.0) ? Wv * (M2 * W->w / D) * (1.0 + W->lam / (g->R * g->R)) * W->ct : 0.0) +
             g->rp / (g->r * g->r) - W->w2 * g->R * W->ct;
}

/* Safeguarded Newton (rtsafe) for an increasing or decreasing f on [lo, hi]
   with f(lo), f(hi) of opposite sign. mode 0: f = Q (ridge), mode 1: f = eps - eps0. */
static double ppd__wind_newton(ppd__wnd *W, const ppd__wgeo *g, int mode, double eps0, double lo,
                               double hi, double flo, double guess) {
    double x, fx, dfx, dxold, dx;
    int it;
    /* orient so that f(lo) < 0 */
    if (flo > 0) { double t = lo; lo = hi; hi = t; }
    x = (guess > PPD__MIN(lo, hi) && guess < PPD__MAX(lo, hi)) ? guess : 0.5 * (lo + hi);
    dxold = dx = fabs(hi - lo);
    for (it = 0; it < 200; it++) {
        double e, q, dq;
        if (mode == 0) { ppd__wind_ev(W, g, x, NULL, &q, &dq, NULL); fx = q; dfx = dq; }
        else { ppd__wind_ev(W, g, x, &e, &q, NULL, NULL); fx = e - eps0; dfx = q; }
        if (fx == 0.0) return x;
        if (fx < 0) lo = x; else hi = x;
        if (((x - hi) * dfx - fx) * ((x - lo) * dfx - fx) > 0.0 || fabs(2.0 * fx) > fabs(dxold * dfx) ||
            dfx == 0.0) {
            dxold = dx;
            dx = 0.5 * (hi - lo);
            x = lo + dx;
        } else {
            dxold = dx;
            dx = fx / dfx;
            x -= dx;
        }
        if (fabs(dx) < 1e-14 * (1.0 + fabs(x)) || fabs(hi - lo) < 1e-14 * (1.0 + fabs(x))) return x;
    }
    return x;
}

/* Ridge u*(s): side +1 sub-Alfvenic (u > ln k^2), -1 super-Alfvenic. Returns
   u*; *end = 1 if Q has no sign change (bracket end taken). With w = 0 the
   ridge is v_p = c: u* = ln(k b_p / c). */
static double ppd__wind_ridge(ppd__wnd *W, const ppd__wgeo *g, int side, double guess, int *end) {
    double u0, lo, hi, qlo, qhi, step;
    int it;
    if (end) *end = 0;
    u0 = log(W->k * g->bp / sqrt(W->c2));
    if (W->w == 0.0) return u0;
    if (side > 0) {
        lo = W->lk2 + 1e-12 * (1.0 + fabs(W->lk2));
        ppd__wind_ev(W, g, lo, NULL, &qlo, NULL, NULL);
        if (qlo >= 0) { if (end) *end = 1; return lo; }
        hi = PPD__MAX(u0, lo) + 0.25;
        if (guess > lo) hi = PPD__MAX(hi, guess + 0.05);
        step = 0.5;
        for (it = 0; it < 200; it++) {
            ppd__wind_ev(W, g, hi, NULL, &qhi, NULL, NULL);
            if (qhi > 0) break;
            lo = hi; qlo = qhi; hi += step; step *= 2.0;
        }
        return ppd__wind_newton(W, g, 0, 0.0, lo, hi, qlo, guess);
    }
    hi = W->lk2 - 1e-12 * (1.0 + fabs(W->lk2));
    ppd__wind_ev(W, g, hi, NULL, &qhi, NULL, NULL);
    if (qhi <= 0) { if (end) *end = 1; return hi; }
    lo = PPD__MIN(u0, hi) - 0.25;
    if (guess < hi) lo = PPD__MIN(lo, guess - 0.05);
    step = 0.5;
    for (it = 0; it < 400; it++) {
        ppd__wind_ev(W, g, lo, NULL, &qlo, NULL, NULL);
        if (qlo < 0) break;
        hi = lo; qhi = qlo; lo -= step; step *= 2.0;
    }
    return ppd__wind_newton(W, g, 0, 0.0, lo, hi, qlo, guess);
}

/* Ridge value h(s) = eps(u*(s), s) and its slope P there. */
typedef struct ppd__wrp { double s, u, h, P; } ppd__wrp;
static void ppd__wind_ridge_pt(ppd__wnd *W, double s, int side, double guess, ppd__wrp *o) {
    ppd__wgeo g;
    ppd__wind_geo(W, s, &g);
    o->s = s;
    o->u = ppd__wind_ridge(W, &g, side, guess, NULL);
    ppd__wind_ev(W, &g, o->u, &o->h, NULL, NULL, &o->P);
}

/* Brent's root finder (zeroin; Brent 1973, ch. 4) in reverse communication,
   so each caller keeps its own evaluation with its side effects (warm
   guesses, cached points): init with a bracket f(a), f(b) of opposite signs;
   then loop { if (ppd__brent_done(&z)) break; ppd__brent_step(&z); z.fb =
   f(z.b); }. z.b is the estimate at any time (after _done, the best end). */
typedef struct ppd__brent { double a, b, c, fa, fb, fc, d, e, tol, m, xtol; } ppd__brent;

static void ppd__brent_init(ppd__brent *z, double a, double fa, double b, double fb, double xtol) {
    z->a = a; z->fa = fa; z->b = b; z->fb = fb; z->c = a; z->fc = fa;
    z->d = z->e = b - a; z->xtol = xtol; z->tol = z->m = 0.0;
}

/* Keep the root bracketed by [b, c] with |f(b)| <= |f(c)|; 1 when converged. */
static int ppd__brent_done(ppd__brent *z) {
    if ((z->fb > 0 && z->fc > 0) || (z->fb < 0 && z->fc < 0)) { z->c = z->a; z->fc = z->fa; z->d = z->e = z->b - z->a; }
    if (fabs(z->fc) < fabs(z->fb)) { z->a = z->b; z->b = z->c; z->c = z->a; z->fa = z->fb; z->fb = z->fc; z->fc = z->fa; }
    z->tol = 2.0 * DBL_EPSILON * fabs(z->b) + 0.5 * z->xtol;
    z->m = 0.5 * (z->c - z->b);
    return fabs(z->m) <= z->tol || z->fb == 0.0;
}

/* Move z->b to the next point: inverse quadratic / secant step when it
   stays inside and shrinks fast enough, else bisection. */
static void ppd__brent_step(ppd__brent *z) {
    double tol = z->tol, m = z->m, p, qq, r, sx;
    if (fabs(z->e) >= tol && fabs(z->fa) > fabs(z->fb)) {
        sx = z->fb / z->fa;
        if (z->a == z->c) { p = 2.0 * m * sx; qq = 1.0 - sx; }
        else {
            double qa = z->fa / z->fc;
            r = z->fb / z->fc;
            p = sx * (2.0 * m * qa * (qa - r) - (z->b - z->a) * (r - 1.0));
            qq = (qa - 1.0) * (r - 1.0) * (sx - 1.0);
        }
        if (p > 0) qq = -qq; else p = -p;
        if (2.0 * p < PPD__MIN(3.0 * m * qq - fabs(tol * qq), fabs(z->e * qq))) { z->e = z->d; z->d = p / qq; }
        else { z->d = m; z->e = z->d; }
    } else { z->d = m; z->e = z->d; }
    z->a = z->b; z->fa = z->fb;
    z->b += (fabs(z->d) > tol) ? z->d : (m > 0 ? tol : -tol);
}

/* Brent root of P along the ridge on [a, b] (P(a) > 0 > P(b)); returns the point. */
static void ppd__wind_ridge_max(ppd__wnd *W, int side, ppd__wrp pa, ppd__wrp pb, double stol,
                                ppd__wrp *out) {
    ppd__brent z;
    double ua = pa.u, ub = pb.u;
    ppd__wrp cur = pb;
    int it;
    ppd__brent_init(&z, pa.s, pa.P, pb.s, pb.P, stol);
    for (it = 0; it < 100; it++) {
        if (ppd__brent_done(&z)) break;
        ppd__brent_step(&z);
        ppd__wind_ridge_pt(W, z.b, side, 0.5 * (ua + ub), &cur);
        z.fb = cur.P;
        ua = ub; ub = cur.u;
    }
    if (cur.s != z.b) ppd__wind_ridge_pt(W, z.b, side, ub, &cur);
    *out = cur;
}

/* Max of the ridge value over [s0, s1] (log-spaced scan in s - base, n points)
   refined where P changes sign. *interior = 0 if the max is at an end. */
static void ppd__wind_ridge_scan(ppd__wnd *W, int side, double s0, double s1, double base, int n,
                                 double stol, ppd__wrp *best, int *interior) {
    ppd__wrp prev, cur, bestp;
    int i;
    double l0 = log(s0 - base), l1 = log(s1 - base), guess = (side > 0) ? 0.0 : W->lk2 - 1.0;
    ppd__wind_ridge_pt(W, s0, side, guess, &prev);
    bestp = prev;
    for (i = 1; i < n; i++) {
        double s = (i == n - 1) ? s1 : base + exp(l0 + (l1 - l0) * i / (n - 1));
        ppd__wind_ridge_pt(W, s, side, prev.u, &cur);
        if (prev.P > 0 && cur.P <= 0) {      /* a local maximum in between: refine it */
            ppd__wrp m;
            ppd__wind_ridge_max(W, side, prev, cur, stol * (1.0 + prev.s), &m);
            if (m.h > bestp.h) bestp = m;
        }
        if (cur.h > bestp.h) bestp = cur;
        prev = cur;
    }
    *best = bestp;
    *interior = (bestp.s > s0 && bestp.s < s1 && fabs(bestp.P) < 1e-6 * (1.0 + fabs(bestp.h))) ? 1 : 0;
}

/* The base-state Jacobi constant eps0 (rho = 1 at s = 0). */
static double ppd__wind_eps0(ppd__wnd *W) {
    ppd__wgeo g;
    double e;
    ppd__wind_geo(W, 0.0, &g);
    ppd__wind_ev(W, &g, 0.0, &e, NULL, NULL, NULL);
    return e;
}

static void ppd__wind_setk(ppd__wnd *W, double k) { W->k = k; W->k2 = k * k; W->lk2 = 2.0 * log(k); }

/* Slow-point S for the current (k, lambda): hint > 0 tries a local bracket first. */
static int ppd__wind_slow(ppd__wnd *W, double s_end, double hint, int nscan, ppd__wrp *sp) {
    int interior = 0;
    if (hint > 0 && hint < s_end) {
        ppd__wrp a, b;
        double lo = hint * 0.8, hi = PPD__MIN(hint * 1.25, 0.5 * (hint + s_end));
        ppd__wind_ridge_pt(W, lo, 1, 0.0, &a);
        if (a.P > 0) {
            ppd__wind_ridge_pt(W, hi, 1, a.u, &b);
            if (b.P <= 0) { ppd__wind_ridge_max(W, 1, a, b, 1e-13 * (1.0 + hint), sp); return 1; }
        }
    }
    ppd__wind_ridge_scan(W, 1, 0.0, s_end, -1e-4, nscan, 1e-13, sp, &interior);
    return interior;
}

/* k_max: base at the slow speed, Q(u = 0, s = 0) = 0, by bisection in ln k. */
static double ppd__wind_kmax(ppd__wnd *W) {
    ppd__wgeo g;
    double lo = log(1e-12), hi = log(1.0 - 1e-12), q;
    int it;
    ppd__wind_geo(W, 0.0, &g);
    for (it = 0; it < 200 && hi - lo > 1e-14; it++) {
        double m = 0.5 * (lo + hi);
        ppd__wind_setk(W, exp(m));
        ppd__wind_ev(W, &g, 0.0, NULL, &q, NULL, NULL);
        if (q > 0) lo = m; else hi = m;
    }
    return exp(lo);
}

/* g(k) = eps0 - S(k); *interior as in ridge_scan. */
typedef struct ppd__wkst { double s_end, hint, lnk; int nscan; ppd__wrp sp; int interior; } ppd__wkst;
static double ppd__wind_gk(ppd__wnd *W, double lnk, ppd__wkst *ks) {
    ks->lnk = lnk;
    ppd__wind_setk(W, exp(lnk));
    ks->interior = ppd__wind_slow(W, ks->s_end, ks->hint, ks->nscan, &ks->sp);
    if (ks->interior) ks->hint = ks->sp.s;
    return ppd__wind_eps0(W) - ks->sp.h;
}

/* Solve g(k) = 0 for the current lambda. Returns 0 ok, 1 NO_SLOW. */
static int ppd__wind_solve_k(ppd__wnd *W, double s_end, double kguess, double sl_hint, double ktol,
                             ppd__wkst *ks, double *kout) {
    double kmax = ppd__wind_kmax(W), a, b, fa, fb;
    int it;
    ks->s_end = s_end;
    ks->nscan = 28;
    ks->hint = sl_hint;
    b = log(kmax * (1.0 - 1e-9));
    fb = ppd__wind_gk(W, b, ks);
    if (fb >= 0) { *kout = kmax; return 1; }
    /* bracket: from the guess (or kmax) downwards by factors */
    if (kguess > 0 && kguess < kmax) {
        double x = log(kguess), fx;
        fx = ppd__wind_gk(W, x, ks);
        if (fx < 0) { b = x; fb = fx; }
        else {
            a = x; fa = fx;
            /* tighten upper end near the guess */
            {
                double x2 = PPD__MIN(x + 0.05, b), f2 = ppd__wind_gk(W, x2, ks);
                if (f2 < 0) { b = x2; fb = f2; }
            }
            goto have_bracket;
        }
    }
    a = b; fa = fb;
    {
        double step = 0.1, xmin = log(1e-6 * kmax);
        for (it = 0; it < 60; it++) {
            double x = PPD__MAX(b - step, xmin);
            fa = ppd__wind_gk(W, x, ks);
            if (fa > 0) { a = x; break; }
            b = x; fb = fa;
            if (x <= xmin) { *kout = exp(x); return 1; }
            step *= 2.0;
        }
    }
    if (!(fa > 0)) { *kout = exp(b); return 1; }
have_bracket:
    /* Brent (zeroin) in ln k */
    {
        ppd__brent z;
        ppd__brent_init(&z, a, fa, b, fb, ktol);
        for (it = 0; it < 100; it++) {
            if (ppd__brent_done(&z)) break;
            ppd__brent_step(&z);
            z.fb = ppd__wind_gk(W, z.b, ks);
        }
        b = z.b;
    }
    /* final state at b; make sure ks->sp belongs to b */
    fb = ppd__wind_gk(W, b, ks);
    *kout = exp(b);
    if (!ks->interior) {
        /* the saddle must be interior: verify with a full scan */
        ks->hint = -1.0;
        fb = ppd__wind_gk(W, b, ks);
        if (!ks->interior) return 1;
    }
    return 0;
}

/* Lambda-level evaluation: k(lambda), A reachability and F(lambda).
   code: 0 ok (F valid), 1 NO_SLOW, 2 NO_A. Hints (<= 0: none) are the slow and
   fast point positions of a nearby lambda; they only shorten the searches. */
typedef struct ppd__wlam {
    double lam, k, F, eps0, epsA, s_A;
    ppd__wrp sl, fm;
    int code, fm_interior;
} ppd__wlam;

static void ppd__wind_at_lambda(ppd__wnd *W, double lam, double kguess, double sl_hint, double fm_hint,
                                double ktol, double s_far, ppd__wlam *o) {
    ppd__wkst ks;
    double k, R_A = sqrt(lam), s0;
    memset(o, 0, sizeof *o);
    W->lam = lam;
    o->lam = lam;
    o->s_A = (R_A - 1.0) / W->ct;
    if (ppd__wind_solve_k(W, 0.999 * o->s_A, kguess, sl_hint, ktol, &ks, &k)) {
        o->code = 1; o->k = k; return;
    }
    ppd__wind_setk(W, k);
    o->k = k;
    o->sl = ks.sp;
    o->eps0 = ppd__wind_eps0(W);
    {   /* eps_A' at (rho = k^2, s_A) without the W^2 term */
        ppd__wgeo g;
        double vp2;
        ppd__wind_geo(W, o->s_A, &g);
        vp2 = g.bp * g.bp / W->k2;
        o->epsA = 0.5 * vp2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
    }
    if (!(o->eps0 > o->epsA)) { o->code = 2; return; }
    s0 = o->s_A * (1.0 + 1e-6) + 1e-9;
    o->fm_interior = 0;
    if (fm_hint > 1.2 * s0 && fm_hint < s_far) {
        ppd__wrp a, b;
        ppd__wind_ridge_pt(W, PPD__MAX(s0, fm_hint / 1.5), -1, W->lk2 - 1.0, &a);
        if (a.P > 0) {
            ppd__wind_ridge_pt(W, PPD__MIN(s_far, fm_hint * 1.5), -1, a.u, &b);
            if (b.P <= 0) {
                ppd__wind_ridge_max(W, -1, a, b, 1e-10 * fm_hint, &o->fm);
                o->fm_interior = 1;
            }
        }
    }
    if (!o->fm_interior)
        ppd__wind_ridge_scan(W, -1, s0, s_far, o->s_A, 30, 1e-10, &o->fm, &o->fm_interior);
    o->F = o->fm.h - o->eps0;
}

/* Newton polish of the critical points from a nearby lambda's solution
   (the fast path of the lambda iteration; every failure falls back to the
   bracketed searches above). Forward-difference Jacobians, damped steps. */
static int ppd__wind_lsolve(int n, double *A, double *b) {
    int i, j, c;
    for (c = 0; c < n; c++) {
        int piv = c;
        double mx = fabs(A[c * n + c]);
        for (i = c + 1; i < n; i++) if (fabs(A[i * n + c]) > mx) { mx = fabs(A[i * n + c]); piv = i; }
        if (!(mx > 0.0)) return 0;
        if (piv != c) {
            for (j = 0; j < n; j++) { double t = A[c * n + j]; A[c * n + j] = A[piv * n + j]; A[piv * n + j] = t; }
            { double t = b[c]; b[c] = b[piv]; b[piv] = t; }
        }
        for (i = c + 1; i < n; i++) {
            double f = A[i * n + c] / A[c * n + c];
            for (j = c; j < n; j++) A[i * n + j] -= f * A[c * n + j];
            b[i] -= f * b[c];
        }
    }
    for (i = n - 1; i >= 0; i--) {
        double acc = b[i];
        for (j = i + 1; j < n; j++) acc -= A[i * n + j] * b[j];
        b[i] = acc / A[i * n + i];
    }
    return 1;
}

/* slow system at v = (u, ln s, ln k): (Q, s P, eps - eps0(k)) / c^2; fast
   system at v = (u, ln s): (Q, s P) / c^2 with k fixed */
static void ppd__wind_crit_res(ppd__wnd *W, int slow, const double *v, double *r, ppd__wrp *pt) {
    ppd__wgeo g;
    double e, Q, P, sx = exp(v[1]);
    if (slow) ppd__wind_setk(W, exp(v[2]));
    ppd__wind_geo(W, sx, &g);
    ppd__wind_ev(W, &g, v[0], &e, &Q, NULL, &P);
    r[0] = Q / W->c2;
    r[1] = sx * P / W->c2;
    if (slow) r[2] = (e - ppd__wind_eps0(W)) / W->c2;
    if (pt) { pt->s = sx; pt->u = v[0]; pt->h = e; pt->P = P; }
}

static int ppd__wind_crit_newton(ppd__wnd *W, int slow, double s_lo, double s_hi, double *v, ppd__wrp *pt) {
    int n = slow ? 3 : 2, it, i, j, conv = 0;
    double r[3], rn, J[9], dv[3];
    ppd__wind_crit_res(W, slow, v, r, NULL);
    rn = fabs(r[0]) + fabs(r[1]) + (slow ? fabs(r[2]) : 0.0);
    for (it = 0; it < 30; it++) {
        double mx = 0.0, sc = 1.0;
        int ls;
        for (j = 0; j < n; j++) {
            double vh[3], rh[3], h = 1e-7;
            for (i = 0; i < n; i++) vh[i] = v[i];
            vh[j] += h;
            ppd__wind_crit_res(W, slow, vh, rh, NULL);
            for (i = 0; i < n; i++) J[i * n + j] = (rh[i] - r[i]) / h;
        }
        for (i = 0; i < n; i++) dv[i] = -r[i];
        if (!ppd__wind_lsolve(n, J, dv)) return 0;
        for (i = 0; i < n; i++) if (fabs(dv[i]) > mx) mx = fabs(dv[i]);
        if (!(mx == mx)) return 0;
        if (mx > 0.3) sc = 0.3 / mx;
        for (ls = 0; ls < 8; ls++) {
            double vt[3] = { 0.0, 0.0, 0.0 }, rt[3], rnt;   /* n is 2 or 3; init quiets cppcheck */
            for (i = 0; i < n; i++) vt[i] = v[i] + sc * dv[i];
            ppd__wind_crit_res(W, slow, vt, rt, NULL);
            rnt = fabs(rt[0]) + fabs(rt[1]) + (slow ? fabs(rt[2]) : 0.0);
            if (rnt < rn || rnt < 1e-13) {
                for (i = 0; i < n; i++) { v[i] = vt[i]; r[i] = rt[i]; }
                rn = rnt;
                break;
            }
            sc *= 0.5;
        }
        if (ls == 8) {
            if (rn < 1e-10) { conv = 1; break; }   /* at the rounding floor already */
            return 0;
        }
        if (mx * sc < 1e-11 && rn < 1e-9) { conv = 1; break; }
    }
    if (!conv) return 0;
    ppd__wind_crit_res(W, slow, v, r, pt);
    /* domain: the right side of rho = k^2 and of the Alfven point */
    if (slow ? !(v[0] > W->lk2 + 1e-9) : !(v[0] < W->lk2 - 1e-9)) return 0;
    if (!(pt->s > s_lo && pt->s < s_hi)) return 0;
    {   /* a maximum of the ridge value, not a minimum */
        ppd__wrp a, b;
        double f = slow ? 1.03 : 1.1;
        ppd__wind_ridge_pt(W, pt->s / f, slow ? 1 : -1, v[0], &a);
        ppd__wind_ridge_pt(W, pt->s * f, slow ? 1 : -1, v[0], &b);
        if (!(a.P > 0 && b.P < 0 && a.h <= pt->h && b.h <= pt->h)) return 0;
    }
    return 1;
}

/* The base (rho = 1, s = 0) must lie on the subsonic side of the slow ridge. */
static int ppd__wind_base_subsonic(ppd__wnd *W) {
    ppd__wgeo g;
    double q;
    ppd__wind_geo(W, 0.0, &g);
    ppd__wind_ev(W, &g, 0.0, NULL, &q, NULL, NULL);
    return q > 0;
}

/* at_lambda via Newton from prev (feasible, lambda nearby). Returns 1 if
   o is valid, 0 to fall back to the bracketed path. */
static int ppd__wind_at_lambda_nt(ppd__wnd *W, double lam, const ppd__wlam *prev, double s_far, ppd__wlam *o) {
    double v[3], vf[2], s_A = (sqrt(lam) - 1.0) / W->ct;
    if (!prev || prev->code != 0 || !prev->fm_interior || !(prev->sl.s > 0)) return 0;
    if (!(fabs(log(lam / prev->lam)) <= 0.3)) return 0;      /* only a nearby lambda is a safe start */
    memset(o, 0, sizeof *o);
    W->lam = lam;
    o->lam = lam;
    o->s_A = s_A;
    v[0] = prev->sl.u; v[1] = log(prev->sl.s); v[2] = log(prev->k);
    if (!ppd__wind_crit_newton(W, 1, 0.0, 0.999 * s_A, v, &o->sl)) return 0;
    ppd__wind_setk(W, exp(v[2]));
    o->k = W->k;
    if (!ppd__wind_base_subsonic(W)) return 0;   /* k > k_max: a saddle the base never reaches */
    o->eps0 = ppd__wind_eps0(W);
    {
        ppd__wgeo g;
        ppd__wind_geo(W, s_A, &g);
        o->epsA = 0.5 * g.bp * g.bp / W->k2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
    }
    if (!(o->eps0 > o->epsA)) return 0;
    vf[0] = prev->fm.u + (W->lk2 - 2.0 * log(prev->k)); vf[1] = log(prev->fm.s);
    if (!ppd__wind_crit_newton(W, 0, s_A * (1.0 + 1e-6), s_far, vf, &o->fm)) return 0;
    o->fm_interior = 1;
    o->F = o->fm.h - o->eps0;
    return 1;
}

/* "low" side of the lambda search: infeasible or folding back (F > 0). */
static int ppd__wind_low(const ppd__wlam *o) { return o->code != 0 || o->F > 0; }

/* Bracket and solve F(lambda) = 0. Returns 0 ok (best filled), or a failure
   code: 1 all NO_SLOW, 2 all NO_SLOW/NO_A, 3 no bracket, 4 lost feasibility. */
static int ppd__wind_lambda_search(ppd__wnd *W, double lmax, double lguess, const ppd_wind_warm *warm,
                                   double rtol, double s_far, int use_hints, ppd__wlam *best, int counts[4]) {
    ppd__wlam lo, hi, cur, last;
    double lam, f = 1.5, fgrow = 1.5, lmin = 1.02, kprev = -1.0, slh = -1.0, fmh = -1.0;
    int it, found = 0, n = 0, have_last = 0;
    memset(&last, 0, sizeof last);
    counts[0] = counts[1] = counts[2] = counts[3] = 0;
    lam = (lguess > lmin && lguess < lmax) ? lguess : PPD__MIN(4.0, lmax);
    if (use_hints) { f = 1.3; fgrow = 1.25; }
    if (use_hints && warm && warm->lambda > lmin && warm->lambda < lmax && warm->k > 0 && warm->s_slow > 0 &&
        warm->rho_slow > 0 && warm->s_fast > 0 && warm->rho_fast > 0) {
        /* seed the Newton path; small steps keep it usable while bracketing */
        last.lam = warm->lambda; last.k = warm->k;
        last.sl.s = warm->s_slow; last.sl.u = log(warm->rho_slow);
        last.fm.s = warm->s_fast; last.fm.u = log(warm->rho_fast);
        last.code = 0; last.fm_interior = 1;
        have_last = 1;
        lam = warm->lambda;
        f = 1.06; fgrow = 1.3;
    } else if (lguess > lmin && lguess < lmax) { f = 1.06; fgrow = 1.6; }
    memset(&lo, 0, sizeof lo);
    memset(&hi, 0, sizeof hi);
#define PPD__WIND_EVAL(L)                                                                          \
    do {                                                                                           \
        if (!(use_hints && have_last && ppd__wind_at_lambda_nt(W, (L), &last, s_far, &cur)))        \
            ppd__wind_at_lambda(W, (L), kprev, use_hints ? slh : -1.0, use_hints ? fmh : -1.0, 1e-10, \
                                s_far, &cur);                                                      \
        n++;                                                                                       \
        counts[cur.code == 1 ? 0 : cur.code == 2 ? 1 : cur.F > 0 ? 2 : 3]++;                       \
        if (cur.code == 0) {                                                                       \
            kprev = cur.k; slh = cur.sl.s; fmh = cur.fm_interior ? cur.fm.s : -1.0;                \
            if (cur.fm_interior) { last = cur; have_last = 1; }                                    \
        }                                                                                          \
    } while (0)
    PPD__WIND_EVAL(lam);
    if (ppd__wind_low(&cur)) {
        /* step up with growing factors */
        lo = cur;
        for (it = 0; it < 60 && lam < lmax; it++) {
            lam = PPD__MIN(lmax, lam * f);
            f = PPD__MIN(f * fgrow, 4.0);
            PPD__WIND_EVAL(lam);
            if (!ppd__wind_low(&cur)) { hi = cur; found = 1; break; }
            lo = cur;
        }
    } else {
        hi = cur;
        for (it = 0; it < 60 && lam > lmin; it++) {
            lam = PPD__MAX(lmin, lam / f);
            f = PPD__MIN(f * fgrow, 4.0);
            PPD__WIND_EVAL(lam);
            if (ppd__wind_low(&cur)) { lo = cur; found = 1; break; }
            hi = cur;
        }
    }
    if (!found) {
        if (counts[0] == n) return 1;
        if (counts[0] + counts[1] == n) return 2;
        return 3;
    }
    {   /* Brent in ln lambda on F_eff (infeasible counts as F = +1) */
        ppd__brent z;
        *best = hi;
        ppd__brent_init(&z, log(lo.lam), (lo.code == 0) ? lo.F : 1.0, log(hi.lam), hi.F, rtol);
        for (it = 0; it < 100; it++) {
            if (ppd__brent_done(&z)) break;
            if (best->code == 0 && fabs(best->F) <= 1e-15 * (1.0 + W->w2 * best->lam)) break;   /* rounding floor */
            ppd__brent_step(&z);
            if (!(use_hints && have_last && ppd__wind_at_lambda_nt(W, exp(z.b), &last, s_far, &cur)))
                ppd__wind_at_lambda(W, exp(z.b), best->k, use_hints ? best->sl.s : -1.0,
                                    use_hints && best->fm_interior ? best->fm.s : -1.0, 0.01 * rtol, s_far, &cur);
            if (cur.code == 0 && cur.fm_interior) { last = cur; have_last = 1; }
            z.fb = (cur.code == 0) ? cur.F : 1.0;
            if (cur.code == 0 && (fabs(cur.F) <= fabs(best->F) || it == 0)) *best = cur;
        }
    }
#undef PPD__WIND_EVAL
    return (best->code == 0) ? 0 : 4;
}

/* Contour point: the root of eps(u, s) = eps0 on branch br (0: subsonic,
   1: slow..Alfven, 2: Alfven..fast, 3: beyond the fast point; without
   rotation 0/1 = below/above the sonic point). *rg carries the ridge guess. */
static int ppd__wind_contour(ppd__wnd *W, const ppd__wgeo *g, int br, double eps0, double guess,
                             double *rg, double *u, double *qp) {
    int side = (br <= 1) ? 1 : -1, it;
    double us, hs, lo, hi, flo, e, step;
    if (guess == guess) {
        /* fast path: plain Newton from the predicted value; accepted only if it
           converges on the right branch (sign of Q and side of rho = k^2 pick
           the monotone branch, so the root is then the unique one) */
        double x = guess, q = 0.0, pp = 0.0;
        int conv = 0;
        for (it = 0; it < 8; it++) {
            double dx;
            ppd__wind_ev(W, g, x, &e, &q, NULL, &pp);
            if (!(q != 0.0)) break;
            dx = (e - eps0) / q;
            if (!(fabs(dx) < 0.25)) break;
            x -= dx;
            /* |dx| tiny: q and P at the previous iterate are those of the root */
            if (fabs(dx) < 1e-13 * (1.0 + fabs(x))) { conv = 1; break; }
        }
        if (conv) {
            int okb;
            qp[0] = q; qp[1] = pp;
            if (W->w == 0.0) okb = (br == 0) ? q > 0 : q < 0;
            else if (br == 0) okb = q > 0 && x > W->lk2;
            else if (br == 1) okb = q < 0 && x > W->lk2;
            else if (br == 2) okb = q > 0 && x < W->lk2;
            else okb = q < 0 && x < W->lk2;
            if (okb && fabs(q) > 1e-6 * W->c2) { *u = x; return 0; }
        }
    }
    qp[0] = qp[1] = NAN;
    us = ppd__wind_ridge(W, g, side, *rg, NULL);
    *rg = us;
    ppd__wind_ev(W, g, us, &hs, NULL, NULL, NULL);
    if (hs >= eps0) { *u = us; return 0; }        /* at the saddle (rounding) */
    if (W->w == 0.0 || br == 0 || br == 3) {
        double dir = (br == 0) ? 1.0 : -1.0;
        lo = us; flo = hs - eps0;
        step = 0.25;
        hi = us + dir * step;
        if (guess == guess && (guess - us) * dir > 0) hi = guess + dir * 0.01;
        for (it = 0; it < 400; it++) {
            ppd__wind_ev(W, g, hi, &e, NULL, NULL, NULL);
            if (e > eps0) break;
            lo = hi; flo = e - eps0; hi += dir * step; step *= 2.0;
        }
        if (!(e > eps0)) return 1;
        *u = ppd__wind_newton(W, g, 1, eps0, lo, hi, flo, guess);
        return 0;
    }
    lo = (br == 1) ? W->lk2 + 1e-12 * (1.0 + fabs(W->lk2)) : W->lk2 - 1e-12 * (1.0 + fabs(W->lk2));
    ppd__wind_ev(W, g, lo, &e, NULL, NULL, NULL);
    if (!(e > eps0)) return 1;
    hi = us;
    *u = ppd__wind_newton(W, g, 1, eps0, hi, lo, hs - eps0, guess);
    return 0;
}

/* Fill the velocity fields at table index i from u (rho = e^u). */
static void ppd__wind_fill(ppd__wnd *W, ppd_wind_sol *sol, int i, const ppd__wgeo *g, double u,
                           double eps0) {
    double rho = exp(u), M2 = W->k2 / rho, D = 1.0 - M2, Wv;
    double vp = W->k * g->bp / rho;
    if (W->w == 0.0) Wv = 0.0;
    else if (fabs(D) > 1e-5) Wv = W->w * (g->R * g->R - W->lam) / g->R * M2 / D;
    else {
        double rest = 0.5 * vp * vp + W->c2 * u - 1.0 / g->r - 0.5 * W->w2 * g->R * g->R;
        Wv = -sqrt(PPD__MAX(0.0, 2.0 * (eps0 - rest)));
    }
    sol->s[i] = g->s; sol->R[i] = g->R; sol->z[i] = g->z;
    sol->rho[i] = rho; sol->lnrho_[i] = u;
    sol->vp[i] = vp;
    sol->vphi[i] = (W->w != 0.0 && fabs(D) > 1e-5) ? W->w * (g->R * g->R - M2 * W->lam) / (g->R * D)
                                                   : W->w * g->R + Wv;
    sol->bphi[i] = Wv * rho / W->k;
}

static int ppd__wind_cmpd(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

PPD_API void ppd_wind_sol_free(ppd_wind_sol *sol) {
    if (!sol) return;
    ppd_free(&sol->allocator, sol->s);   /* one block holds every array */
    memset(sol, 0, sizeof *sol);
}

static ppd_status ppd__wind_table(ppd__wnd *W, const ppd_wind_desc *desc, int ntab, double s_max,
                                  ppd_wind_sol *sol, ppd_err *err) {
    int n, i, j, m = 0;
    double *buf, ls0 = log(1e-5), ls1 = log(s_max), rg_s = 0.0, rg_f = W->lk2 - 1.0, ug = 0.0;
    double slopeA = 0.0, sA = sol->s_alfven;
    n = ntab + 4;
    buf = (double *)ppd_malloc(&desc->allocator, (size_t)n * 10 * sizeof(double));
    if (!buf) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "ppd_wind_solve: table of %d points", n);
    sol->allocator = desc->allocator;
    sol->s = buf; sol->R = buf + n; sol->z = buf + 2 * n; sol->rho = buf + 3 * n; sol->vp = buf + 4 * n;
    sol->vphi = buf + 5 * n; sol->bphi = buf + 6 * n; sol->lnrho_ = buf + 7 * n; sol->lns_ = buf + 8 * n;
    sol->dlnrho_ = buf + 9 * n;
    /* abscissae: 0, the log grid, the critical points (sorted, de-duplicated) */
    sol->s[m++] = 0.0;
    for (i = 0; i < ntab; i++) sol->s[m++] = exp(ls0 + (ls1 - ls0) * i / (ntab - 1));
    if (sol->s_slow > 0 && sol->s_slow < s_max) sol->s[m++] = sol->s_slow;
    if (sA > 0 && sA < s_max) sol->s[m++] = sA;
    if (sol->s_fast > 0 && sol->s_fast < s_max) sol->s[m++] = sol->s_fast;
    qsort(sol->s, (size_t)m, sizeof(double), ppd__wind_cmpd);
    for (i = 1, j = 1; i < m; i++)
        if (sol->s[i] > sol->s[j - 1] * (1.0 + 1e-12)) sol->s[j++] = sol->s[i];
    m = j;
    sol->n = m;
    if (W->w != 0.0 && sA > 0) {
        /* A-line slope d rho/ds = -sqrt(2) w cos(theta') k^2 / sqrt(eps0 - eps_A') */
        ppd__wgeo g;
        double epsA;
        ppd__wind_geo(W, sA, &g);
        epsA = 0.5 * g.bp * g.bp / W->k2 + W->c2 * W->lk2 - 1.0 / g.r - 0.5 * W->w2 * g.R * g.R;
        slopeA = -sqrt(2.0) * W->w * W->ct * W->k2 / sqrt(PPD__MAX(1e-300, sol->eps0 - epsA));
    }
    for (i = 0; i < m; i++) {
        ppd__wgeo g;
        double s = sol->s[i], u, qp[2];
        int br;
        qp[0] = qp[1] = NAN;
        ppd__wind_geo(W, s, &g);
        if (i == 0) u = 0.0;
        else if (s == sol->s_slow) u = log(sol->rho_slow);
        else if (s == sol->s_fast) u = log(sol->rho_fast);
        else if (W->w != 0.0 && fabs(s - sA) <= 1e-7 * sA) {
            double rho = W->k2 + slopeA * (s - sA);
            u = log(rho);
        } else {
            if (W->w == 0.0) br = (s < sol->s_slow) ? 0 : 1;
            else if (s < sol->s_slow) br = 0;
            else if (s < sA) br = 1;
            else if (sol->s_fast < 0 || s < sol->s_fast) br = 2;
            else br = 3;
            if (i >= 2 && sol->dlnrho_[i - 1] == sol->dlnrho_[i - 1])
                ug = sol->lnrho_[i - 1] + sol->dlnrho_[i - 1] * (log(s) - sol->lns_[i - 1]);
            if (ppd__wind_contour(W, &g, br, sol->eps0, ug, (br <= 1) ? &rg_s : &rg_f, &u, qp)) {
                ppd_wind_sol_free(sol);
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE,
                                   "ppd_wind_solve: no contour point at s = %.6g (branch %d; k = %.10g, "
                                   "lambda = %.10g)", s, br, W->k, W->lam);
            }
        }
        ug = u;
        ppd__wind_fill(W, sol, i, &g, u, sol->eps0);
        {   /* node slope d u / d ln s = -s P / Q from the ODE; NaN = use differences */
            double Q = qp[0], P = qp[1], D = 1.0 - W->k2 / exp(u);
            if (!(Q == Q)) ppd__wind_ev(W, &g, u, NULL, &Q, NULL, &P);
            sol->dlnrho_[i] = NAN;
            if (W->w != 0.0 && sA > 0 && fabs(s - sA) <= 1e-7 * sA) sol->dlnrho_[i] = s * slopeA / W->k2;
            else if (fabs(Q) > 1e-6 * (W->c2 + sol->vp[i] * sol->vp[i]) && (W->w == 0.0 || fabs(D) > 1e-4))
                sol->dlnrho_[i] = -s * P / Q;
        }
        sol->lns_[i] = (s > 0) ? log(s) : -HUGE_VAL;
        if (!isfinite(sol->rho[i]) || !isfinite(sol->vp[i]) || !isfinite(sol->vphi[i])) {
            ppd_wind_sol_free(sol);
            return ppd_err_set(err, PPD_ERR_NOT_FINITE, "ppd_wind_solve: non-finite state at s = %.6g", s);
        }
    }
    for (i = 1; i < m; i++) {
        /* near-critical nodes: slope from the non-uniform 3-point difference in ln s */
        if (sol->dlnrho_[i] == sol->dlnrho_[i]) continue;
        if (i + 1 < m && i > 1) {
            double h1 = sol->lns_[i] - sol->lns_[i - 1], h2 = sol->lns_[i + 1] - sol->lns_[i];
            double d1 = (sol->lnrho_[i] - sol->lnrho_[i - 1]) / h1, d2 = (sol->lnrho_[i + 1] - sol->lnrho_[i]) / h2;
            sol->dlnrho_[i] = (h2 * d1 + h1 * d2) / (h1 + h2);
        } else if (i + 1 < m) sol->dlnrho_[i] = (sol->lnrho_[i + 1] - sol->lnrho_[i]) / (sol->lns_[i + 1] - sol->lns_[i]);
        else sol->dlnrho_[i] = (sol->lnrho_[i] - sol->lnrho_[i - 1]) / (sol->lns_[i] - sol->lns_[i - 1]);
    }
    return PPD_OK;
}

/* Long (~130 lines): argument checks, the lambda search, the verification
   scans and the tabulation run in sequence on one solver state W; each
   stage is already its own function (ppd__wind_lambda_search, _ridge_scan,
   _table), what is left here is their order and the error mapping. */
PPD_API ppd_status ppd_wind_solve(const ppd_wind_desc *desc, ppd_wind_sol *sol, ppd_err *err) {
    ppd__wnd W;
    double th, z0, q, om, lmax, rtol, smax, s_far;
    int ntab;
    ppd_status st;
    if (sol) memset(sol, 0, sizeof *sol);
    if (!desc || !sol) return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: desc and sol required");
    th = desc->theta_deg;
    z0 = desc->z0 != 0.0 ? desc->z0 : 0.15;
    q = desc->q != 0.0 ? desc->q : 0.5;
    om = desc->no_rotation ? 0.0 : (desc->omega != 0.0 ? desc->omega : 1.0);
    lmax = desc->lambda_max != 0.0 ? desc->lambda_max : 1e3;
    rtol = desc->rtol != 0.0 ? desc->rtol : 1e-10;
    ntab = desc->n_table != 0 ? desc->n_table : 240;
    smax = desc->s_max != 0.0 ? desc->s_max : 1e4;
    if (!(th > 0.0 && th <= 90.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: theta_deg = %g, expected in (0, 90]", th);
    if (!(z0 >= 0.0 && z0 < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: z0 = %g, expected in [0, 10)", z0);
    if (!(q > 0.0 && q <= 1.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: q = %g, expected in (0, 1]", q);
    if (!(desc->va0 > 0.0 && desc->va0 < 1e3))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: va0 = %g, expected in (0, 1e3)", desc->va0);
    if (!(desc->cs > 0.0 && desc->cs < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: cs = %g, expected in (0, 10)", desc->cs);
    if (!(om >= 0.0 && om < 10.0))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: omega = %g, expected in (0, 10)", om);
    if (!(lmax > 1.05 && lmax < 1e8))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: lambda_max = %g, expected in (1.05, 1e8)", lmax);
    if (!(rtol >= 1e-14 && rtol <= 1e-3))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: rtol = %g, expected in [1e-14, 1e-3]", rtol);
    if (!(ntab >= 16 && ntab <= 1000000))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: n_table = %d, expected >= 16", ntab);
    if (!(smax >= 1.0 && smax <= 1e8))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_solve: s_max = %g, expected in [1, 1e8]", smax);
    memset(&W, 0, sizeof W);
    W.ct = cos(th * PPD__PI / 180.0);
    W.st = sin(th * PPD__PI / 180.0);
    if (th == 90.0) W.ct = 0.0;
    W.z0 = z0; W.q = q; W.a = desc->va0; W.c2 = desc->cs * desc->cs; W.w = om; W.w2 = om * om;
    s_far = PPD__MAX(1e5, 10.0 * smax);
    sol->ct_ = W.ct; sol->st_ = W.st;
    sol->theta_deg = th; sol->z0 = z0; sol->q = q; sol->va0 = desc->va0; sol->cs = desc->cs; sol->omega = om;

    if (om == 0.0) {
        ppd__wkst ks;
        double k;
        W.lam = 0.0;
        if (ppd__wind_solve_k(&W, s_far, -1.0, -1.0, 0.01 * rtol, &ks, &k))
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                               "no slow-point solution (NO_SLOW): no sonic point with a subsonic base "
                               "(theta' = %g deg, cs = %g, no rotation)", th, desc->cs);
        ppd__wind_setk(&W, k);
        sol->k = k; sol->lambda = 0.0; sol->eps0 = ppd__wind_eps0(&W);
        sol->s_slow = ks.sp.s; sol->rho_slow = exp(ks.sp.u);
        sol->s_alfven = -1.0; sol->s_fast = -1.0; sol->rho_fast = -1.0;
    } else {
        ppd__wlam best;
        int counts[4], rc, attempt;
        memset(&best, 0, sizeof best);
        if (W.ct <= 0.0)
            return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                               "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (vertical line, "
                               "theta' = 90 deg, never reaches R_A)", lmax);
        for (attempt = desc->bracketed_only ? 1 : 0; attempt < 2; attempt++) {
            double Rf, S_full, F_full;
            ppd__wrp chk;
            int inter;
            rc = ppd__wind_lambda_search(&W, lmax, desc->lambda_guess, desc->warm, rtol, s_far, attempt == 0, &best,
                                         counts);
            Rf = (rc == 0) ? 1.0 + best.fm.s * W.ct : 1.0;
            if (attempt == 0 && (rc != 0 || !best.fm_interior ||
                                 !(fabs(best.F) <= 1e-5 * (1.0 + fabs(best.eps0)) + 1e-12 * W.w2 * Rf * Rf)))
                continue;   /* anything odd: redo without hints or Newton */
            if (rc == 1)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "no slow-point solution (NO_SLOW) for any lambda tried in [1.02, %g] "
                                   "(theta' = %g, va0 = %g, cs = %g)", lmax, th, desc->va0, desc->cs);
            if (rc == 2)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "Alfven point unreachable (NO_A) for every lambda tried in [1.02, %g] "
                                   "(%d NO_SLOW, %d NO_A; theta' = %g, va0 = %g, cs = %g)", lmax, counts[0],
                                   counts[1], th, desc->va0, desc->cs);
            if (rc == 3)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (tried: %d NO_SLOW, "
                                   "%d NO_A, %d F>0, %d F<0; theta' = %g, va0 = %g, cs = %g)", lmax, counts[0],
                                   counts[1], counts[2], counts[3], th, desc->va0, desc->cs);
            if (rc == 4)
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE, "ppd_wind_solve: lambda iteration lost feasibility "
                                   "(theta' = %g, va0 = %g, cs = %g)", th, desc->va0, desc->cs);
            if (!best.fm_interior)
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (fast ridge max at "
                                   "the scan end; theta' = %g, va0 = %g, cs = %g)", lmax, th, desc->va0, desc->cs);
            if (!(fabs(best.F) <= 1e-5 * (1.0 + fabs(best.eps0)) + 1e-12 * W.w2 * Rf * Rf))
                return ppd_err_set(err, PPD_ERR_NO_SOLUTION,
                                   "NO_WIND: no fast-point bracket for lambda in [1.02, %g] (F jumps from "
                                   "infeasible to %.3g at lambda = %.6g: the flow never turns super-fast; "
                                   "theta' = %g, va0 = %g, cs = %g)", lmax, best.F, best.lam, th, desc->va0, desc->cs);
            /* verify the hinted maxima are global: full scans at the final (k, lambda) */
            W.lam = best.lam;
            ppd__wind_setk(&W, best.k);
            ppd__wind_ridge_scan(&W, 1, 0.0, 0.999 * best.s_A, -1e-4, 20, 1e-13, &chk, &inter);
            S_full = chk.h;
            ppd__wind_ridge_scan(&W, -1, best.s_A * (1.0 + 1e-6) + 1e-9, s_far, best.s_A, 20, 1e-10, &chk, &inter);
            F_full = chk.h - best.eps0;
            if (ppd__wind_base_subsonic(&W) && S_full <= best.sl.h + 1e-9 * (1.0 + fabs(S_full)) &&
                F_full <= best.F + 1e-9 * (1.0 + fabs(best.eps0)) + 1e-13 * W.w2 * Rf * Rf)
                break;
            if (attempt == 1)
                return ppd_err_set(err, PPD_ERR_NO_CONVERGE,
                                   "ppd_wind_solve: critical points not global maxima (theta' = %g, va0 = %g, cs = %g)",
                                   th, desc->va0, desc->cs);
        }
        ppd__wind_setk(&W, best.k);
        W.lam = best.lam;
        sol->fast_residual = best.F;
        sol->k = best.k; sol->lambda = best.lam; sol->eps0 = best.eps0;
        sol->s_slow = best.sl.s; sol->rho_slow = exp(best.sl.u);
        sol->s_alfven = best.s_A;
        sol->s_fast = best.fm.s; sol->rho_fast = exp(best.fm.u);
    }
    sol->vp0 = sol->k * W.a;
    st = ppd__wind_table(&W, desc, ntab, smax, sol, err);
    if (st != PPD_OK) {                 /* the message names k and lambda */
        memset(sol, 0, sizeof *sol);
        return st;
    }
    sol->n_eps_evals = W.nev;
    return PPD_OK;
}

static void ppd__wind_from_sol(const ppd_wind_sol *sol, ppd__wnd *W) {
    memset(W, 0, sizeof *W);
    W->ct = sol->ct_;
    W->st = sol->st_;
    W->z0 = sol->z0; W->q = sol->q; W->a = sol->va0; W->c2 = sol->cs * sol->cs;
    W->w = sol->omega; W->w2 = sol->omega * sol->omega;
    ppd__wind_setk(W, sol->k);
    W->lam = sol->lambda;
}

PPD_API ppd_status ppd_wind_eval_full(const ppd_wind_sol *sol, double s, double *R, double *z,
                                      double *rho, double *vp, double *vphi, double *bphi) {
    ppd__wnd W;
    ppd__wgeo g;
    double r_, vp_, vphi_, bphi_;
    int n;
    if (!sol || sol->n < 2 || !sol->s)
        return PPD_ERR_INVALID_ARG;
    if (!(s >= 0.0) || !isfinite(s)) return PPD_ERR_INVALID_ARG;
    n = sol->n;
    ppd__wind_from_sol(sol, &W);
    ppd__wind_geo(&W, s, &g);
    if (s <= sol->s[n - 1]) {
        int lo = 0, hi = n - 1;
        double t, lr;
        while (hi - lo > 1) { int m = (lo + hi) / 2; if (sol->s[m] <= s) lo = m; else hi = m; }
        if (lo == 0) t = (s - sol->s[0]) / (sol->s[1] - sol->s[0]);
        else t = (log(s) - sol->lns_[lo]) / (sol->lns_[hi] - sol->lns_[lo]);
        if (s == sol->s[lo]) t = 0.0;
        if (lo == 0) lr = sol->lnrho_[0] + t * (sol->lnrho_[1] - sol->lnrho_[0]);
        else {
            /* cubic Hermite in ln s */
            double h = sol->lns_[hi] - sol->lns_[lo], t2 = t * t, t3 = t2 * t;
            lr = (2 * t3 - 3 * t2 + 1) * sol->lnrho_[lo] + (t3 - 2 * t2 + t) * h * sol->dlnrho_[lo] +
                 (-2 * t3 + 3 * t2) * sol->lnrho_[hi] + (t3 - t2) * h * sol->dlnrho_[hi];
        }
        r_ = exp(lr);
        vp_ = W.k * g.bp / r_;                     /* flux conservation, exact */
        {
            double M2 = W.k2 / r_, D = 1.0 - M2;
            int nearA = W.w != 0.0 && sol->s_alfven > 0 && sol->s[lo] <= sol->s_alfven &&
                        sol->s[hi] >= sol->s_alfven;
            if (W.w == 0.0) { vphi_ = 0.0; bphi_ = 0.0; }
            else if (nearA || fabs(D) < 1e-3) {
                vphi_ = sol->vphi[lo] + t * (sol->vphi[hi] - sol->vphi[lo]);
                bphi_ = sol->bphi[lo] + t * (sol->bphi[hi] - sol->bphi[lo]);
            } else {
                vphi_ = W.w * g.R * (1.0 - M2 * W.lam / (g.R * g.R)) / D;
                bphi_ = W.k * W.w * g.R * (1.0 - W.lam / (g.R * g.R)) / D;
            }
        }
    } else {
        /* beyond the table: v_p frozen, rho from the flux, v_phi/b_phi closed forms */
        double M2, D;
        vp_ = sol->vp[n - 1];
        r_ = W.k * g.bp / vp_;
        M2 = W.k2 / r_;
        D = 1.0 - M2;
        if (W.w == 0.0 || D == 0.0) { vphi_ = W.w * g.R; bphi_ = 0.0; }
        else {
            vphi_ = W.w * g.R * (1.0 - M2 * W.lam / (g.R * g.R)) / D;
            bphi_ = W.k * W.w * g.R * (1.0 - W.lam / (g.R * g.R)) / D;
        }
    }
    if (R) *R = g.R;
    if (z) *z = g.z;
    if (rho) *rho = r_;
    if (vp) *vp = vp_;
    if (vphi) *vphi = vphi_;
    if (bphi) *bphi = bphi_;
    return PPD_OK;
}

PPD_API ppd_status ppd_wind_eval(const ppd_wind_sol *sol, double s, double *rho, double *vp,
                                 double *vphi) {
    return ppd_wind_eval_full(sol, s, NULL, NULL, rho, vp, vphi, NULL);
}

PPD_API ppd_status ppd_wind_integrals(const ppd_wind_sol *sol, double s, double rho, double vp,
                                      double vphi, double bphi, double out[4]) {
    ppd__wnd W;
    ppd__wgeo g;
    if (!sol || !out || !(rho > 0) || !(s >= 0)) return PPD_ERR_INVALID_ARG;
    ppd__wind_from_sol(sol, &W);
    ppd__wind_geo(&W, s, &g);
    out[0] = rho * vp / g.bp;
    out[1] = (vphi - W.k * bphi / rho) / g.R;
    out[2] = g.R * (vphi - bphi / W.k);
    out[3] = 0.5 * (vp * vp + vphi * vphi) + W.c2 * log(rho) - 1.0 / g.r - W.w * g.R * bphi / W.k;
    return PPD_OK;
}

/* Lambert W by Halley's iteration from branch-appropriate starts
   (series about the branch point -1/e, log asymptotics elsewhere). */
PPD_API double ppd_lambert_w(int branch, double x) {
    const double em1 = 0.36787944117144233; /* 1/e */
    double w, p;
    int it;
    if (!(x == x)) return x;
    if (x < -em1) {
        if (x > -em1 - 1e-15) return -1.0;
        return NAN;
    }
    if (branch == 0) {
        if (x == 0.0) return 0.0;
        if (x < -0.25) { p = sqrt(2.0 * (1.0 + 2.718281828459045 * x)); w = -1.0 + p - p * p / 3.0 + 11.0 / 72.0 * p * p * p; }
        else if (x < 3.0) w = log1p(x) * (1.0 - log1p(log1p(x)) / (2.0 + log1p(x)));
        else { double l1 = log(x), l2 = log(l1); w = l1 - l2 + l2 / l1; }
    } else if (branch == -1) {
        if (x >= 0.0) return NAN;
        if (x < -0.25) { p = -sqrt(2.0 * (1.0 + 2.718281828459045 * x)); w = -1.0 + p - p * p / 3.0 + 11.0 / 72.0 * p * p * p; }
        else { double l1 = log(-x), l2 = log(-l1); w = l1 - l2 + l2 / l1; }
    } else return NAN;
    for (it = 0; it < 60; it++) {
        double ew = exp(w), f = w * ew - x, wp1 = w + 1.0, dw;
        if (wp1 == 0.0) break;
        dw = f / (ew * wp1 - (w + 2.0) * f / (2.0 * wp1));
        w -= dw;
        if (fabs(dw) <= 1e-15 * (1.0 + fabs(w))) break;
    }
    return w;
}

PPD_API void ppd_wind_warm_from(const ppd_wind_sol *sol, ppd_wind_warm *w) {
    if (!w) return;
    memset(w, 0, sizeof *w);
    if (!sol || !(sol->s_fast > 0) || !(sol->lambda > 0)) return;
    w->lambda = sol->lambda; w->k = sol->k;
    w->s_slow = sol->s_slow; w->rho_slow = sol->rho_slow;
    w->s_fast = sol->s_fast; w->rho_fast = sol->rho_fast;
}

PPD_API void ppd_wind_table_free(ppd_wind_table *t) {
    if (!t) return;
    ppd_free(&t->allocator, t->node);
    memset(t, 0, sizeof *t);
}

static double ppd__wind_tab_x(const ppd_wind_table *t, int axis, int i) {
    int n = axis == 0 ? t->n_theta : axis == 1 ? t->n_va0 : t->n_cs;
    double f = (double)i / (double)(n - 1), lo = t->box[2 * axis], hi = t->box[2 * axis + 1];
    return axis == 1 ? lo * pow(hi / lo, f) : lo + (hi - lo) * f;
}

PPD_API ppd_status ppd_wind_table_build(ppd_wind_table *t, const ppd_wind_desc *base, int n_theta, int n_va0,
                                        int n_cs, const double box[6], ppd_err *err) {
    int n, i, nok = 0;
    if (t) memset(t, 0, sizeof *t);
    if (!t || !base || !box)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_table_build: t, base and box required");
    if (n_theta < 2 || n_va0 < 2 || n_cs < 2 || n_theta * n_va0 * n_cs > 1000000)
        return ppd_err_set(err, PPD_ERR_INVALID_ARG, "ppd_wind_table_build: grid %d x %d x %d, each axis needs >= 2",
                           n_theta, n_va0, n_cs);
    if (!(box[0] > 0 && box[1] > box[0] && box[1] <= 90 && box[2] > 0 && box[3] > box[2] && box[4] > 0 &&
          box[5] > box[4]))
        return ppd_err_set(err, PPD_ERR_INVALID_ARG,
                           "ppd_wind_table_build: box = {%g, %g, %g, %g, %g, %g} must be increasing pairs, "
                           "theta in (0, 90], va0 and cs > 0", box[0], box[1], box[2], box[3], box[4], box[5]);
    n = n_theta * n_va0 * n_cs;
    t->node = (ppd_wind_warm *)ppd_calloc(&base->allocator, (size_t)n, sizeof(ppd_wind_warm));
    if (!t->node) return ppd_err_set(err, PPD_ERR_OUT_OF_MEMORY, "ppd_wind_table_build: %d nodes", n);
    t->allocator = base->allocator;
    t->n_theta = n_theta; t->n_va0 = n_va0; t->n_cs = n_cs;
    for (i = 0; i < 6; i++) t->box[i] = box[i];
    PPD__OMP(omp parallel for schedule(static) reduction(+ : nok))
    for (i = 0; i < n; i++) {
        ppd_wind_desc d = *base;
        ppd_wind_sol w;
        int ic = i % n_cs, ia = (i / n_cs) % n_va0, it = i / (n_cs * n_va0);
        d.theta_deg = ppd__wind_tab_x(t, 0, it);
        d.va0 = ppd__wind_tab_x(t, 1, ia);
        d.cs = ppd__wind_tab_x(t, 2, ic);
        d.warm = NULL;
        d.n_table = 16;           /* only the eigen-data is kept */
        if (ppd_wind_solve(&d, &w, NULL) == PPD_OK) {
            ppd_wind_warm_from(&w, &t->node[i]);
            if (t->node[i].lambda > 0) nok++;
            ppd_wind_sol_free(&w);
        }
    }
    t->n_ok = nok;
    return PPD_OK;
}

PPD_API ppd_status ppd_wind_table_warm(const ppd_wind_table *t, double theta_deg, double va0, double cs,
                                       ppd_wind_warm *w) {
    double x[3], f[3];
    int i0[3], nn[3], c, all = 1, best = -1;
    double bestd = 1e300, acc[6] = {0, 0, 0, 0, 0, 0};
    if (w) memset(w, 0, sizeof *w);
    if (!t || !t->node || !w) return PPD_ERR_INVALID_ARG;
    nn[0] = t->n_theta; nn[1] = t->n_va0; nn[2] = t->n_cs;
    x[0] = (theta_deg - t->box[0]) / (t->box[1] - t->box[0]);
    x[1] = (va0 > 0) ? log(va0 / t->box[2]) / log(t->box[3] / t->box[2]) : -1.0;
    x[2] = (cs - t->box[4]) / (t->box[5] - t->box[4]);
    for (c = 0; c < 3; c++) {
        double g;
        if (!(x[c] >= -1e-12 && x[c] <= 1.0 + 1e-12)) return PPD_ERR_INVALID_ARG;
        g = PPD__MIN(PPD__MAX(x[c], 0.0), 1.0) * (nn[c] - 1);
        i0[c] = (int)floor(g);
        if (i0[c] >= nn[c] - 1) i0[c] = nn[c] - 2;
        f[c] = g - i0[c];
    }
    for (c = 0; c < 8; c++) {
        int a = i0[0] + (c & 1), b = i0[1] + ((c >> 1) & 1), e = i0[2] + ((c >> 2) & 1);
        const ppd_wind_warm *nd = &t->node[(a * t->n_va0 + b) * t->n_cs + e];
        double wt = ((c & 1) ? f[0] : 1 - f[0]) * (((c >> 1) & 1) ? f[1] : 1 - f[1]) *
                    (((c >> 2) & 1) ? f[2] : 1 - f[2]);
        double dd = ((c & 1) ? 1 - f[0] : f[0]) + (((c >> 1) & 1) ? 1 - f[1] : f[1]) +
                    (((c >> 2) & 1) ? 1 - f[2] : f[2]);
        if (!(nd->lambda > 0)) { all = 0; continue; }
        if (dd < bestd) { bestd = dd; best = c; }
        acc[0] += wt * log(nd->lambda); acc[1] += wt * log(nd->k);
        acc[2] += wt * log(nd->s_slow); acc[3] += wt * log(nd->rho_slow);
        acc[4] += wt * log(nd->s_fast); acc[5] += wt * log(nd->rho_fast);
    }
    if (best < 0) return PPD_ERR_NO_SOLUTION;
    if (all) {
        w->lambda = exp(acc[0]); w->k = exp(acc[1]); w->s_slow = exp(acc[2]); w->rho_slow = exp(acc[3]);
        w->s_fast = exp(acc[4]); w->rho_fast = exp(acc[5]);
    } else {
        int a = i0[0] + (best & 1), b = i0[1] + ((best >> 1) & 1), e = i0[2] + ((best >> 2) & 1);
        *w = t->node[(a * t->n_va0 + b) * t->n_cs + e];
    }
    return PPD_OK;
}
