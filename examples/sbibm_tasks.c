/* sbibm_tasks: NPE (the library's MAF on x directly) on four problems of the
   sbi benchmark (Lueckmann, Boelts, Greenberg, Goncalves & Macke 2021,
   "Benchmarking Simulation-Based Inference", AISTATS, PMLR 130), scored by
   C2ST (ppd_c2st) against the benchmark's reference posterior samples.
   Task definitions (the paper's appendix, as sbibm implements them):
     gaussian_linear   theta ~ N(0, 0.1 I_10),  x | theta ~ N(theta, 0.1 I_10)
     two_moons         theta ~ U(-1, 1)^2, a ~ U(-pi/2, pi/2), r ~ N(0.1, 0.01^2),
                       x = (r cos a + 0.25 - |t1 + t2|/sqrt 2, r sin a + (-t1 + t2)/sqrt 2)
     slcp              theta ~ U(-3, 3)^5, m = (t1, t2), s1 = t3^2, s2 = t4^2,
                       rho = tanh t5; x = 4 iid draws of N(m, [[s1^2, rho s1 s2], [rho s1 s2, s2^2]])
     gaussian_mixture  theta ~ U(-10, 10)^2, x ~ 0.5 N(theta, I) + 0.5 N(theta, 0.01 I)
   The reference samples, observations (1..10, 10,000 samples each) come from
   the benchmark's repository and are read at run time from DIR (default
   ../shared/sbibm/reference, relative to the repository root).
   --sequential=R: per budget N and observation, NPE (ppd_seq_train with one
   round, amortised: trained once per budget) against truncated sequential
   NPE (ppd_seq_train, R rounds of N / R, trained per observation), both
   the same >>sbi pipeline (no encoder, the flow on x; prior box as the
   logit transform), one row per task and budget with both C2STs.
   Usage: build/sbibm_tasks [--tasks=NAME,NAME] [--sequential=R] [DIR] [n_obs] [n_c2st] [budgets...]
   (defaults: all four tasks, ../shared/sbibm/reference 3 2000 1000 10000;
   --tasks runs only the named ones, so single rows can be redone). Prints one
   Markdown row per task and budget: mean C2ST over observations 1..n_obs. */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"
#include <stdlib.h>
#include <time.h>

#define SB_PI 3.14159265358979323846

typedef struct { const char *name; int d, l; double lo, hi; } task_t;
static const task_t tasks[] = {
    { "gaussian_linear", 10, 10, 0, 0 },
    { "two_moons", 2, 2, -1, 1 },
    { "slcp", 5, 8, -3, 3 },
    { "gaussian_mixture", 2, 2, -10, 10 },
};

static void prior(const task_t *t, ppd_rng *r, float *th) {
    int j;
    for (j = 0; j < t->d; j++)
        th[j] = t->hi > t->lo ? (float)(t->lo + (t->hi - t->lo) * ppd_rng_uniform(r)) : (float)(sqrt(0.1) * ppd_rng_normal(r));
}

static void simulate(const task_t *t, ppd_rng *r, const float *th, float *x) {
    int j;
    if (!strcmp(t->name, "gaussian_linear")) {
        for (j = 0; j < 10; j++) x[j] = (float)((double)th[j] + sqrt(0.1) * ppd_rng_normal(r));
    } else if (!strcmp(t->name, "two_moons")) {
        double a = SB_PI * (ppd_rng_uniform(r) - 0.5), rr = 0.1 + 0.01 * ppd_rng_normal(r);
        x[0] = (float)(rr * cos(a) + 0.25 - fabs((double)th[0] + (double)th[1]) / sqrt(2.0));
        x[1] = (float)(rr * sin(a) + (-(double)th[0] + (double)th[1]) / sqrt(2.0));
    } else if (!strcmp(t->name, "slcp")) {
        double s1 = (double)th[2] * (double)th[2], s2 = (double)th[3] * (double)th[3], rho = tanh(th[4]);
        for (j = 0; j < 4; j++) {
            double z1 = ppd_rng_normal(r), z2 = ppd_rng_normal(r);
            x[2 * j] = (float)((double)th[0] + s1 * z1);
            x[2 * j + 1] = (float)((double)th[1] + s2 * (rho * z1 + sqrt(1.0 - rho * rho) * z2));
        }
    } else {
        double s = ppd_rng_uniform(r) < 0.5 ? 1.0 : 0.1;
        for (j = 0; j < 2; j++) x[j] = (float)((double)th[j] + s * ppd_rng_normal(r));
    }
}

