# Developer shortcuts. The README's two commands are the reference; these wrap them.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: dev test slow lint fmt bench validate

dev:            ## editable install (rebuilds the Rust extension)
	pip install -e ".[dev]"

test:           ## the CI suite: pytest + cargo test
	python -m pytest -q tests
	cargo test --release

slow:           ## the solver's asserting validation against published values (10-15 min)
	cargo test --release --test ib_fluid re100 -- --ignored --nocapture

lint:
	ruff check python tests
	ruff format --check python tests
	cargo fmt --all --check
	cargo clippy --release --all-targets -- -D warnings

fmt:
	ruff format python tests
	ruff check --fix python tests
	cargo fmt --all

bench:          ## optimiser and solver benchmarks
	python -m spanbo.benchmarks.overhead
	python -m spanbo.benchmarks.cosine_seeds
	python -m spanbo.benchmarks.cosine_seeds --margin-units raw
	cargo bench --bench step -- 20 standard
	spanbo bench --resolution quick --steps 60
	spanbo bench --resolution standard --steps 60

validate:       ## the solver's validation (about 25 min on 2 cores)
	spanbo validate plate-re100 --resolution standard --aoa 25 --aoa 30
	spanbo bench --resolution standard --steps 30
	spanbo bench --resolution fine --steps 20
