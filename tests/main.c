/* Test runner: every suite of tests/suites.def, in order. */
#include "pt.h"
#include <stdlib.h>
#include <time.h>

#define PT_SUITE(name) extern const pt_case pt_suite_##name[];
#include "suites.def"
#undef PT_SUITE

/* Sanitizer builds always run the quick sizes: the full enc/r2_simulated
   training would take an hour under ASan. */
#if defined(__SANITIZE_ADDRESS__)
int pt_quick = 1;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
int pt_quick = 1;
#else
int pt_quick = 0;
#endif
#else
int pt_quick = 0;
#endif

typedef struct { const char *name; const pt_case *cases; } pt_suite;
static const pt_suite suites[] = {
#define PT_SUITE(name) { #name, pt_suite_##name },
#include "suites.def"
#undef PT_SUITE
    { NULL, NULL }
};

int main(int argc, char **argv) {
    const char *filter = NULL;
    int list = 0, passed = 0, failed = 0, i;
    const pt_suite *s;
    clock_t c0;
    double cpu;
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--filter") && i + 1 < argc) filter = argv[++i];
        else if (!strcmp(argv[i], "--list")) list = 1;
        else if (!strcmp(argv[i], "--quick")) pt_quick = 1;
        else { fprintf(stderr, "usage: %s [--filter substr] [--list] [--quick]\n", argv[0]); return 1; }
    }
    for (s = suites; s->name; s++) {
        const pt_case *c;
        for (c = s->cases; c->name; c++) {
            char full[256];
            pt t;
            snprintf(full, sizeof full, "%s/%s", s->name, c->name);
            if (filter && !strstr(full, filter)) continue;
            if (list) { printf("%s\n", full); continue; }
            t.name = full; t.checks = 0; t.failures = 0;
            c0 = clock();
            c->fn(&t);
            /* CPU seconds of all threads: what a test costs a shared 2-core CI box */
            cpu = (double)(clock() - c0) / CLOCKS_PER_SEC;
            fflush(stdout);
            if (t.failures == 0 && t.checks > 0) { passed++; printf("ok   %s (%d checks, %.1f s cpu)\n", full, t.checks, cpu); }
            else { failed++; printf("FAIL %s (%d of %d checks failed, %.1f s cpu)\n", full, t.failures, t.checks, cpu); }
            fflush(stdout);
        }
    }
    if (!list) printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
