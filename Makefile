PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test demo bench bench-service lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/python -m sim_client.demo

bench-service: $(STAMP)
	$(BIN)/python -m sim_client.bench_service

bench: $(STAMP)
	$(BIN)/python -m m2da.bench

lint: $(STAMP)
	$(BIN)/ruff check m2da client service sim_client tests

clean:
	rm -rf $(VENV) build *.egg-info
