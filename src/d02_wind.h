/* =========================================================================
   >>ode  adaptive Dormand-Prince 5(4) integrator (reusable, caller-owned work)
   ========================================================================= */
/* Integrates y' = f(t, y), y in R^n, from t0 to t1 (t1 < t0 allowed) with the
   Dormand & Prince (1980) 5(4) pair: FSAL (6 new evaluations per step), local
   extrapolation (the 5th-order solution is propagated), the error norm
   sqrt(mean((err_i / (atol + rtol max(|y_i|, |ynew_i|)))^2)) and the usual
   controller h_new = h * clamp(safety * norm^(-1/5), fac_min, fac_max)
   (fac_max is 1 right after a rejection). Refs: Hairer, Norsett & Wanner,
   "Solving ODEs I" (1993) II.4-5; the 4th-order dense output of DOPRI5.
   Example:
       double work[PPD_ODE_WORK(2)], y[2] = {1, 0};
       ppd_ode_desc d; memset(&d, 0, sizeof d);
       d.n = 2; d.f = my_rhs; d.rtol = 1e-10; d.atol = 1e-12;
       ppd_ode_stats st;
       s = ppd_ode_integrate(&d, 0.0, 10.0, y, work, PPD_ODE_WORK(2), &st, &err);
   Nothing is allocated: all scratch lives in the caller's `work` array of at
   least PPD_ODE_WORK(n) doubles. Defaults for zero fields are in brackets. */
#define PPD_ODE_WORK(n) (16 * (size_t)(n))

/* Right-hand side: write f(t, y) to dydt; return 0, or nonzero to reject the
   step (h is shrunk; if that keeps failing -> PPD_ERR_NOT_FINITE). */
typedef int (*ppd_ode_rhs)(void *user, double t, const double *y, double *dydt);
/* Event: the integration stops where g(t, y) changes sign between two
   accepted steps; the crossing is located (Illinois regula falsi on the dense
   output) to |dt| <= event_tol and y is returned there. */
typedef double (*ppd_ode_event)(void *user, double t, const double *y);

/* Handle passed to the per-step callback: gives dense output on the step just
   accepted, [t_old, t_new]. */
typedef struct ppd_ode_step {
    int n;
    double t_old, t_new, h;
    const double *y_old, *y_new;
    const double *cont;         /* 5 x n dense-output coefficients */
} ppd_ode_step;
/* Evaluate the 4th-order dense output of an accepted step at t in [t_old, t_new]. */
PPD_API void ppd_ode_dense(const ppd_ode_step *st, double t, double *y);
/* Per-accepted-step callback; return nonzero to stop (the result is then PPD_OK
   with stats->stopped = 2). */
typedef int (*ppd_ode_on_step)(void *user, const ppd_ode_step *st);

typedef struct ppd_ode_desc {
    int n;                      /* dimension (>= 1) */
    ppd_ode_rhs f;              /* required */
    void *user;                 /* passed to f, event, on_step */
    double rtol;                /* [1e-8]  relative tolerance */
    double atol;                /* [1e-10] absolute tolerance */
    double h0;                  /* [auto, Hairer's estimate] first step size (> 0) */
    double hmin;                /* [1e-14 |t1 - t0|] |h| below this -> PPD_ERR_STEP_TOO_SMALL */
    double hmax;                /* [|t1 - t0|] largest |h| */
    double safety;              /* [0.9] */
    double fac_min, fac_max;    /* [0.2], [5] bounds on h_new/h */
    long max_steps;             /* [1000000] attempted steps -> PPD_ERR_MAX_STEPS */
    double fixed_h;             /* > 0: fixed step |h| (no error control; last step
                                   shortened to land on t1) - for convergence tests */
    ppd_ode_event event;        /* optional stop condition */
    double event_tol;           /* [1e-12 (1 + |t|)] */
    ppd_ode_on_step on_step;    /* optional: called after every accepted step */
} ppd_ode_desc;

typedef struct ppd_ode_stats {
    long n_steps;               /* attempted */
    long n_accept, n_reject;
    long n_eval;                /* calls of f */
    double t;                   /* where the integration ended */
    double h_last;              /* last accepted step size (signed) */
    double err_max;             /* largest scaled error norm of an accepted step (<= 1) */
    int stopped;                /* 0 reached t1, 1 event, 2 on_step asked to stop */
} ppd_ode_stats;

