# ppdsbi: single-header SBI for disk-wind line profiles.
#   make            build the header and the CLI (build/ppdsbi)
#   make test       C tests, the C++ build of the implementation, ASan+UBSan run
#   make demo       the main job: simulate -> train -> posterior -> SBC -> figures
#   make bench      one JSON line per figure (peers from ../shared/bench when available)
SHELL   := /bin/bash
CC      ?= cc
CXX     ?= g++
CSTD    := -std=c99
WARN    := -Wall -Wextra -Wpedantic -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes -Wvla -Wundef -Wcast-qual
CXXWARN := -std=c++11 -Wall -Wextra -Wpedantic -Werror -Wshadow -Wcast-qual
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
# tools/degeneracy.c: how well the profile separates each parameter)
ANALYSIS  := build/calib_sim build/degeneracy build/inject_sbc
examples: $(EXAMPLES) build/embed $(ANALYSIS)

ppdsbi.h: $(SRC_PARTS) tools/amalgamate.sh
	@./tools/amalgamate.sh

build:
	@mkdir -p build

build/ppdsbi: ppdsbi.h $(CLI_SRC) tools/cli.h | build
	$(CC) $(CFLAGS_ALL) -Itools -o $@ $(CLI_SRC) $(LIBS)

build/test_all: ppdsbi.h $(TEST_SRC) tests/pt.h tests/suites.def | build
	$(CC) $(CFLAGS_ALL) -o $@ $(TEST_SRC) $(LIBS)

build/test_san: ppdsbi.h $(TEST_SRC) tests/pt.h tests/suites.def | build
	$(CC) $(CSTD) $(WARN) $(SAN) $(DET) $(OMP) -o $@ $(TEST_SRC) $(LIBS)

# The implementation compiled as C++ (tests/test_impl.c as C++), the rest as C.
build/test_cxx: ppdsbi.h $(TEST_SRC) tests/pt.h tests/suites.def | build
	@mkdir -p build/cxx
	$(CXX) -x c++ $(CXXWARN) $(OPT) $(DET) $(OMP) -c tests/test_impl.c -o build/cxx/impl.o
	$(CC) $(CFLAGS_ALL) -DPT_NO_IMPL -c tests/main.c -o build/cxx/main.o
	for f in $(filter-out tests/test_impl.c tests/main.c,$(TEST_SRC)); do \
	  $(CC) $(CFLAGS_ALL) -c $$f -o build/cxx/$$(basename $$f .c).o || exit 1; done
	$(CXX) $(OMP) -o $@ build/cxx/*.o $(LIBS)

# Compile-only checks: PPDSBI_STATIC in two TUs linked together; C++ example.
build/static_ab: tests/static_a.c tests/static_b.c ppdsbi.h | build
	$(CC) $(CFLAGS_ALL) -o $@ tests/static_a.c tests/static_b.c $(LIBS)
	./$@

build/embed: examples/embed.cpp ppdsbi.h | build
	$(CXX) $(CXXWARN) $(OPT) $(OMP) -o $@ $< $(LIBS)

build/%: examples/%.c ppdsbi.h | build
	$(CC) $(CFLAGS_ALL) -o $@ $< $(LIBS)

$(ANALYSIS): build/%: tools/%.c ppdsbi.h | build
	$(CC) $(CFLAGS_ALL) -o $@ $< $(LIBS)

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
	@$(MAKE) --no-print-directory -j2 all examples shared build/test_all build/static_ab build/test_cxx build/test_san
	@./tools/run_tests.sh

test-c: build/test_all build/ppdsbi
	./build/test_all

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
# a noisy observational training set, SBC with the nuisances on, then
# observe -> posterior -> ppc for every spectrum (~30 min on 2 cores).
OBSERVED ?= ../shared/observed/oi6300_spectra
observed: all
	./examples/fit_observed.sh $(OBSERVED) observed-out

clean:
	rm -rf build

.PHONY: shared all examples test test-c asan cxx bench clean fuzz check-symbols demo paper observed

# tools/bench.h: the clocks and the median that the benches and degeneracy share
$(BENCHES) build/degeneracy: tools/bench.h
