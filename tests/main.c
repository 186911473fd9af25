/* Test runner: every suite of tests/suites.def, in order. */
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include "pt.h"
#include <stdlib.h>
#include <stdio.h>
#include <string.h>
#include <sys/wait.h>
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

static double pt__wall(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int pt_long = 0;

int pt_cli(const char *cmd0) {
    char cmd[4096];
    const char *bin = getenv("PPDSBI_BIN");
    int st;
    if (bin && !strncmp(cmd0, "./build/ppdsbi", 14)) snprintf(cmd, sizeof cmd, "%s%s", bin, cmd0 + 14);
    else snprintf(cmd, sizeof cmd, "%s", cmd0);
    st = system(cmd);
    if (st == -1) return -1;
    return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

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
    double cpu, wall, w0;
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--filter") && i + 1 < argc) filter = argv[++i];
        else if (!strcmp(argv[i], "--list")) list = 1;
        else if (!strcmp(argv[i], "--quick")) pt_quick = 1;
        else if (!strcmp(argv[i], "--long")) pt_long = 1;
        else { fprintf(stderr, "usage: %s [--filter substr] [--list] [--quick | --long]\n", argv[0]); return 1; }
    }
    if (pt_long && pt_quick) { fprintf(stderr, "--long and --quick exclude each other (sanitizer builds are always quick)\n"); return 1; }
    for (s = suites; s->name; s++) {
        const pt_case *c;
        for (c = s->cases; c->name; c++) {
            char full[256];
            pt t;
            snprintf(full, sizeof full, "%s/%s", s->name, c->name);
            if (filter && !strstr(full, filter)) continue;
            if (list) { printf("%s\n", full); continue; }
            t.name = full; t.checks = 0; t.failures = 0;
            c0 = clock(); w0 = pt__wall();
            c->fn(&t);
            /* CPU seconds of this process's threads (CLI runs in child processes
               show in the wall time only): what a test costs a 2-core CI box */
            cpu = (double)(clock() - c0) / CLOCKS_PER_SEC; wall = pt__wall() - w0;
            fflush(stdout);
            if (t.failures == 0 && t.checks > 0) { passed++; printf("ok   %s (%d checks, %.1f s cpu, %.1f s wall)\n", full, t.checks, cpu, wall); }
            else { failed++; printf("FAIL %s (%d of %d checks failed, %.1f s cpu, %.1f s wall)\n", full, t.failures, t.checks, cpu, wall); }
            fflush(stdout);
        }
    }
    if (!list) printf("%d passed, %d failed\n", passed, failed);
    return failed ? 1 : 0;
}
