# Quick start: `make demo` runs the main job, `make test` runs the tests.
# Both bootstrap .venv themselves. torch is installed first and pinned, so
# pip takes the CPU build that lies on disk instead of pulling a CUDA one.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out
PROFILE ?= quick
# collection cells on Ray for the demo (selfpose run --workers N); 1: one process, no Ray. On 2 cores one
# process is faster: 2 cells took 272 s against 219 s (its last scene, the clutter, runs alone; docs/scale.md)
WORKERS ?= 1

.PHONY: venv demo test test-isa browser bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (selfpose needs Python 3.11)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	@touch $@

demo: $(STAMP)
	$(BIN)/selfpose run --profile $(PROFILE) --out $(OUT) $(if $(filter-out 1,$(WORKERS)),--workers $(WORKERS))

test: $(STAMP) browser
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/python -m pytest -q
	$(MAKE) --no-print-directory test-isa

# The tests that train networks (marked trains_networks) once more on a second CPU code path, so that
# none passes only on the CPU it was written on: AVX2 where this CPU has more (AVX-512, AMX), else
# PyTorch's and oneDNN's plainest kernels. Trained weights differ between code paths; the assertions must not.
test-isa: $(STAMP)
	@native=$$($(BIN)/python -c "import torch; print(torch.backends.cpu.get_cpu_capability())"); \
	if [ "$$native" = AVX2 ] || [ "$$native" = DEFAULT ]; then aten=default; onednn=SSE41; else aten=avx2; onednn=AVX2; fi; \
	echo "tests that train networks, again on the $$aten code path (this CPU: $$native)"; \
	ATEN_CPU_CAPABILITY=$$aten ONEDNN_MAX_CPU_ISA=$$onednn $(BIN)/python -m pytest -q -m trains_networks

# Headless Chromium for the report's browser test (tests/test_report.py): Debian's
# packages, installed once as root; never fails, the test says why it skipped.
BROWSER_PACKAGES := chromium chromium-driver
browser:
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing $(BROWSER_PACKAGES) for the report's browser test"; \
	    export DEBIAN_FRONTEND=noninteractive; \
	    apt-get install -y -qq $(BROWSER_PACKAGES) >/dev/null 2>&1 || \
	      { apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq $(BROWSER_PACKAGES) >/dev/null 2>&1; } || \
	      echo "warning: could not install $(BROWSER_PACKAGES); the browser test will skip"; \
	  else \
	    echo "warning: chromium missing and apt-get needs root; the browser test will try, then skip"; \
	  fi; \
	fi

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_render.py

clean:
	rm -rf $(OUT) .pytest_cache
