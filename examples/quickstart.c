/* The header's QUICK START as a program: simulate from the prior, train an
   encoder + flow at toy size, sample the posterior of one held-out spectrum.
   Runs in well under a minute on 2 cores (toy sizes; `make demo` is the real
   job). Usage: build/quickstart [N]                                        */
#define PPDSBI_IMPLEMENTATION
#include "../ppdsbi.h"

#define CHECK(call) do { if ((call) != PPD_OK) { \
    fprintf(stderr, "%s failed: %s: %s\n", #call, ppd_status_str(err.status), err.msg); return 1; } } while (0)

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 600, i;
    int d = 9, l = 250, j;
    ppd_err err;
    ppd_model m;
    ppd_model_desc md;
    ppd_sbi_desc sd;
    ppd_sbi_model post;
    ppd_dataset ds;
    ppd_rng rng;
    float *theta, *x, samples[2000 * 9], map[9];
    double mean[9] = {0};

    ppd_err_clear(&err);
    memset(&md, 0, sizeof md);
    md.line.n_bins = l;                       /* zero fields = the paper's defaults */
    CHECK(ppd_model_init(&m, &md, &err));
    theta = (float *)malloc((size_t)(n + 1) * d * sizeof *theta);
    x = (float *)malloc((size_t)(n + 1) * l * sizeof *x);
    if (!theta || !x) return 1;
    CHECK(ppd_simulate_dataset(&m, 42, 0, n + 1, 2, theta, x, NULL, NULL, &err));

    ds.n = (int)n; ds.d = d; ds.l = l; ds.theta = theta; ds.x = x;   /* row n is held out */
    memset(&sd, 0, sizeof sd);
    sd.seed = 1; sd.n_threads = 2;
    sd.enc.filters[0] = 8; sd.enc.filters[1] = 16; sd.enc.filters[2] = 32;
    sd.enc_train.epochs = 5;
    sd.flow_train.max_epochs = 30;
    CHECK(ppd_sbi_train(&post, &ds, &sd, NULL, &err));

    ppd_rng_seed(&rng, 7, 0);
    CHECK(ppd_sbi_posterior_sample(&post, x + (size_t)n * l, 2000, &rng, samples, NULL, NULL, 1, &err));
    CHECK(ppd_sbi_map(&post, x + (size_t)n * l, 2000, 0, &rng, map, NULL, 1, &err));
    for (i = 0; i < 2000; i++) for (j = 0; j < d; j++) mean[j] += (double)samples[i * d + j] / 2000.0;
    printf("%-10s %10s %10s %10s\n", "param", "truth", "post.mean", "MAP");
    for (j = 0; j < d; j++)
        printf("%-10s %10.4g %10.4g %10.4g\n", ppd_param(j)->name, (double)theta[n * d + j], mean[j], (double)map[j]);
    ppd_sbi_destroy(&post);
    free(theta); free(x);
    return 0;
}
