# ppdsbi: single-header SBI for disk-wind line profiles.
#   make            build the header and the CLI (build/ppdsbi)
#   make test       C tests, the C++ build of the implementation, ASan+UBSan run
#   make demo       the main job: simulate -> train -> posterior -> SBC -> figures
#   make bench      one JSON line per figure (peers from ../shared/bench when available)
SHELL   := /bin/bash
CC      ?= cc
CXX     ?= g++
CSTD    := -std=c99
WARN    := -Wall -Wextra -Wpedantic -Werror -Wdouble-promotion -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Wvla -Wundef -Wcast-qual
CXXWARN := -std=c++11 -Wall -Wextra -Wpedantic -Werror -Wdouble-promotion -Wshadow -Wcast-qual
OMP     ?= -fopenmp
# -march=native where the compiler takes it: the GEMM kernels use AVX-512/AVX2
# (4x faster encoder training than generic x86-64). Portable binaries: make NATIVE=
NATIVE  ?= $(shell $(CC) -march=native -E -x c /dev/null >/dev/null 2>&1 && echo -march=native)
OPT     ?= -O2 -g $(NATIVE)
DET     := -ffp-contract=off
CFLAGS_ALL := $(CSTD) $(WARN) $(OPT) $(DET) $(OMP)
SAN     := -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=all
BENCHOPT ?= -O3 -march=native
LIBS    := -lm

