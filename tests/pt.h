/* pt.h - a tiny explicit-registration test harness (greatest/minctest style).
   A test is `static void test_x(pt *t)`; checks: PT_CHECK, PT_OK, PT_NEAR,
   PT_EQ_STATUS. Suites are listed in tests/suites.def. Run with
   `--filter substr` (suite or test name) or `--list`. Ends with
   "N passed, N failed" and exits nonzero on failure.                     */
#ifndef PT_H
#define PT_H
#include <stdio.h>
#include <string.h>
#include <math.h>

#if defined(__GNUC__) || defined(__clang__)
#define PT__UNUSED __attribute__((unused))
#else
#define PT__UNUSED
#endif

typedef struct pt {
    const char *name;
    int checks, failures;
} pt;

/* Set by --quick (the C++ and sanitizer runs): heavy tests (training to
   convergence, large sweeps) shrink or skip; the plain C run does them all. */
extern int pt_quick;
/* Set by --long (`make test-long`): the validation runs whose sizes take
   many minutes (the README's encoder R^2 table); the default run uses
   their quick sizes. */
extern int pt_long;
/* Run a shell command; a leading "./build/ppdsbi" becomes $PPDSBI_BIN when
   set (the CLI of another build). Returns the exit status, -1 if it did
   not exit normally. */
int pt_cli(const char *cmd);

typedef void (*pt_fn)(pt *t);
typedef struct pt_case { const char *name; pt_fn fn; } pt_case;

#define PT_CHECK(t, c) pt__check((t), (c) != 0, __FILE__, __LINE__, #c)
#define PT_OK(t, s) pt__status((t), (int)(s), 0, __FILE__, __LINE__, #s)
#define PT_EQ_STATUS(t, s, want) pt__status((t), (int)(s), (int)(want), __FILE__, __LINE__, #s)
/* pass when |got - want| <= atol + rtol * |want| (and both finite) */
#define PT_NEAR(t, got, want, rtol, atol) \
    pt__near((t), (double)(got), (double)(want), (rtol), (atol), __FILE__, __LINE__, #got)
#define PT_MSG(t, ...) do { printf("    [%s] ", (t)->name); printf(__VA_ARGS__); printf("\n"); } while (0)

PT__UNUSED static int pt__check(pt *t, int ok, const char *file, int line, const char *expr) {
    t->checks++;
    if (!ok) { t->failures++; printf("    FAIL %s:%d: %s  [%s]\n", file, line, expr, t->name); }
    return ok;
}
PT__UNUSED static int pt__status(pt *t, int got, int want, const char *file, int line, const char *expr) {
    t->checks++;
    if (got != want) {
        t->failures++;
        printf("    FAIL %s:%d: %s returned %d, want %d  [%s]\n", file, line, expr, got, want, t->name);
        return 0;
    }
    return 1;
}
PT__UNUSED static int pt__near(pt *t, double got, double want, double rtol, double atol,
                    const char *file, int line, const char *expr) {
    int ok = isfinite(got) && isfinite(want) && fabs(got - want) <= atol + rtol * fabs(want);
    t->checks++;
    if (!ok) {
        t->failures++;
        printf("    FAIL %s:%d: %s = %.10g, want %.10g (rtol %g, atol %g)  [%s]\n",
               file, line, expr, got, want, rtol, atol, t->name);
    }
    return ok;
}
#endif