/* Integrate from t0 to t1; y (length n) holds y(t0) on entry and y(t) at the
   end (t = t1, the event time or where a callback stopped). stats may be NULL.
   Errors: PPD_ERR_INVALID_ARG (bad desc, work too small), PPD_ERR_NOT_FINITE
   (f returned nonzero or produced NaN/Inf and shrinking h did not help),
   PPD_ERR_STEP_TOO_SMALL, PPD_ERR_MAX_STEPS; on error y holds the last accepted
   state and stats->t its time. */
PPD_API ppd_status ppd_ode_integrate(const ppd_ode_desc *d, double t0, double t1, double *y,
                                     double *work, size_t nwork, ppd_ode_stats *stats,
                                     ppd_err *err);

/* =========================================================================
   >>wind  magnetothermal (Blandford-Payne / Weber-Davis) wind on a straight line
   ========================================================================= */
/* Steady, axisymmetric, ideal-MHD, isothermal wind along one straight poloidal
   field line (paper section 2.1; BYGY16 = Bai, Ye, Goodman & Yuan 2016, ApJ 818,
   152). The BYGY16/NG24 equations could not be read; the model below is the
   first-principles derivation (docs/ is the place for it), and its [U] choices are marked.

   Units (everything in ppd_wind_* is dimensionless): length R0 (footpoint
   radius), velocity V_K0 = sqrt(G M / R0), density rho0 (base density), time
   R0/V_K0, field b = B / (sqrt(4 pi rho0) V_K0).  Inputs: theta' (line angle
   from the midplane), zh0 = z0/R0, q, a = V_A0/V_K0, c = c_s/V_K0, w = omega
   R0/V_K0 (field-line rotation; [U] w = 1, i.e. Omega_K(R0)).
   Geometry (s = arc length from the base, in R0):
       R = 1 + s cos(theta'),  z = zh0 + s sin(theta'),  r = sqrt(R^2 + z^2)
   Poloidal field [U, functional form chosen]:  b_p = a / (R (1 + q (R - 1)))
       (R^-1 near the base, R^-2 beyond R ~ R0/q).
   Integrals of motion (constant along the line):
       k = rho v_p / b_p                       mass loading
       w = (v_phi - k b_phi / rho) / R         field-line angular velocity
       l = R (v_phi - b_phi / k) = w lambda    lambda = R_A^2 (lever arm^2)
       e = (v_p^2 + v_phi^2)/2 + c^2 ln rho - 1/r - w R b_phi / k
   With M^2 = k^2/rho (poloidal Alfven Mach number squared):
       v_phi = w R (1 - M^2 lambda/R^2)/(1 - M^2),  b_phi = k w R (1 - lambda/R^2)/(1 - M^2)
   and the Jacobi constant eps = e - w l is, with W = v_phi - w R,
       eps(rho, s) = v_p^2/2 + W^2/2 + c^2 ln rho - 1/r - w^2 R^2/2 = eps0 = eps(1, 0)
   (evaluated as v_p^2/2 + v_phi^2/2 - w R v_phi + ..., which does not cancel at large R).
   Regularity: the slow point (saddle of eps with rho > k^2) fixes k for a
   given lambda; the fast point (saddle with rho < k^2) fixes lambda; the
   Alfven point (rho = k^2 at R = R_A) only requires eps0 > eps_A'. With w = 0
   (Parker test) lambda is unused and only the sonic/slow point remains.
   Method (made ~100x faster than nested solves): ridge u*(s) = root of d eps/du
   (monotone on each side of rho = k^2); slow point = max_s of the ridge value
   (log scan + Brent on d eps/ds); k by Brent in ln k; lambda bracketed by
   geometric steps from 4 (or the warm start) and solved by Brent in ln lambda.
   Once a nearby lambda is solved, both critical points are polished by damped
   Newton (3x3 and 2x2) instead; every Newton result is checked (right branch,
   subsonic base, a ridge maximum) and the final (k, lambda) is verified by
   full scans (global maxima), else the whole search reruns bracketed-only.
   The profile is traced algebraically (eps(rho, s) = eps0 on the branch that
   applies) on a log-spaced table, exact to ~1e-13 at the table points; the
   ODE form du/ds = -(d eps/ds)/(d eps/du) gives the node slopes.
   Not modelled / assumptions [U]: the b_p law and q = 0.5; w = Omega_K(R0);
   isothermal gas with no energy equation; straight lines (no field-line
   bending/force balance across lines); the fast point is imposed (as a
   regularity condition); lambda_max = 1e3. Tests: tests/test_wind.c (Parker /
   Lambert W limit, integrals, RK45 cross-check, tabulated cases).

   Scaling to physical units (self-similar: one solve serves every R0):
       V_K0 = 29.78 km/s (M/Msun)^1/2 (R0/au)^-1/2,  v = V_K0 v_hat(s/R0),
       rho = rho0 rho_hat,  B = sqrt(4 pi rho0) V_K0 b_hat,  T = mu m_H c^2 V_K0^2 / k_B,
       length = R0 s_hat; rho0 = 1.4 m_H n_ref (R0/au)^-3/2 [U] (see cli_wind.c).
   Cost: ~6e3 evaluations of eps per cold solve (~0.2-0.6 ms), ~3e3 with a warm
   start from a ppd_wind_table (~0.1-0.2 ms); see build/bench_wind.
   Example:
       ppd_wind_desc d; memset(&d, 0, sizeof d);
       d.theta_deg = 45; d.va0 = 0.3; d.cs = 0.08;        (z0 = 0.15, q = 0.5)
       ppd_wind_sol w; ppd_err e;
       if (ppd_wind_solve(&d, &w, &e) == PPD_OK) {
           double rho, vp, vphi; ppd_wind_eval(&w, 10.0, &rho, &vp, &vphi);
           ppd_wind_sol_free(&w); }                        (lambda ~ 7.51, k ~ 0.0726)
   Failures are PPD_ERR_NO_SOLUTION with a message starting with the reason:
   "no slow-point solution (NO_SLOW) ...", "... (NO_A) ...", or
   "NO_WIND: no fast-point bracket for lambda in [lo, hi] ...". Never NaN. */