/* >>seq callbacks: the task's prior, its density and the simulator */
static ppd_status sq_prior(void *user, ppd_rng *r, double *th, int d) {
    const task_t *t = (const task_t *)user;
    float f[10];
    int j;
    prior(t, r, f);
    for (j = 0; j < d; j++) th[j] = (double)f[j];
    return PPD_OK;
}
static ppd_status sq_prior_lp(void *user, const double *th, int d, double *lp) {
    const task_t *t = (const task_t *)user;
    int j;
    *lp = 0.0;
    for (j = 0; j < d; j++) {
        if (t->hi > t->lo) {
            if (!(th[j] >= t->lo && th[j] <= t->hi)) { *lp = -INFINITY; return PPD_OK; }
            *lp -= log(t->hi - t->lo);
        } else *lp -= 0.5 * th[j] * th[j] / 0.1 + 0.5 * log(2.0 * SB_PI * 0.1);
    }
    return PPD_OK;
}
static ppd_status sq_sim(void *user, const double *th, int d, float *x, int l, ppd_rng *r, ppd_err *err) {
    const task_t *t = (const task_t *)user;
    float f[10];
    int j;
    (void)err;
    if (d != t->d || l != t->l) return PPD_ERR_SHAPE;
    for (j = 0; j < d; j++) f[j] = (float)th[j];
    simulate(t, r, f, x);
    return PPD_OK;
}
static void sq_desc(ppd_seq_desc *q, task_t *t, const double *lo, const double *hi, long n, int rounds) {
    memset(q, 0, sizeof *q);
    q->sbi.no_encoder = 1; q->sbi.seed = 1; q->sbi.test_frac = -1.0f;
    q->sbi.flow_kind = PPD_SBI_FLOW_MAF; q->sbi.n_flows = 1;   /* one MAF, as the non-sequential rows */
    if (t->hi > t->lo) { q->sbi.lo = lo; q->sbi.hi = hi; }
    q->sim = sq_sim; q->sim_user = t; q->prior = sq_prior; q->prior_user = t; q->prior_log_prob = sq_prior_lp; q->prior_lp_user = t;
    q->d = t->d; q->l = t->l; q->n_rounds = rounds; q->n_per_round = n / rounds; q->seed = 7;
    q->n_first = n - (long)(rounds - 1) * q->n_per_round;
}

/* second line of a one-row CSV -> n floats */
static int read_csv_row(const char *path, float *v, int n) {
    FILE *f = fopen(path, "r");
    int c, k;
    if (!f) return -1;
    while ((c = fgetc(f)) != EOF && c != '\n') {}
    for (k = 0; k < n; k++) {
        double d;
        if (fscanf(f, " %lf ,", &d) != 1) { fclose(f); return -1; }
        v[k] = (float)d;
    }
    fclose(f);
    return 0;
}

