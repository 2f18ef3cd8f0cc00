# One image for every Python service: `docker run tat:0.1.0 <command>` runs `tat <command>`.
# Build from the repository root:  docker build -f deploy/Dockerfile -t tat:0.1.0 .
# The learner's GPU variant:       docker build -f deploy/Dockerfile --build-arg TF_VARIANT=gpu -t tat:0.1.0-gpu .
#
# Stage `build` has the compilers; stage `runtime` gets only the venv and tat-server, so the
# image carries no gcc. Both stages use the same base so the venv's interpreter path matches.
ARG PYTHON_IMAGE=python:3.11.13-slim-bookworm

# ---------------------------------------------------------------------------- build ---
FROM ${PYTHON_IMAGE} AS build

ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
# libc6-dev: gcc's --no-install-recommends leaves out the C headers the simulator includes.
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc make libc6-dev \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /src
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH

# Dependencies before the sources: editing code must not reinstall TensorFlow. The run lock
# holds the whole tree, each file checked against its hash. Without a package index (a
# machine whose registry the build cannot reach): put the wheels in deploy/wheels/ and pass
# --build-arg PIP_OFFLINE_ARGS="--no-index --find-links /wheels" (deploy/README.md; `make
# test-compose` does so). By default /wheels holds only its README and pip uses the index.
ARG PIP_OFFLINE_ARGS=""
COPY deploy/wheels/ /wheels/
COPY pyproject.toml requirements.lock ./
RUN pip install --require-hashes -r requirements.lock ${PIP_OFFLINE_ARGS}

COPY sim/ sim/
RUN make -C sim

COPY tat/ tat/
COPY bus/ bus/
COPY net/ net/
COPY actor/ actor/
COPY learner/ learner/
COPY evaluator/ evaluator/
COPY dashboard/ dashboard/
COPY replay/ replay/
COPY bench/ bench/
RUN pip install --no-deps . ${PIP_OFFLINE_ARGS} \
 && pip check

# --build-arg TF_VARIANT=gpu: the learner's GPU image (deploy/README.md, "A learner on a GPU").
# Once the CPU tree has passed `pip check`, tensorflow-cpu gives way to the same version of
# tensorflow with the CUDA libraries as wheels (requirements-gpu.lock, hashed too; the host
# gives only the driver). The package still names tensorflow-cpu: the one complaint `pip
# check` may then make. The default, cpu, installs nothing more.
ARG TF_VARIANT=cpu
COPY requirements-gpu.lock ./
RUN case "${TF_VARIANT}" in \
      cpu) ;; \
      gpu) pip uninstall --yes tensorflow-cpu \
           && pip install --require-hashes -r requirements-gpu.lock ${PIP_OFFLINE_ARGS} \
           && broken="$(pip check | grep -v -e '^tat .* requires tensorflow-cpu, which is not installed' \
                                           -e '^No broken requirements found' || true)" \
           && if [ -n "${broken}" ]; then echo "${broken}" >&2; exit 1; fi ;; \
      *) echo "TF_VARIANT must be cpu or gpu, not ${TF_VARIANT}" >&2; exit 1 ;; \
    esac

# Inside the venv so the runtime stage gets it with one COPY; stdlib only (see the script).
COPY deploy/healthcheck.py /opt/venv/bin/tat-healthcheck
RUN chmod 0755 /opt/venv/bin/tat-healthcheck

# -------------------------------------------------------------------------- runtime ---
FROM ${PYTHON_IMAGE} AS runtime

# A fixed numeric uid, so Kubernetes' runAsNonRoot can check it and fsGroup can match it.
# The data directories exist in the image, owned by that user: Docker copies ownership into
# an empty named volume on first mount, so the volumes are writable without a root step.
RUN groupadd --gid 10001 tat \
 && useradd --uid 10001 --gid 10001 --create-home --home-dir /home/tat --shell /usr/sbin/nologin tat \
 && mkdir -p /data/replay /data/checkpoints /data/logs /data/spool /data/eval /data/signing /data/weights-key \
      /data/access /data/credentials /data/roles/replay /data/roles/learner /data/roles/evaluator \
      /data/roles/actor /data/roles/observer \
 && chown -R 10001:10001 /data

COPY --from=build /opt/venv /opt/venv
COPY --from=build /src/sim/build/tat-server /usr/local/bin/tat-server

# TAT_SERVER: the installed package cannot find sim/build/ next to itself, so say where the
# simulator is (actors start their own tat-server inside the container).
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    TAT_SERVER=/usr/local/bin/tat-server

USER 10001:10001
WORKDIR /home/tat

# 7447: the router's zenoh port; 8080: the learner's dashboard.
EXPOSE 7447 8080

# Default check: the router probes its own TAT_LISTEN, the others the router in TAT_CONNECT.
# docker-compose.yml and the Kubernetes probes name a more specific check where there is one.
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 CMD ["tat-healthcheck"]

ENTRYPOINT ["tat"]
CMD ["--help"]
