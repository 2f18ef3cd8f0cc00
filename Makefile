# The two commands of the README: `make run` and `make test`. Both set up everything.
# The newest supported Python (3.11-3.13, pyproject.toml's requires-python) on PATH or among
# pyenv's versions, unless PYTHON=... is given; the venv rule says which and refuses others.
PY_FOUND := $(shell for p in python3.13 python3.12 python3.11 python3 \
              $(wildcard $(or $(PYENV_ROOT),$(HOME)/.pyenv)/versions/3.1[1-3]*/bin/python3); do \
              v=$$($$p -c 'import sys; print("%d%02d" % sys.version_info[:2])' 2>/dev/null) || continue; \
              [ $$v -ge 311 ] && [ $$v -le 313 ] && echo "$$v $$p"; done | sort -rn | head -1 | cut -d' ' -f2)
PYTHON ?= $(or $(PY_FOUND),python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: all venv new-venv sim deps-system test test-c test-py test-fast test-compose k8s-secret-files k8s-secrets lint typecheck lock smoke chaos fuzz bench run clean

all: sim venv

venv: $(STAMP)

# The locked tree, every file checked against its hash, then the project itself on top. An
# existing venv keeps its Python (`make clean` first to change it).
$(STAMP): pyproject.toml requirements-test.lock requirements-fuzz.lock
	@if [ -x $(BIN)/python ]; then echo "python: reusing $(VENV) ($$($(BIN)/python --version))"; else \
	  $(MAKE) --no-print-directory new-venv; fi
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --require-hashes -r requirements-test.lock
	$(BIN)/pip install --quiet --require-hashes -r requirements-fuzz.lock
	$(BIN)/pip install --quiet --no-deps --no-build-isolation --editable .
	touch $(STAMP)

new-venv:
	@$(PYTHON) -c 'import sys; v = sys.version_info[:2]; ok = (3, 11) <= v <= (3, 13); \
	  print(f"python: {sys.executable} is {v[0]}.{v[1]}", "- using it" if ok else \
	        "- refused: this project supports 3.11-3.13 (make PYTHON=/path/to/python3.X)"); sys.exit(not ok)'
	$(PYTHON) -m venv $(VENV)

# Regenerate both locks from pyproject.toml, keeping every version the old lock has (delete a
# line, or the file, to let uv pick anew); then the GPU image's TensorFlow and CUDA wheels
# (deploy/requirements-gpu.in) within requirements.lock's versions, for the image's platform.
lock: venv
	$(BIN)/uv pip compile pyproject.toml --python-version 3.11 --generate-hashes --no-header --quiet \
	  -c requirements-test.lock -o requirements.lock
	$(BIN)/uv pip compile pyproject.toml --extra test --python-version 3.11 --generate-hashes --no-header \
	  --quiet -c requirements-test.lock -o requirements-test.lock
	$(BIN)/uv pip compile deploy/requirements-gpu.in --python-version 3.11 --python-platform x86_64-manylinux_2_28 \
	  --generate-hashes --no-header --quiet -c requirements.lock -o requirements-gpu.lock

sim:
	$(MAKE) -C sim

# Debian packages some tests drive (docker-compose validates docker-compose.yml, tmux runs
# `tat play`, headless chromium loads the learner's dashboard). Installs only what is
# missing, only as root with apt; otherwise a note, and those tests skip.
SYSTEM_DEPS := docker-compose tmux chromium clang

deps-system:
	@missing=""; for p in $(SYSTEM_DEPS); do command -v $$p >/dev/null || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing$$missing"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends$$missing >/dev/null; } \
	    || echo "note: could not install$$missing; the tests that need them will skip"; \
	else echo "note:$$missing not installed (as root: apt-get install$$missing); the tests that need them will skip"; fi

test: deps-system lint test-c smoke test-py

# Pyflakes and the import rule of pyproject.toml (absolute imports only), then the types.
# The package's folders, read from pyproject.toml's package-dir (the one list: setuptools, lint,
# the type check's links and tests/test_layout.py all read it): tat.X=folder pairs, then folders.
PACKAGE_DIRS := $(shell python3 -c 'import tomllib; d = tomllib.load(open("pyproject.toml", "rb"))["tool"]["setuptools"]["package-dir"]; print(" ".join(f"{k}={v}" for k, v in d.items()))')
FOLDERS := $(foreach pair,$(PACKAGE_DIRS),$(lastword $(subst =, ,$(pair))))

lint: venv typecheck
	$(BIN)/ruff check $(FOLDERS) tests

# mypy over the package through links that lay the folders out as `tat.*` (pyproject.toml).
TYPES := build/typecheck
typecheck: venv
	@rm -rf $(TYPES) && mkdir -p $(TYPES)/tat
	@ln -s $(CURDIR)/tat/*.py $(TYPES)/tat/
	@for pair in $(filter-out tat=tat,$(PACKAGE_DIRS)); do \
	  ln -s $(CURDIR)/$${pair#*=} $(TYPES)/$$(echo $${pair%%=*} | tr . /); done
	cd $(TYPES) && $(CURDIR)/$(BIN)/mypy --config-file $(CURDIR)/pyproject.toml -p tat

test-c:
	$(MAKE) -C sim test
	$(MAKE) -C sim fuzz

test-py: sim venv
	$(BIN)/pytest

# The tests a developer runs between edits: everything but the tests marked slow (whole
# services and systems as processes, the browser, training runs). `make test` runs them all.
test-fast: sim venv
	$(BIN)/pytest -m "not slow"

# The whole system, tiny, as separate processes on loopback: must close the loop in 3 minutes.
smoke: sim venv
	$(BIN)/tat smoke

# `docker compose up --scale actor=8` for real, in a private Docker engine (root; about 15
# minutes, more on the first run, which downloads the wheels): deploy/compose_test.py.
test-compose: venv
	$(BIN)/python deploy/compose_test.py

# deploy/k8s makes its credentials itself, inside the cluster (the Job `credentials`: `tat access
# cluster`). These two targets are for bringing your own, made on your machine and applied
# before the manifests (the Job then keeps them). The three Secrets and the ConfigMap: the
# bus's passwords, ACL and router certificate (tat-access), a password per actor pod actor-0 ..
# actor-<K8S_ACTORS - 1> (tat-actors: the most replicas the actor StatefulSet may have), the
# weights' signing pair (tat-weights) and the CA certificate (the ConfigMap tat-ca).
# `k8s-secret-files` makes the files once into the git-ignored deploy/access and deploy/keys,
# kept after (a larger K8S_ACTORS adds passwords), and renders them into deploy/secrets
# without a cluster (tests/test_deploy_k8s.py checks them against the manifests); `k8s-secrets`
# applies them (`kubectl apply`: safe to repeat).
K8S_RUN ?= default
K8S_ACTORS ?= 64
K8S_ACCESS ?= deploy/access
K8S_KEYS ?= deploy/keys
K8S_SECRETS ?= deploy/secrets
# The router's certificate is for its Service's names (and K8S_TLS_HOSTS, comma-separated, for
# actors outside the cluster); every pod checks it with the CA of the ConfigMap tat-ca.
K8S_TLS_HOSTS ?=
ACCESS_FILES := acl.json users router.pem router.key learner.secret replay.secret evaluator.secret observer.secret
k8s-secret-files: venv
	$(BIN)/tat access init $(K8S_ACCESS) --run $(K8S_RUN) --for-containers --keep --actors $(K8S_ACTORS) \
	  --tls-host "router,router.tat,router.tat.svc,router.tat.svc.cluster.local,$(K8S_TLS_HOSTS)"
	$(BIN)/tat keys init $(K8S_KEYS)
	mkdir -p $(K8S_SECRETS) && chmod 700 $(K8S_SECRETS)
	kubectl create namespace tat --dry-run=client -o yaml > $(K8S_SECRETS)/namespace.yaml
	kubectl -n tat create secret generic tat-access $(ACCESS_FILES:%=--from-file=$(K8S_ACCESS)/%) \
	  --dry-run=client -o yaml > $(K8S_SECRETS)/tat-access.yaml
	kubectl -n tat create secret generic tat-actors \
	  $$(seq 0 $$(($(K8S_ACTORS) - 1)) | sed 's|.*|--from-file=$(K8S_ACCESS)/actor-&.secret|') \
	  --dry-run=client -o yaml > $(K8S_SECRETS)/tat-actors.yaml
	kubectl -n tat create secret generic tat-weights --from-file=$(K8S_KEYS)/weights.key \
	  --from-file=$(K8S_KEYS)/weights.pub --dry-run=client -o yaml > $(K8S_SECRETS)/tat-weights.yaml
	kubectl -n tat create configmap tat-ca --from-file=$(K8S_ACCESS)/ca.pem --dry-run=client -o yaml \
	  > $(K8S_SECRETS)/tat-ca.yaml

k8s-secrets: k8s-secret-files
	kubectl apply -f $(K8S_SECRETS)/namespace.yaml
	kubectl apply -f $(K8S_SECRETS)/tat-access.yaml -f $(K8S_SECRETS)/tat-actors.yaml -f $(K8S_SECRETS)/tat-weights.yaml \
	  -f $(K8S_SECRETS)/tat-ca.yaml

# Fourteen faults at seeded random moments over 10 minutes, then the books (docs/reliability.md);
# about 13 minutes. `make test` runs a short version (tests/test_chaos.py).
chaos: sim venv
	$(BIN)/tat chaos --faults 14 --duration 600 --seed 1

# The fuzzers for an hour each (tests/fuzz/README.md): the Python decoders (Atheris), then the
# C session (libFuzzer); new inputs go to build/fuzz-found, crashes to build/fuzz-crashes.
FUZZ_SECONDS ?= 3600
fuzz: sim venv
	@mkdir -p build/fuzz-found build/fuzz-crashes
	$(BIN)/python tests/fuzz/decoders.py -max_total_time=$(FUZZ_SECONDS) -rss_limit_mb=8192 -timeout=20 \
	  -artifact_prefix=build/fuzz-crashes/ build/fuzz-found tests/fuzz/corpus/decoders
	$(MAKE) -C sim fuzz-long

bench: sim venv
	$(MAKE) -C sim bench
	$(BIN)/tat bench

# The capacity ramp alone (issue 28, ~10 min): router, replay and learner under 16 to 1,024
# synthetic actors; its tables replace the "capacity" section of docs/benchmarks.md.
.PHONY: bench-capacity
bench-capacity: sim venv
	$(BIN)/tat bench --only capacity

run: sim venv
	$(BIN)/tat run

clean:
	$(MAKE) -C sim clean
	rm -rf $(VENV)