/* Warm start: the eigen-data of a nearby solution (same or nearby inputs).
   It only seeds a Newton polish of the critical points; a bad warm start costs
   time, never correctness (the solver falls back to its bracketed searches). */
typedef struct ppd_wind_warm { double lambda, k, s_slow, rho_slow, s_fast, rho_fast; } ppd_wind_warm;

typedef struct ppd_wind_desc {
    double theta_deg;           /* required, in (0, 90]: field-line angle from the midplane */
    double z0;                  /* [0.15] z0/R0 of the base; must be >= 0 (0 -> default) */
    double q;                   /* [0.5, U] field-law crossover, in (0, 1] */
    double va0;                 /* required > 0: V_A0/V_K0 (base poloidal Alfven speed) */
    double cs;                  /* required > 0: c_s/V_K0 (isothermal sound speed) */
    double omega;               /* [1] field-line rotation in V_K0/R0 (0 -> default) */
    int no_rotation;            /* 1: omega = 0 exactly (Parker-type test; no lambda) */
    double lambda_max;          /* [1e3, U] lambda > lambda_max -> NO_WIND */
    double rtol;                /* [1e-10] relative tolerance of the eigenvalues */
    int n_table;                /* [240] log-spaced table points in s in [1e-5, s_max] */
    double s_max;               /* [1e4] table end (beyond: closed-form extension) */
    double lambda_guess;        /* optional lambda to start the search at (0: none); any value is safe */
    const ppd_wind_warm *warm;  /* optional warm start (NULL: none), see ppd_wind_table_warm */
    int bracketed_only;         /* 1: no hints/Newton, only the bracketed searches of
                                   nested solves (~2x slower; the reference for tests) */
    ppd_allocator allocator;    /* for the solution arrays */
} ppd_wind_desc;

typedef struct ppd_wind_sol {
    int n;                      /* table points (s[0] = 0, increasing) */
    double *s, *R, *z, *rho, *vp, *vphi, *bphi;  /* n points, dimensionless (see >>wind) */
    double k, lambda, eps0;     /* eigenvalues and the Jacobi constant (lambda = 0 if no rotation) */
    double s_slow, s_alfven, s_fast; /* arc length of critical points; s_alfven/s_fast < 0 if not reached */
    double rho_slow, rho_fast;  /* density at the slow / fast point (rho_fast < 0 if none) */
    double vp0;                 /* base poloidal velocity = k a */
    double fast_residual;       /* F = max fast-ridge eps - eps0 at the solution (~0; diagnostic) */
    /* the inputs after defaults, needed by ppd_wind_eval */
    double theta_deg, z0, q, va0, cs, omega;
    double *lnrho_, *lns_, *dlnrho_; /* internal: ln rho, ln s, d ln rho / d ln s (n each) */
    double ct_, st_;            /* internal: cos, sin of theta' */
    long n_eps_evals;           /* cost diagnostic: evaluations of eps or its derivatives */
    ppd_allocator allocator;
} ppd_wind_sol;

