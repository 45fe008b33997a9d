# The two commands of the README: `make demo` and `make test` (`make lint` is the first half of `make test`).
# Each bootstraps .venv when it is missing (or when the requirements change).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test lint bench clean venv

$(STAMP): requirements.txt requirements-dev.txt requirements-batch.txt setup.py pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	$(PY) -m pip install -q -r requirements-batch.txt
	$(PY) -m pip install -q --no-deps depth-anything-3==0.1.1
	$(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

# The optional C++/OpenMP rasterizer: rebuilt when its sources change. A failed build only
# means the pure-PyTorch reference rasterizer is used.
CSRC := $(wildcard panoimager_ros/splat/csrc/*)
EXT_STAMP := $(VENV)/.cpp_ext
$(EXT_STAMP): $(STAMP) $(CSRC)
	$(PY) -m panoimager_ros.splat.build_ext || true
	@touch $(EXT_STAMP)

venv: $(EXT_STAMP)

demo: $(EXT_STAMP)
	$(PY) -m panoimager_ros.demo -o $(DEMO_OUT)

# The style and typing rules (pyproject.toml): ruff, then mypy (strict for core/, geometry/, io/).
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

# pytest exits 5 when it collects no test: that is a broken suite, so say so and fail.
test: $(EXT_STAMP) lint
	@$(PY) -m pytest -q test; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5) - failing"; fi; exit $$rc

bench: $(EXT_STAMP)
	$(PY) -m panoimager_ros.cli bench -o bench_out

clean:
	rm -rf $(VENV) $(DEMO_OUT) bench_out build *.egg-info .mypy_cache .ruff_cache
