#include "cli.h"
#include <math.h>
/* ppdsbi c2st --a S1.npy --b S2.npy: classifier two-sample test between two
   sample sets (n, D) (e.g. ppdsbi posterior vs ppdsbi mcmc for one
   spectrum); prints the cross-validated accuracy (0.5 = indistinguishable,
   1 = disjoint) and the per-fold values. Unequal sizes: the larger set is
   cut to the smaller (first rows), so that 0.5 is the chance level. */
int cli_c2st(int argc, char **argv) {
    const char *pa = NULL, *pb = NULL;
    long seed = 0, nmax = 0;
    int folds = 5, epochs = 0, threads = 1, rc = CLI_OK, k;
    ppd_array a, b;
    ppd_err e;
    ppd_c2st_desc cd;
    cli_progress prog;
    double acc, fa[100];
    long na, nb, n, D;
    const cli_opt opts[] = {
        { "--a", CLI_STR, &pa, "S1.npy: samples (n, D), the reference (z-scoring uses it) [required]" },
        { "--b", CLI_STR, &pb, "S2.npy: samples (m, D) [required]" },
        { "--folds", CLI_INT, &folds, "cross-validation folds (default 5)" },
        { "--max-epochs", CLI_INT, &epochs, "classifier epochs cap (default 1000; early stopping)" },
        { "-n", CLI_LONG, &nmax, "use at most n rows of each (default all)" },
        { "--seed", CLI_LONG, &seed, "seed (default 0)" },
        { "--threads", CLI_INT, &threads, "GEMM threads (default 1)" },
        { NULL, CLI_STR, NULL, NULL } };
    memset(&a, 0, sizeof a); memset(&b, 0, sizeof b);
    if ((rc = cli_args("c2st", "classifier two-sample test (accuracy 0.5 = same distribution)", argc, argv, opts)) != CLI_CONTINUE) return rc;
    rc = CLI_OK;
    if (!pa || !pb) { fprintf(stderr, "ppdsbi c2st: --a and --b are required\n"); return CLI_USAGE; }
    if (folds < 2 || folds > 100 || epochs < 0 || nmax < 0 || threads < 1 || threads > 256) {
        fprintf(stderr, "ppdsbi c2st: want --folds 2..100, --max-epochs >= 0, -n >= 0, --threads 1..256\n"); return CLI_USAGE;
    }
    if (ppd_npy_load(pa, &a, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi c2st: %s: %s\n", pa, e.msg); return cli_exit_for(e.status); }
    if (ppd_npy_load(pb, &b, NULL, &e) != PPD_OK) { fprintf(stderr, "ppdsbi c2st: %s: %s\n", pb, e.msg); rc = cli_exit_for(e.status); goto done; }
    if (a.ndim != 2 || b.ndim != 2 || a.shape[1] != b.shape[1] || a.shape[1] < 1) {
        fprintf(stderr, "ppdsbi c2st: want two 2-d arrays (n, D) with the same D; got %d-d and %d-d\n", a.ndim, b.ndim);
        rc = CLI_BAD_INPUT; goto done;
    }
    D = (long)a.shape[1]; na = (long)a.shape[0]; nb = (long)b.shape[0];
    n = na < nb ? na : nb;
    if (nmax > 0 && nmax < n) n = nmax;
    if (n < 2L * folds) { fprintf(stderr, "ppdsbi c2st: %ld rows; want at least 2 x folds = %d in each\n", n, 2 * folds); rc = CLI_BAD_INPUT; goto done; }
    if (na != nb && nmax == 0) fprintf(stderr, "ppdsbi c2st: %ld and %ld rows: using the first %ld of each\n", na, nb, n);
    {
        size_t i;
        for (i = 0; i < (size_t)n * (size_t)D; i++)
            if (!isfinite(a.data[i]) || !isfinite(b.data[i])) {
                fprintf(stderr, "ppdsbi c2st: %s row %lu column %lu is NaN/Inf\n", !isfinite(a.data[i]) ? pa : pb,
                        (unsigned long)(i / (size_t)D), (unsigned long)(i % (size_t)D));
                rc = CLI_BAD_INPUT; goto done;
            }
    }
    memset(&cd, 0, sizeof cd);
    cd.n_folds = folds; cd.max_epochs = epochs; cd.seed = (uint64_t)seed; cd.n_threads = threads;
    cd.logger = cli_logger(&prog);
    if (ppd_c2st(a.data, n, b.data, n, (int)D, &cd, &acc, fa, &e) != PPD_OK) {
        fprintf(stderr, "ppdsbi c2st: %s\n", e.msg); rc = cli_exit_for(e.status); goto done;
    }
    printf("c2st accuracy %.4f  (%ld vs %ld samples, D = %ld, %d folds:", acc, n, n, D, folds);
    for (k = 0; k < folds; k++) printf(" %.4f", fa[k]);
    printf(")\n0.5 = indistinguishable; the accuracy's sd from the test rows alone is %.4f\n", sqrt(0.25 / (2.0 * n)));
done:
    ppd_array_free(&a, NULL); ppd_array_free(&b, NULL);
    return rc;
}