/* Solve the wind for desc; on success sol owns arrays allocated through
   desc->allocator (free with ppd_wind_sol_free). On failure sol is zeroed
   (safe to free). Errors: PPD_ERR_INVALID_ARG, PPD_ERR_NO_SOLUTION (named
   reason), PPD_ERR_NO_CONVERGE, PPD_ERR_OUT_OF_MEMORY. */
PPD_API ppd_status ppd_wind_solve(const ppd_wind_desc *desc, ppd_wind_sol *sol, ppd_err *err);
PPD_API void ppd_wind_sol_free(ppd_wind_sol *sol);
/* Density, poloidal and toroidal velocity at arc length s >= 0. Inside the
   table ln rho is a cubic Hermite in ln s (node slopes from the ODE), v_p =
   k b_p / rho exactly and v_phi, b_phi follow from the closed forms (linear
   interpolation next to the Alfven point); beyond it v_p is frozen,
   rho = k b_p / v_p and v_phi follows from the closed forms. Any output
   pointer may be NULL. Errors: PPD_ERR_INVALID_ARG (s < 0 or NaN, empty sol). */
PPD_API ppd_status ppd_wind_eval(const ppd_wind_sol *sol, double s, double *rho, double *vp,
                                 double *vphi);
/* Same, also returning R, z and b_phi (any pointer may be NULL). */
PPD_API ppd_status ppd_wind_eval_full(const ppd_wind_sol *sol, double s, double *R, double *z,
                                      double *rho, double *vp, double *vphi, double *bphi);
/* The four integrals (k, w, l, e of >>wind) recomputed from a state (s, rho,
   vp, vphi, bphi) of the solution sol: out[0..3]. For conservation checks. */
PPD_API ppd_status ppd_wind_integrals(const ppd_wind_sol *sol, double s, double rho, double vp,
                                      double vphi, double bphi, double out[4]);
/* Warm-start record of a solution (can't fail; zeroed if sol has no fast point). */
PPD_API void ppd_wind_warm_from(const ppd_wind_sol *sol, ppd_wind_warm *w);

/* Caller-owned grid of solved eigen-data over a box of (theta', va0, cs) (va0
   axis log-spaced), for warm starts: a simulator drawing parameters from the
   prior builds it once (~0.2 s for 8 x 10 x 6) and passes
   ppd_wind_table_warm(...) to every solve, which then costs ~3x less. The
   profiles are always solved exactly; nothing is interpolated but the guess.
   Example:
       double box[6] = {20, 70, 0.03, 1.0, 0.0605, 0.0856};
       ppd_wind_table tab; ppd_wind_warm ws;
       ppd_wind_table_build(&tab, &base_desc, 8, 10, 6, box, &err);
       ...  if (ppd_wind_table_warm(&tab, th, a, c, &ws) == PPD_OK) d.warm = &ws;
       ppd_wind_table_free(&tab);                                              */
typedef struct ppd_wind_table {
    int n_theta, n_va0, n_cs;
    double box[6];              /* theta0, theta1 [deg], va0_lo, va0_hi, cs_lo, cs_hi */
    ppd_wind_warm *node;        /* [i_theta][i_va0][i_cs]; lambda = 0 where unsolved */
    int n_ok;                   /* solved nodes */
    ppd_allocator allocator;
} ppd_wind_table;
/* base supplies z0, q, omega, lambda_max, rtol and the allocator (its theta,
   va0, cs are ignored). Each axis needs >= 2 points. Runs the nodes in
   parallel with OpenMP when enabled (results do not depend on threads). */
PPD_API ppd_status ppd_wind_table_build(ppd_wind_table *t, const ppd_wind_desc *base, int n_theta, int n_va0,
                                        int n_cs, const double box[6], ppd_err *err);
PPD_API void ppd_wind_table_free(ppd_wind_table *t);
/* Warm start at (theta', va0, cs): multilinear in the logs of the eigen-data
   when the 8 surrounding nodes are solved, else the nearest solved one of
   them. PPD_ERR_NO_SOLUTION if none is, PPD_ERR_INVALID_ARG if outside the box. */
PPD_API ppd_status ppd_wind_table_warm(const ppd_wind_table *t, double theta_deg, double va0, double cs,
                                       ppd_wind_warm *w);

/* Principal (branch = 0, x >= -1/e) and lower (branch = -1, -1/e <= x < 0)
   branches of the Lambert W function, Halley iteration (|rel err| ~ 1e-15).
   Returns NaN outside the domain (a pure math helper, not a status API). */
PPD_API double ppd_lambert_w(int branch, double x);
