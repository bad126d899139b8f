# The two commands that do everything on a fresh machine (README.md):
#   make reproduce   set-up, then the main job
#   make test        set-up, then every test (Rust and Python)
VENV ?= $(CURDIR)/.venv
export VENV
PY := $(VENV)/bin/python
CARGO ?= cargo

.PHONY: setup test test-python test-rust golden reproduce clean-golden

setup:
	bash scripts/setup.sh

test: setup test-python test-rust

test-python:
	cd reference_py && $(PY) -m pytest -q

# scripts/cargo.sh adds the one feature set (python,mujoco) and the library paths;
# speci-kernels (kernels/, a path dependency built at opt-level 3) has its own unit tests;
# the formatting check (rustfmt.toml) runs first, in a second, then clippy with warnings
# denied (the allowed lints and why: Cargo.toml [lints.clippy]).
test-rust:
	cargo fmt --all --check
	bash scripts/cargo.sh clippy --all-targets -- -D warnings
	SPECI_CARGO_FEATURES= bash scripts/cargo.sh clippy -p speci-kernels --all-targets -- -D warnings
	bash scripts/cargo.sh test --all-targets
	SPECI_CARGO_FEATURES= bash scripts/cargo.sh test -p speci-kernels

golden: setup
	cd reference_py && $(PY) -m speci_ref.golden --out ../golden

reproduce: setup
	bash scripts/reproduce.sh