/* the observation's x_o and reference samples (>= nc rows) */
static int load_obs(const char *dir, const task_t *t, int o, int nc, float *xo, ppd_array *ref) {
    char path[1024];
    ppd_err err;
    snprintf(path, sizeof path, "%s/%s/num_observation_%d/observation.csv", dir, t->name, o);
    if (read_csv_row(path, xo, t->l)) { fprintf(stderr, "cannot read %s\n", path); return 1; }
    snprintf(path, sizeof path, "%s/%s/num_observation_%d/reference_posterior_samples.npy", dir, t->name, o);
    if (ppd_npy_load(path, ref, NULL, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
    if (ref->ndim != 2 || (int)ref->shape[1] != t->d || (long)ref->shape[0] < nc) { fprintf(stderr, "%s: bad shape\n", path); ppd_array_free(ref, NULL); return 1; }
    return 0;
}

/* --sequential: NPE (one round) vs TSNPE (R rounds) at budget n, one row */
static int run_sequential(const char *dir, const task_t *t0, long n, int rounds, int nobs, int nc) {
    task_t t = *t0;
    double lo[10], hi[10], c_npe[10], c_seq[10], s_npe = 0, s_seq = 0, cpu_npe, cpu_seq = 0;
    float xo[10], *smp = (float *)malloc(sizeof(float) * (size_t)nc * t.d);
    ppd_seq_desc q;
    ppd_seq_report rep;
    ppd_sbi_model npe, seq;
    ppd_array ref;
    ppd_c2st_desc cd;
    ppd_rng rng;
    ppd_err err;
    clock_t c0 = clock();
    int j, o;
    if (!smp) { fprintf(stderr, "out of memory\n"); return 1; }
    for (j = 0; j < t.d; j++) { lo[j] = t.lo; hi[j] = t.hi; }
    if (load_obs(dir, &t, 1, nc, xo, &ref)) return 1;
    ppd_array_free(&ref, NULL);
    sq_desc(&q, &t, lo, hi, n, 1);
    if (ppd_seq_train(&npe, xo, &q, NULL, NULL, NULL, &err)) { fprintf(stderr, "%s: NPE: %s\n", t.name, err.msg); return 1; }
    cpu_npe = (double)(clock() - c0) / CLOCKS_PER_SEC;
    memset(&cd, 0, sizeof cd);
    cd.seed = 1; cd.max_epochs = 200;
    for (o = 1; o <= nobs; o++) {
        clock_t c1;
        if (load_obs(dir, &t, o, nc, xo, &ref)) return 1;
        ppd_rng_seed(&rng, 2000 + (uint64_t)o, (uint64_t)n);
        if (ppd_sbi_posterior_sample(&npe, xo, nc, &rng, smp, NULL, NULL, 1, &err) ||
            ppd_c2st(ref.data, nc, smp, nc, t.d, &cd, &c_npe[o - 1], NULL, &err)) { fprintf(stderr, "%s: %s\n", t.name, err.msg); return 1; }
        c1 = clock();
        sq_desc(&q, &t, lo, hi, n, rounds);
        q.seed = 7 + 100 * (uint64_t)o;
        if (ppd_seq_train(&seq, xo, &q, NULL, NULL, &rep, &err)) { fprintf(stderr, "%s obs %d: TSNPE: %s\n", t.name, o, err.msg); return 1; }
        cpu_seq += (double)(clock() - c1) / CLOCKS_PER_SEC;
        for (j = 1; j < rep.n_rounds; j++)
            fprintf(stderr, "  %s n=%ld obs %d round %d: %s sampler, prior mass %.3g, acceptance %.3g, bound exceeded %ld\n", t.name, n, o, j + 1,
                    rep.round[j].sampler == PPD_SEQ_BOX ? "box" : "prior", rep.round[j].prior_mass, rep.round[j].acceptance, rep.round[j].bound_exceeded);
        if (ppd_sbi_posterior_sample(&seq, xo, nc, &rng, smp, NULL, NULL, 1, &err) ||
            ppd_c2st(ref.data, nc, smp, nc, t.d, &cd, &c_seq[o - 1], NULL, &err)) { fprintf(stderr, "%s: %s\n", t.name, err.msg); return 1; }
        ppd_sbi_destroy(&seq);
        ppd_array_free(&ref, NULL);
        s_npe += c_npe[o - 1]; s_seq += c_seq[o - 1];
        fprintf(stderr, "  %s n=%ld obs %d: C2ST NPE %.3f, TSNPE %.3f\n", t.name, n, o, c_npe[o - 1], c_seq[o - 1]);
    }
    printf("| %s | %ld | %.3f |", t.name, n, s_npe / nobs);
    for (o = 0; o < nobs; o++) printf(" %.3f", c_npe[o]);
    printf(" | %.3f |", s_seq / nobs);
    for (o = 0; o < nobs; o++) printf(" %.3f", c_seq[o]);
    printf(" | %.0f, %.0f |\n", cpu_npe, cpu_seq / nobs);
    fflush(stdout);
    ppd_sbi_destroy(&npe);
    free(smp);
    return 0;
}

int main(int argc, char **argv) {
    const char *only = NULL, *dir;
    int nobs, nc, nb = 0, ib, it, o, i, rounds = 0;
    long budgets[8];
    char path[1024];
    ppd_err err;
    if (argc > 1 && !strncmp(argv[1], "--tasks=", 8)) { only = argv[1] + 8; argc--; argv++; }
    if (argc > 1 && !strncmp(argv[1], "--sequential=", 13)) { rounds = atoi(argv[1] + 13); argc--; argv++; }
    if (rounds < 0 || rounds > PPD_SEQ_MAX_ROUNDS) { fprintf(stderr, "sbibm_tasks: --sequential=R, R in 1..%d\n", PPD_SEQ_MAX_ROUNDS); return 1; }
    dir = argc > 1 ? argv[1] : "../shared/sbibm/reference";
    nobs = argc > 2 ? atoi(argv[2]) : 3; nc = argc > 3 ? atoi(argv[3]) : 2000;
    for (i = 4; i < argc && nb < 8; i++) budgets[nb++] = atol(argv[i]);
    if (nb == 0) { budgets[0] = 1000; budgets[1] = 10000; nb = 2; }
    if (nobs < 1 || nobs > 10 || nc < 20 || nc > 10000) { fprintf(stderr, "sbibm_tasks: n_obs 1..10, n_c2st 20..10000\n"); return 1; }
    snprintf(path, sizeof path, "%s/two_moons/num_observation_1/reference_posterior_samples.npy", dir);
    {
        FILE *f = fopen(path, "rb");
        if (!f) { printf("SKIP: %s not found (the benchmark's reference samples)\n", path); return 0; }
        fclose(f);
    }
    if (rounds)
        printf("| task | budget | NPE C2ST obs 1-%d | per observation | TSNPE (%d rounds) | per observation | CPU-s NPE, TSNPE per obs |\n"
               "|---|---|---|---|---|---|---|\n", nobs, rounds);
    else
        printf("| task | budget | C2ST obs 1-%d (ours) | per observation |\n|---|---|---|---|\n", nobs);
    for (it = 0; it < 4; it++) {
        const task_t *t = &tasks[it];
        if (only) { /* whole comma-separated names only: "slcp" must not match "slcp2" */
            const char *p = only;
            size_t len = strlen(t->name);
            int hit = 0;
            while (p && *p && !hit) {
                hit = !strncmp(p, t->name, len) && (p[len] == ',' || p[len] == '\0');
                p = strchr(p, ',');
                if (p) p++;
            }
            if (!hit) continue;
        }
        for (ib = 0; ib < nb && rounds; ib++)
            if (run_sequential(dir, t, budgets[ib], rounds, nobs, nc)) return 1;
        for (ib = 0; ib < nb && !rounds; ib++) {
            long n = budgets[ib], r;
            float *th = (float *)malloc(sizeof(float) * (size_t)n * t->d), *x = (float *)malloc(sizeof(float) * (size_t)n * t->l);
            float *smp = (float *)malloc(sizeof(float) * (size_t)nc * t->d);
            double lo[10], hi[10], sum = 0, accs[10];
            ppd_flow f;
            ppd_flow_desc fd;
            ppd_flow_train_desc td;
            ppd_flow_support sup;
            ppd_rng rng;
            clock_t c0 = clock();
            if (!th || !x || !smp) { fprintf(stderr, "out of memory\n"); return 1; }
            ppd_rng_seed(&rng, 1000 + (uint64_t)it, (uint64_t)n);
            for (r = 0; r < n; r++) { prior(t, &rng, th + r * t->d); simulate(t, &rng, th + r * t->d, x + r * t->l); }
            memset(&fd, 0, sizeof fd);
            fd.d = t->d; fd.c = t->l; fd.seed = 1;
            if (ppd_flow_create(&f, &fd, &err)) { fprintf(stderr, "%s\n", err.msg); return 1; }
            memset(&td, 0, sizeof td);
            td.seed = 1;
            if (ppd_flow_fit(&f, &td, (int)n, th, x, NULL, &err)) { fprintf(stderr, "%s: fit: %s\n", t->name, err.msg); return 1; }
            memset(&sup, 0, sizeof sup);
            for (i = 0; i < t->d; i++) { lo[i] = t->lo; hi[i] = t->hi; }
            if (t->hi > t->lo) { sup.lo = lo; sup.hi = hi; }
            for (o = 1; o <= nobs; o++) {
                ppd_array ref;
                float xo[10];
                ppd_c2st_desc cd;
                snprintf(path, sizeof path, "%s/%s/num_observation_%d/observation.csv", dir, t->name, o);
                if (read_csv_row(path, xo, t->l)) { fprintf(stderr, "cannot read %s\n", path); return 1; }
                snprintf(path, sizeof path, "%s/%s/num_observation_%d/reference_posterior_samples.npy", dir, t->name, o);
                if (ppd_npy_load(path, &ref, NULL, &err)) { fprintf(stderr, "%s: %s\n", path, err.msg); return 1; }
                if (ref.ndim != 2 || (int)ref.shape[1] != t->d || (long)ref.shape[0] < nc) { fprintf(stderr, "%s: bad shape\n", path); return 1; }
                if (ppd_flow_sample(&f, xo, nc, &rng, t->hi > t->lo ? &sup : NULL, smp, NULL, NULL, 1, &err)) {
                    fprintf(stderr, "%s: sample: %s\n", t->name, err.msg); return 1;
                }
                memset(&cd, 0, sizeof cd);
                cd.seed = 1; cd.max_epochs = 200;
                if (ppd_c2st(ref.data, nc, smp, nc, t->d, &cd, &accs[o - 1], NULL, &err)) { fprintf(stderr, "c2st: %s\n", err.msg); return 1; }
                sum += accs[o - 1];
                ppd_array_free(&ref, NULL);
            }
            printf("| %s | %ld | %.3f |", t->name, n, sum / nobs);
            for (o = 0; o < nobs; o++) printf(" %.3f", accs[o]);
            printf(" |\n");
            fflush(stdout);
            fprintf(stderr, "%s n=%ld: %.0f CPU-s\n", t->name, n, (double)(clock() - c0) / CLOCKS_PER_SEC);
            ppd_flow_destroy(&f);
            free(th); free(x); free(smp);
        }
    }
    return 0;
}
