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
   Usage: build/sbibm_tasks [--tasks=NAME,NAME] [DIR] [n_obs] [n_c2st] [budgets...]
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

int main(int argc, char **argv) {
    const char *only = NULL, *dir;
    int nobs, nc, nb = 0, ib, it, o, i;
    long budgets[8];
    char path[1024];
    ppd_err err;
    if (argc > 1 && !strncmp(argv[1], "--tasks=", 8)) { only = argv[1] + 8; argc--; argv++; }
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
        for (ib = 0; ib < nb; ib++) {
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
