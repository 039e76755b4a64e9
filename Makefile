# The two commands: `make demo` and `make test`. Both set the machine up first (scripts/setup.sh).
# `make test` runs `make lint` (ruff lint + format check, mypy; configured in pyproject.toml) before pytest.
PY := .venv/bin/python
OUT ?= out/demo
FRAMES ?= 3

.PHONY: setup demo test lint bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	@OUT=$(OUT) FRAMES=$(FRAMES) bash scripts/demo.sh

lint: setup
	@$(PY) -m ruff check .
	@$(PY) -m ruff format --check .
	@$(PY) -m mypy .

test: setup lint
	@$(PY) -m pytest -q

clean:
	rm -rf out .pytest_cache .ruff_cache .mypy_cache

# Opt-in: libcamera (virtual cameras) and its Python bindings for .venv, from a source tarball:
#   make libcamera LIBCAMERA_SRC=/path/to/libcamera-0.7.1+rpt20260429.tar.gz   (docs/libcamera-and-actions.md)
.PHONY: libcamera
libcamera:
	@bash scripts/build-libcamera-bindings.sh "$(LIBCAMERA_SRC)"
