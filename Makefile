# The two commands of the README: `make demo` and `make test` (`make lint` is the first half of `make test`).
# Each bootstraps .venv when it is missing (or when the requirements change).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo_out

.PHONY: demo test lint bench clean venv colcon-tools

$(STAMP): requirements.txt requirements-dev.txt requirements-learned.txt requirements-batch.txt setup.py pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements-dev.txt
	$(PY) -m pip install -q -r requirements-batch.txt
	$(PY) -m pip install -q --no-deps depth-anything-3==0.1.1
	$(PY) -m pip install -q --no-deps -r requirements-learned.txt
	$(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

# The optional C++/OpenMP rasterizer: rebuilt when its sources change. For a user a failed build
# only means the pure-PyTorch reference rasterizer is used (with a warning; rm .venv/.cpp_ext to
# retry); under CI (PANOIMAGER_CI=1, set by .ci/run) it fails the run: ~50 tests would skip.
CSRC := $(wildcard panoimager_ros/splat/csrc/*)
EXT_STAMP := $(VENV)/.cpp_ext
$(EXT_STAMP): $(STAMP) $(CSRC)
	@if $(PY) -m panoimager_ros.splat.build_ext; then :; \
	elif [ "$(PANOIMAGER_CI)" = 1 ]; then \
		echo "make: the C++ kernels did not build (PANOIMAGER_CI=1: failing)" >&2; exit 1; \
	else \
		echo "make: WARNING: the C++ kernels did not build; the slower PyTorch reference runs instead" \
		     "and their tests skip (rm $(EXT_STAMP) to retry)" >&2; \
	fi
	@touch $(EXT_STAMP)

# ROS 2 interface packages that the registry's wheels lack (tf2_msgs, for the node's TF), built
# with rosidl from tools/interfaces/ into the venv by tools/build_ros_interfaces.py (about 30-40 s
# on 2 cores; skipped while installed and current). For a user a failed build is a warning (the
# tests that need tf2_msgs skip; rm .venv/.ros_interfaces to retry); under CI (PANOIMAGER_CI=1,
# set by .ci/run) it fails the run.
IFACE_SRC := tools/build_ros_interfaces.py $(shell find tools/interfaces -type f 2>/dev/null)
IFACE_STAMP := $(VENV)/.ros_interfaces
$(IFACE_STAMP): $(STAMP) requirements-interfaces.txt $(IFACE_SRC)
	@if $(PY) -m pip install -q -r requirements-interfaces.txt && $(PY) tools/build_ros_interfaces.py --venv $(VENV); \
	then :; \
	elif [ "$(PANOIMAGER_CI)" = 1 ]; then \
		echo "make: the ROS interface packages (tf2_msgs) did not build (PANOIMAGER_CI=1: failing)" >&2; exit 1; \
	else \
		echo "make: WARNING: the ROS interface packages (tf2_msgs) did not build; the node publishes no TF" \
		     "and the tests that need tf2_msgs skip (rm $(IFACE_STAMP) to retry)" >&2; \
	fi
	@touch $(IFACE_STAMP)

venv: $(EXT_STAMP) $(IFACE_STAMP)

demo: $(EXT_STAMP)
	$(PY) -m panoimager_ros.demo -o $(DEMO_OUT)

# colcon (requirements-colcon.txt) for test/test_colcon_build.py: `colcon build` of this package into a
# temporary workspace and its installed node started. Installed beside the venv (pip --target), never into
# it, so colcon's own setuptools and pytest plugins cannot change the project's environment.
COLCON_TOOLS := .colcon-tools
COLCON_STAMP := $(COLCON_TOOLS)/.installed
$(COLCON_STAMP): requirements-colcon.txt $(STAMP)
	rm -rf $(COLCON_TOOLS)
	$(PY) -m pip install -q --target $(COLCON_TOOLS) -r requirements-colcon.txt
	@touch $(COLCON_STAMP)

colcon-tools: $(COLCON_STAMP)

# The style and typing rules (pyproject.toml): ruff, then mypy (strict for core/, geometry/, io/).
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m mypy

# pytest exits 5 when it collects no test: that is a broken suite, so say so and fail. The tests of
# prior/ and io/ run under coverage.py (branch coverage of those two packages by their own tests,
# settings in pyproject.toml; its report, with the lines no test reaches, follows the tests); the
# rest runs untraced, so the trace slows only that part.
test: $(EXT_STAMP) $(IFACE_STAMP) $(COLCON_STAMP) lint
	@$(PY) -m pytest -q test --ignore=test/prior --ignore=test/io; rc=$$?; \
	$(PY) -m coverage run -m pytest -q test/prior test/io; rc2=$$?; \
	for r in $$rc $$rc2; do if [ $$r -eq 5 ]; then echo "make test: pytest collected no tests (exit 5) - failing"; fi; done; \
	$(PY) -m coverage report || true; \
	if [ $$rc -ne 0 ]; then exit $$rc; fi; exit $$rc2

bench: $(EXT_STAMP)
	$(PY) -m panoimager_ros.cli bench -o bench_out

clean:
	rm -rf $(VENV) $(COLCON_TOOLS) $(DEMO_OUT) bench_out build *.egg-info .mypy_cache .ruff_cache
