/* cli.h - shared pieces of the `ppdsbi` command-line tool: option parsing,
   exit codes, the progress logger. Include first in every tools/cli_*.c. */
#ifndef PPDSBI_CLI_H
#define PPDSBI_CLI_H
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 200809L
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "../ppdsbi.h"

/* Exit codes (documented in the README). */
enum { CLI_OK = 0, CLI_USAGE = 1, CLI_BAD_INPUT = 2, CLI_IO = 3, CLI_NUMERIC = 4 };

/* Map a library status to an exit code. */
int cli_exit_for(ppd_status s);

typedef enum { CLI_STR, CLI_INT, CLI_LONG, CLI_DBL, CLI_FLAG } cli_type;
typedef struct cli_opt {
    const char *name;     /* "--out" or "-n" */
    cli_type    type;
    void       *dest;     /* const char ** / int * / long * / double * / int * (flag -> 1) */
    const char *help;
} cli_opt;

/* Parse argv[0..argc) (argv[0] is the first option, not the command name)
   against opts (terminated by a {NULL} entry). Unknown options, missing
   values, malformed or non-finite numbers -> returns CLI_USAGE and writes
   the reason to err. --help / -h (when the table does not declare them)
   -> returns CLI_HELP. Pure: prints nothing, never exits. */
enum { CLI_HELP = -2, CLI_CONTINUE = -1 };
int cli_parse(int argc, char **argv, const cli_opt *opts, char *err, size_t errcap);
/* Print "usage: ppdsbi CMD [options]" and the option table to stderr. */
void cli_usage(const char *cmd, const char *summary, const cli_opt *opts);
/* The start of every command: parse; on --help print the usage to stdout
   and return CLI_OK; on a parse error print it and the usage to stderr and
   return CLI_USAGE; otherwise return CLI_CONTINUE. Use as
     if ((rc = cli_args("wind", summary, argc, argv, opts)) != CLI_CONTINUE) return rc; */
int cli_args(const char *cmd, const char *summary, int argc, char **argv, const cli_opt *opts);

/* A logger whose progress callback prints one updating line on stderr with
   rate and ETA (wall clock); messages go to stderr. */
typedef struct cli_progress {   /* one slot per task name: nested progress (epochs, batches) keeps its rate */
    struct { double t0; const char *what; long done0, last_done; } slot[4];
    int next, open_line;   /* open_line: slot+1 of a line not yet ended by a newline */
} cli_progress;
ppd_logger cli_logger(cli_progress *state);
double cli_now(void);   /* wall-clock seconds (monotonic) */

/* Observed spectra are user input: an empty array or NaN/Inf is bad input
   (exit 2) naming the spectrum and bin, not a numerical failure (exit 4).
   Returns CLI_OK or CLI_BAD_INPUT (message printed). */
int cli_check_spectra(const char *cmd, const char *path, const ppd_array *x, int M, int L);

/* Split "a,b,c" into at most max strings (pointers into buf, a copy of s
   truncated to cap). Returns the count; 0 for s == NULL. */
int cli_split_list(const char *s, char *buf, size_t cap, const char **out, int max);

/* Subcommands: argc/argv start after the command name. Each returns an exit code. */
int cli_wind(int argc, char **argv);
int cli_simulate(int argc, char **argv);
int cli_train(int argc, char **argv);
int cli_posterior(int argc, char **argv);
int cli_map(int argc, char **argv);
int cli_sbc(int argc, char **argv);
int cli_plot(int argc, char **argv);
int cli_demo(int argc, char **argv);
int cli_observe(int argc, char **argv);
int cli_ppc(int argc, char **argv);
/* posterior / map / ppc: refuse an X.npy whose X.json (from observe) names another grid, LSF or
   continuum windows (cont_fit models) than the model's meta, or, without an X.json, whose
   directory's meta.json (a simulated dataset) describes another observation model (message
   naming both); CLI_OK when there is neither. */
int cli_obs_check(const char *cmd, const char *model_meta, const char *xpath);
/* train: a dataset's meta.json "observation" block against its x (L), theta (D), names (NULL: unchecked),
   velocity grid and instrument kernel; CLI_OK without a block, else CLI_BAD_INPUT with a message naming both. */
int cli_obs_check_dataset(const char *cmd, const char *meta, const char *metapath, int D, int L, const char *const *names);
/* The observation model a meta.json text describes (CLI_OK or CLI_BAD_INPUT, printed). */
int cli_obs_model_from_meta(const char *cmd, const char *meta, ppd_obs_model *om);
/* X.npy -> X.json; whole file as a NUL-terminated malloc'ed string (NULL on failure). */
void cli_obs_json_path(const char *xpath, char *out, size_t cap);
char *cli_obs_slurp(const char *path);
int cli_mcmc(int argc, char **argv);
int cli_c2st(int argc, char **argv);
#endif
