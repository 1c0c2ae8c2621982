# `make test` and `make run` work from a fresh clone: they create .venv when it is missing.
# `make run` installs the package alone; `make test` adds the test and docs extras.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
CORE := $(VENV)/.installed-core
DEV := $(VENV)/.installed-dev

.PHONY: test snippets run lint bench mutation clean

$(CORE): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e .
	touch $(CORE)

$(DEV): $(CORE)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,docs]'
	touch $(DEV)

PYTHON_PATHS := src tests benchmarks experiments examples docs/hooks.py

test: $(DEV)
	$(BIN)/ruff check $(PYTHON_PATHS)
	$(BIN)/ruff format --check $(PYTHON_PATHS)
	$(BIN)/lint-imports
	$(BIN)/mypy
	$(BIN)/python -m pytest -q -n auto
	$(BIN)/mkdocs build --strict --site-dir .site

# Every code block of the README and docs/, the long examples included (about 6 minutes more).
snippets: $(DEV)
	MAD3PG_ALL_SNIPPETS=1 $(BIN)/python -m pytest -q tests/test_snippets.py

# The main job on its built-in defaults: the quick reproduction of the paper (about 11
# minutes on 2 cores); rerunning it skips the finished runs and redraws the report.
run: $(CORE)
	$(BIN)/mad3pg reproduce all --preset quick --jobs 2 --out reproduction-quick

bench: $(DEV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,bench]'
	$(BIN)/python benchmarks/env_throughput.py
	$(BIN)/python benchmarks/train_throughput.py
	$(BIN)/python benchmarks/scaling.py
	$(BIN)/python benchmarks/critic_hops.py
	$(BIN)/python benchmarks/freed_memory.py
	$(BIN)/python benchmarks/env_memory.py
	$(BIN)/python benchmarks/shared_runs.py

# mutmut over the modules of [tool.mutmut] (pyproject.toml), then its summary in
# benchmarks/results/mutation.md. Hours on 2 cores; stopped, it resumes where it left off.
mutation: $(DEV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,mutation]'
	start=$$(date +%s) && $(BIN)/mutmut run --max-children $$(nproc) && \
	$(BIN)/python benchmarks/mutation.py --wall-seconds $$(( $$(date +%s) - start )) \
		--notes benchmarks/mutation_notes.md

clean:
	rm -rf $(VENV)
