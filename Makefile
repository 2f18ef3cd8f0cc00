# The two commands of the README: `make run` and `make test`. Both set up everything.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: all venv sim test test-c test-py bench run clean

all: sim venv

venv: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --constraint requirements.lock --editable '.[test]'
	touch $(STAMP)

sim:
	$(MAKE) -C sim

test: test-c test-py

test-c:
	$(MAKE) -C sim test

test-py: sim venv
	$(BIN)/pytest

bench: sim venv
	$(MAKE) -C sim bench
	$(BIN)/python -m tat.bench

run: sim venv
	$(BIN)/tat run

clean:
	$(MAKE) -C sim clean
	rm -rf $(VENV)
