/* ppdsbi.h - v0.2.0 - simulation-based inference of protoplanetary-disk winds
   from forbidden-line spectra, in one C99 header.  Licence: see end of file.

   Do this:
       #define PPDSBI_IMPLEMENTATION
       #include "ppdsbi.h"
   in *one* C or C++ file; include it without the define everywhere else.
   Link with -lm (and -lopenblas with PPD_USE_OPENBLAS).

   This file is generated from src/ by tools/amalgamate.sh (`make ppdsbi.h`);
   edit the parts in src/, never this file, when working in the repository.
   Longer derivations and the measurements behind defaults are in docs/ of
   the repository: docs/wind.md (the wind solver), docs/calibration.md (the
   emission-model constants, posterior truncation), docs/networks.md (costs
   and speed of the encoder and the flow). Changes: README.md, CHANGELOG.

   What it is: the system of Nemer, Hahn, Li, Melchior & Goodman (SBI for
   [O I] 6300 disk-wind profiles): a magnetothermal MHD wind (Bai, Ye, Goodman
   & Yuan 2016) along straight field lines, an analytic [O I] emission and
   line-profile synthesizer, a tiny reverse-mode autodiff engine, a
   Spender-style encoder and a conditional MADE/MAF flow, with simulation-based
   calibration.

   QUICK START (simulate from the prior, train, sample a posterior)
       #define PPDSBI_IMPLEMENTATION
       #include "ppdsbi.h"
       ppd_err err; ppd_model m; ppd_sim_work w; ppd_model_desc md;
       ppd_sbi_desc sd; ppd_sbi_model post; ppd_rng rng;
       memset(&md, 0, sizeof md); md.line.n_bins = 1000;      zero = paper default
       ppd_model_init(&m, &md, &err);                          the 9-parameter model
       float *theta = malloc(N * 9 * sizeof *theta), *x = malloc(N * 1000 * sizeof *x);
       ppd_simulate_dataset(&m, 42, 0, N, 2, theta, x, NULL, NULL, &err);
       ppd_dataset ds = { N, 9, 1000, theta, x };               or your own (theta, x)
       memset(&sd, 0, sizeof sd); sd.seed = 1;                 encoder + MAF defaults
       if (ppd_sbi_train(&post, &ds, &sd, NULL, &err) != PPD_OK)
           fprintf(stderr, "%s: %s\n", ppd_status_str(err.status), err.msg);
       ppd_sbi_save(&post, "model.ppd", &err);                  atomic, checksummed
       float samples[1000 * 9], map[9];
       ppd_rng_seed(&rng, 7, 0);
       ppd_sbi_posterior_sample(&post, x_obs, 1000, &rng, samples, NULL, NULL, 1, &err);
       ppd_sbi_map(&post, x_obs, 10000, 0, &rng, map, NULL, 1, &err);
       ppd_sbi_destroy(&post);
   (Check every returned ppd_status; the exact argument lists are in each
   section below. The same steps from the shell: ppdsbi simulate / train /
   posterior / map / sbc / plot; `ppdsbi help`.)

   TABLE OF CONTENTS (grep for the tag; each finds both API and implementation)
     >>config   version, linkage, options
     >>core     ppd_status, ppd_err, allocator, RNG, logger
     >>io       .npy arrays, atomic writes, CRC-32, model files
     >>wind     ODE integrator (RK45) and the magnetothermal wind
     >>line     [O I] emission and line-profile synthesis
     >>model    9-parameter prior and the forward model ppd_simulate
     >>obs      observation model (LSF, grid, noise, nuisances), reading and
                reducing an observed spectrum onto a model grid
     >>gemm     sgemm (pure C blocked kernel or OpenBLAS)
     >>ad       reverse-mode autodiff tape, ops, Adam, 1Cycle, clipping
     >>enc      Spender-style spectrum encoder
     >>flow     conditional MADE / MAF
     >>emb      embedding nets (MLP / 1-D CNN) of the user's x, trained with the flow
     >>sbi      the pipeline: dataset -> encoder -> flow -> posterior, MAP
     >>sbc      calibration (SBC ranks, coverage, TARP), the MCMC reference
                sampler and C2ST
     >>plot     SVG figures (optional: PPD_NO_PLOT)

   OPTIONS (define before including the implementation)
     PPDSBI_STATIC         every public function becomes static
     PPD_API               linkage of public functions (default extern)
     PPD_ASSERT(x)         programmer-error check (default assert)
     PPD_MALLOC(sz,u) / PPD_REALLOC(p,sz,u) / PPD_FREE(p,u)
                           define all or none; back the run-time ppd_allocator
     PPD_USE_OPENBLAS      ppd_sgemm calls cblas_sgemm
     PPD_NO_SIMD           portable C GEMM kernel only (no AVX2 / AVX-512 /
                           NEON micro-kernels; these are otherwise picked at
                           run time from the CPU, whatever -march says)
     PPD_NO_CLONES         no GCC target_clones for the encoder / flow loops
     PPD_NO_PLOT           leave out >>plot (SVG figures, about a tenth of
                           the header): nothing else calls it, so a code
                           that only simulates and infers can drop it
     (OpenMP)              compile with -fopenmp to use the n_threads fields;
                           without it every loop runs serially

   LIFECYCLE: every struct lives in the caller's memory (stack, heap or
   another struct); the verb says whether it owns heap memory:
     ppd_X_init(&x, ...)      fills x, allocates nothing, nothing to release
                              (ppd_model_init, ppd_adam_init)
     ppd_X_create(&x, ...)    fills x and allocates what it owns (through the
     ppd_X_destroy(&x)        desc's ppd_allocator); destroy releases it and
                              may be called again (or on a zeroed x)
     ppd_X_free(&r)           releases the arrays of a result that a
                              computing or reading function filled
                              (ppd_wind_sol, ppd_array, ppd_svg, ppd_mcmc, ...)
   An object made by a verb of its own (ppd_sbi_train / _split / _load)
   is released with ppd_X_destroy as well.
   ERRORS: every public function that can fail returns ppd_status (PPD_OK ==
   0) and takes a last `ppd_err *err` (may be NULL) that gets a message
   naming the field / index / file at fault. Where calls are chained, the
   object keeps the error instead, so that a sequence is checked once: the
   autodiff tape (ppd_ad_*: the first failing op is remembered and later
   ops do nothing; ppd_ad_message), the optimiser step (ppd_adam: opt.err),
   SVG axes (ppd_plot_*: the axes' svg), and the byte builder / reader
   (ppd_buf_*: b.failed, ppd_rd_*: the reader's err). ppd_sgemm* and the
   evaluators of a solved wind (ppd_wind_eval*) return a status only; their
   failures are argument errors that the status names.
   THREADS: no mutable globals; one object per thread at a time; results are
   bitwise identical for the same seed, build and thread count on the same
   CPU (the kernels are picked per CPU ISA; see >>gemm).
*/