SRC_PARTS := $(sort $(wildcard src/*.h))
TEST_SRC  := $(sort $(wildcard tests/test_*.c)) tests/main.c
CLI_SRC   := $(sort $(wildcard tools/cli_*.c)) tools/ppdsbi.c
EXAMPLES  := $(patsubst examples/%.c,build/%,$(wildcard examples/*.c))
BENCHES   := $(patsubst tools/bench_%.c,build/bench_%,$(wildcard tools/bench_*.c))

all: ppdsbi.h build/ppdsbi

# The examples are documentation that `make test` compiles.
# analysis tools (tools/calib_sim.c: prior-predictive calibration table;
# tools/degeneracy.c: how well the profile separates each parameter;
# tools/calib_defaults.c: held-out SBC of flow options, docs/calibration.md)
ANALYSIS  := build/calib_sim build/degeneracy build/inject_sbc build/calib_defaults
examples: $(EXAMPLES) build/embed $(ANALYSIS)

ppdsbi.h: $(SRC_PARTS) tools/amalgamate.sh
	@./tools/amalgamate.sh

build:
	@mkdir -p build

build/ppdsbi: ppdsbi.h $(CLI_SRC) tools/cli.h | build
	$(CC) $(CFLAGS_ALL) -Itools -o $@ $(CLI_SRC) $(LIBS)

# The test binaries are linked from one object per test file, so that
# make -j2 compiles them in parallel and an edit recompiles one file:
# build/obj/c (the C build), build/obj/san (ASan+UBSan), and for test_cxx the
# C objects with the implementation (tests/test_impl.c) compiled as C++.
TEST_OBJ   := $(patsubst tests/%.c,build/obj/c/%.o,$(TEST_SRC))
SAN_OBJ    := $(patsubst tests/%.c,build/obj/san/%.o,$(TEST_SRC))
CXX_OBJ    := $(filter-out build/obj/c/test_impl.o,$(TEST_OBJ)) build/obj/cxx/test_impl.o
TEST_DEPS  := ppdsbi.h tests/pt.h tests/suites.def
build/obj/c/%.o: tests/%.c $(TEST_DEPS)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_ALL) -c $< -o $@
build/obj/san/%.o: tests/%.c $(TEST_DEPS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(WARN) $(SAN) $(DET) $(OMP) -c $< -o $@
build/obj/cxx/test_impl.o: tests/test_impl.c ppdsbi.h
	@mkdir -p $(@D)
	$(CXX) -x c++ $(CXXWARN) $(OPT) $(DET) $(OMP) -c $< -o $@

build/test_all: $(TEST_OBJ) | build
	$(CC) $(CFLAGS_ALL) -o $@ $(TEST_OBJ) $(LIBS)

build/test_san: $(SAN_OBJ) | build
	$(CC) $(SAN) $(OMP) -o $@ $(SAN_OBJ) $(LIBS)

build/test_cxx: $(CXX_OBJ) | build
	$(CXX) $(OMP) -o $@ $(CXX_OBJ) $(LIBS)

# Compile-only checks: PPDSBI_STATIC in two TUs linked together; C++ example.
build/static_ab: tests/static_a.c tests/static_b.c ppdsbi.h | build
	$(CC) $(CSTD) $(WARN) -O0 $(DET) $(OMP) -o $@ tests/static_a.c tests/static_b.c $(LIBS)
	./$@

build/embed: examples/embed.cpp ppdsbi.h | build
	$(CXX) $(CXXWARN) $(OPT) $(OMP) -o $@ $< $(LIBS)

build/%: examples/%.c ppdsbi.h | build
	$(CC) $(CFLAGS_ALL) -o $@ $< $(LIBS)

$(ANALYSIS): build/%: tools/%.c ppdsbi.h | build
	$(CC) $(CFLAGS_ALL) -o $@ $< $(LIBS)

# `make test` only compiles the examples and analysis tools (nothing runs
# them): at -O0 in build/check/, which takes a third of the CPU time of -O2,
# with the same warnings. `make examples` builds the optimised ones in build/.
CHECKS := $(patsubst examples/%.c,build/check/%,$(wildcard examples/*.c)) \
          $(patsubst build/%,build/check/%,$(ANALYSIS)) build/check/embed build/check/noomp
CHECKOPT := -O0 $(DET) $(OMP)
checks: $(CHECKS)
build/check/embed: examples/embed.cpp ppdsbi.h | build
	@mkdir -p build/check
	$(CXX) $(CXXWARN) $(CHECKOPT) -o $@ $< $(LIBS)
# without OpenMP the pragmas vanish: what only they read must not warn (make OMP=)
build/check/noomp: ppdsbi.h | build
	@mkdir -p build/check
	printf '#define PPDSBI_IMPLEMENTATION\n#include "ppdsbi.h"\n' | $(CC) $(CSTD) $(WARN) -fsyntax-only -I. -x c -
	printf '#define PPDSBI_IMPLEMENTATION\n#include "ppdsbi.h"\n' | $(CXX) $(CXXWARN) -fsyntax-only -I. -x c++ -
	@touch $@
build/check/%: examples/%.c ppdsbi.h | build
	@mkdir -p build/check
	$(CC) $(CSTD) $(WARN) $(CHECKOPT) -o $@ $< $(LIBS)
build/check/%: tools/%.c ppdsbi.h | build
	@mkdir -p build/check
	$(CC) $(CSTD) $(WARN) $(CHECKOPT) -o $@ $< $(LIBS)

build/bench_%: tools/bench_%.c ppdsbi.h | build
	$(CC) $(CSTD) $(WARN) $(BENCHOPT) $(OMP) -Itools -o $@ $< $(LIBS)

# The shared library behind the Python package (python/ppdsbi, ctypes):
# the header's implementation plus the flat API of python/ppdsbi_capi.c.
SHLIB := build/libppdsbi$(if $(filter Darwin,$(shell uname -s)),.dylib,.so)
shared: $(SHLIB)
$(SHLIB): ppdsbi.h python/ppdsbi_capi.c | build
	$(CC) $(CFLAGS_ALL) -fPIC -shared -o $@ python/ppdsbi_capi.c $(LIBS)

# `make test` is what .ci/run and the README use.
test:
	@$(MAKE) --no-print-directory -j2 all checks shared build/test_all build/static_ab build/test_cxx build/test_san
	@./tools/run_tests.sh

test-c: build/test_all build/ppdsbi
	./build/test_all

# The long validation sizes (the README's encoder R^2 table): tens of minutes.
test-long: build/test_all build/ppdsbi examples shared
	./build/test_all --long

asan: build/test_san build/ppdsbi
	./build/test_san

cxx: build/test_cxx
	./build/test_cxx

bench: $(BENCHES) build/ppdsbi
	@./tools/run_bench.sh $(BENCHES)

# libFuzzer targets tests/fuzz/fuzz_*.c (clang), FUZZ_SECONDS each.
FUZZ_SECONDS ?= 60
fuzz: ppdsbi.h
	FUZZ_SECONDS=$(FUZZ_SECONDS) ./tools/fuzz.sh

# No mutable globals, only ppd_-prefixed exported functions (nm).
check-symbols: ppdsbi.h
	./tools/check_symbols.sh

# The main job: simulate -> train -> posterior -> SBC -> figures in demo-out/
# (a few minutes on 2 cores). `make paper`: the paper's configuration (hours;
# resumes by skipping finished steps). See tools/cli_demo.c.
demo: all
	./build/ppdsbi demo --out demo-out

paper: all
	./build/ppdsbi demo --paper --out paper-out

# The observed [O I] spectra (../shared/observed, not in the repository):
# two noisy observational training sets (echelle and X-shooter grids), SBC
# with the nuisances on (held out and through observe), then
# observe -> posterior -> ppc for every spectrum (see examples/fit_observed.sh).
OBSERVED ?= ../shared/observed/oi6300_spectra
observed: all build/inject_sbc
	./examples/fit_observed.sh $(OBSERVED) observed-out

clean:
	rm -rf build

.PHONY: shared all examples checks test test-c test-long asan cxx bench clean fuzz check-symbols demo paper observed

# tools/bench.h: the clocks and the median that the benches and degeneracy share
$(BENCHES) build/degeneracy: tools/bench.h
