# The two commands a new user needs: `make demo` and `make test`. Both set themselves up.
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= out

.PHONY: setup demo test bench bench-quick clean

setup:
	@VENV=$(VENV) EXTRAS=test,keys,lsl ./scripts/setup.sh

demo: setup
	$(VENV)/bin/thaumatrope render protocols/scenes/shells_A.toml --out $(OUT)/demo
	$(VENV)/bin/thaumatrope stimulus protocols/scenes/shells_A.toml --condition thaumatrope --out $(OUT)/demo/thaumatrope
	rm -f $(OUT)/demo/study.db $(OUT)/demo/study.db-wal $(OUT)/demo/study.db-shm
	$(VENV)/bin/thaumatrope run protocols/demo.toml --simulate-study --data $(OUT)/demo/study.db
	$(VENV)/bin/thaumatrope analyze $(OUT)/demo/study.db --out $(OUT)/demo/analysis

test: setup
	$(PY) -m ruff check --quiet .
	$(PY) -m pytest -q

bench:
	@VENV=$(VENV) EXTRAS=test,keys,lsl,bench ./scripts/setup.sh
	$(PY) -m benchmarks.all

bench-quick:
	@VENV=$(VENV) EXTRAS=test,keys,lsl,bench ./scripts/setup.sh
	$(PY) -m benchmarks.all --quick

clean:
	rm -rf $(OUT) .pytest_cache
