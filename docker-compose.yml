# The whole system on one Docker host, every service from the one image of deploy/Dockerfile.
#
#   docker compose up --build -d              router, replay, learner, evaluator, one actor
#   docker compose up -d --scale actor=8      eight actors
#   TAT_RUN=exp2 TAT_AGENT=expire docker compose up -d
#
# Settings reach the services as TAT_<FLAG> variables, the same names as the `tat` flags
# (--connect -> TAT_CONNECT). Host-side knobs that are no flag (where to publish ports) have
# no TAT_ prefix: ROUTER_PUBLISH, ROUTER_PORT (the router's TLS endpoint), ROUTER_TLS_HOSTS (names
# its certificate is for), DASHBOARD_PUBLISH, DASHBOARD_PORT, ACTOR_SLOTS (how many actor
# passwords `access` makes: the most replicas; default 64). See deploy/README.md.
#
# The learner signs its weights and every consumer checks them (deploy/README.md, "Signed
# weights"): `keys` makes the key pair once, into the volume signing-key (the private key,
# mounted by the learner alone) and weights-key (the public key, mounted by the consumers).
# The bus has passwords and access control (deploy/README.md, "Access control"): `access`
# makes them once, and each service logs in with its role's secret.

x-service: &service
  image: ${TAT_IMAGE:-tat:0.1.0}
  build:
    context: .
    dockerfile: deploy/Dockerfile
  # An init as PID 1 forwards SIGTERM to `tat` and reaps the actor's tat-server children.
  init: true
  # Self-play runs for days: bound the json-file logs so they cannot fill the disk.
  logging:
    driver: json-file
    options:
      max-size: "10m"
      max-file: "3"

# Every client of the bus: where the router is (over TLS, checked with the run's CA, which
# `access` puts beside each role's secret), and which run the data belongs to. TAT_CONNECT is
# overridable for actors on another machine (deploy/README.md).
x-bus: &bus
  TAT_CONNECT: ${TAT_CONNECT:-tls/router:7447}
  TAT_TLS_CA: /data/credentials/ca.pem
  TAT_RUN: ${TAT_RUN:-default}

services:
  # Runs once per `up` and exits 0: the key pair made at the first, kept after.
  keys:
    <<: *service
    command: ["keys", "init", "/data/signing", "--public-dir", "/data/weights-key"]
    volumes:
      - signing-key:/data/signing
      - weights-key:/data/weights-key
    # A one-shot: its dependents wait for it to complete (service_completed_successfully).
    restart: on-failure

  # Runs once per `up` and exits 0: the run's passwords and the router's access control made at
  # the first (`tat access init --keep`), kept after; the ACL and the password dictionary go to
  # the volume access, which only the router mounts, and each role's secret to a volume of its
  # own, which only that role's containers mount, beside the run's CA certificate. Actors have a
  # password each (ACTOR_SLOTS of them, actor-0 ..), allowed only their own episodes and acks;
  # each replica takes a free one.
  access:
    <<: *service
    # The router's TLS certificate (a CA of the run's own) is for its name in the project's
    # network, the host's loopback and the names other machines' actors connect to:
    # ROUTER_TLS_HOSTS, comma-separated.
    command: ["access", "init", "/data/access", "--run", "${TAT_RUN:-default}", "--for-containers", "--keep",
              "--actors", "${ACTOR_SLOTS:-64}", "--role-dirs", "/data/roles",
              "--tls-host", "router,localhost,127.0.0.1,${ROUTER_TLS_HOSTS:-}"]
    volumes:
      - access:/data/access
      - access-replay:/data/roles/replay
      - access-learner:/data/roles/learner
      - access-evaluator:/data/roles/evaluator
      - access-actor:/data/roles/actor
      - access-observer:/data/roles/observer
    restart: on-failure

  router:
    <<: *service
    # TLS only, inside the project's network too: a password never crosses a link in the clear.
    command: ["router", "--listen", "tls/0.0.0.0:7447", "--access", "/data/access"]
    # Only the router sees the ACL, the password dictionary and its certificate's key.
    volumes:
      - access:/data/access:ro
    depends_on:
      access:
        condition: service_completed_successfully
    # Loopback only by default; ROUTER_PUBLISH=0.0.0.0 lets actors on other machines in (over TLS).
    ports:
      - "${ROUTER_PUBLISH:-127.0.0.1}:${ROUTER_PORT:-7448}:7447"
    healthcheck:
      test: ["CMD", "tat-healthcheck", "tcp", "127.0.0.1:7447"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 10s
    # Infrastructure: back after a crash and after a daemon restart, until stopped by hand.
    restart: unless-stopped

  replay:
    <<: *service
    command: ["replay"]
    environment:
      <<: *bus
      TAT_CREDENTIALS: /data/credentials/credentials
      TAT_STORE: /data/replay
      # The actors' episode cut: longer episodes are refused.
      TAT_MAX_TIME: ${TAT_MAX_TIME:-1000.0}
      TAT_WEIGHTS_KEY: /data/weights-key/weights.pub
      TAT_ALIVE_FILE: /tmp/tat-alive
    volumes:
      - access-replay:/data/credentials:ro
      - replay:/data/replay
      - weights-key:/data/weights-key:ro
    healthcheck:
      test: ["CMD", "tat-healthcheck", "alive", "/tmp/tat-alive", "120"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 30s
    restart: unless-stopped
    depends_on:
      access:
        condition: service_completed_successfully
      router:
        condition: service_healthy
      keys:
        condition: service_completed_successfully

  learner:
    <<: *service
    command: ["learner"]
    environment:
      <<: *bus
      TAT_CREDENTIALS: /data/credentials/credentials
      # The defaults of `tat run` (tat/run.py RunConfig), one set everywhere.
      TAT_AGENT: ${TAT_AGENT:-expire}
      TAT_NETWORK: ${TAT_NETWORK:-default}
      TAT_SCHEDULE: ${TAT_SCHEDULE:-continuous}
      TAT_REPLAY_RATIO: ${TAT_REPLAY_RATIO:-8.0}
      TAT_PUBLISH_EVERY: ${TAT_PUBLISH_EVERY:-100}
      TAT_WEIGHTS_AVERAGE: ${TAT_WEIGHTS_AVERAGE:-0.995}
      TAT_VALUE_MIX: ${TAT_VALUE_MIX:-0.0}
      TAT_VALUE_BOOTSTRAP: ${TAT_VALUE_BOOTSTRAP:-0}
      TAT_EPISODES_PER_UPDATE: ${TAT_EPISODES_PER_UPDATE:-50}
      TAT_CHECKPOINT_DIR: /data/checkpoints
      TAT_LOG_DIR: /data/logs
      TAT_DASHBOARD: 0.0.0.0:8080
      TAT_SIGNING_KEY: /data/signing/weights.key
    volumes:
      - access-learner:/data/credentials:ro
      - checkpoints:/data/checkpoints
      - logs:/data/logs
      - signing-key:/data/signing:ro
    # The dashboard: http://127.0.0.1:8080 on the Docker host (DASHBOARD_PUBLISH=0.0.0.0 to share).
    ports:
      - "${DASHBOARD_PUBLISH:-127.0.0.1}:${DASHBOARD_PORT:-8080}:8080"
    healthcheck:
      test: ["CMD", "tat-healthcheck", "http", "http://127.0.0.1:8080/"]
      interval: 30s
      timeout: 5s
      retries: 3
      # TensorFlow's import plus restoring a checkpoint take a while.
      start_period: 120s
    # Workers restart on a crash but stay down once they exit 0 (a finished run).
    restart: on-failure
    # Time to write a last checkpoint after SIGTERM.
    stop_grace_period: 60s
    depends_on:
      access:
        condition: service_completed_successfully
      router:
        condition: service_healthy
      replay:
        condition: service_started
      keys:
        condition: service_completed_successfully

  evaluator:
    <<: *service
    command: ["eval"]
    environment:
      <<: *bus
      TAT_CREDENTIALS: /data/credentials/credentials
      TAT_MAX_TIME: ${TAT_MAX_TIME:-1000.0}
      # `tat run --eval-episodes`: episodes per evaluated version.
      TAT_EPISODES: ${TAT_EVAL_EPISODES:-50}
      TAT_ALIVE_FILE: /tmp/tat-alive
      # The evaluations and the kept weights (best and every 10th) outlive the container.
      TAT_STORE: /data/eval
      TAT_WEIGHTS_KEY: /data/weights-key/weights.pub
    volumes:
      - access-evaluator:/data/credentials:ro
      - eval:/data/eval
      - weights-key:/data/weights-key:ro
    healthcheck:
      test: ["CMD", "tat-healthcheck", "alive", "/tmp/tat-alive", "120"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 60s
    restart: on-failure
    # Time to finish the episode in play and let TensorFlow and its tat-server go.
    stop_grace_period: 30s
    depends_on:
      access:
        condition: service_completed_successfully
      router:
        condition: service_healthy
      learner:
        condition: service_started
      keys:
        condition: service_completed_successfully

  # Scales with `--scale actor=N` (N ≤ ACTOR_SLOTS): no container_name, no host ports, no
  # hostname and no TAT_ID, so replicas never collide; each takes the first actor id of the pool
  # whose spool folder no live replica holds, logs in with that actor's password, and starts
  # its own tat-server inside its container.
  actor:
    <<: *service
    command: ["actor"]
    environment:
      <<: *bus
      TAT_CREDENTIALS_POOL: /data/credentials
      TAT_AGENT: ${TAT_AGENT:-expire}
      TAT_GAMES: ${TAT_GAMES:-16}
      TAT_NODES: ${TAT_NODES:-64}
      TAT_ROLLOUT_WEIGHT: ${TAT_ROLLOUT_WEIGHT:-0.5}
      TAT_ROLLOUT_POLICY: ${TAT_ROLLOUT_POLICY:-0}
      TAT_ROOT_SELECTION: ${TAT_ROOT_SELECTION:-gumbel}
      TAT_FAST_FRACTION: ${TAT_FAST_FRACTION:-0.0}
      TAT_FAST_NODES: ${TAT_FAST_NODES:-50}
      TAT_FORCED_PLAYOUTS: ${TAT_FORCED_PLAYOUTS:-0.0}
      TAT_GRAPH_SEARCH: ${TAT_GRAPH_SEARCH:-false}
      TAT_REANALYSE: ${TAT_REANALYSE:-0.0}
      TAT_MAX_TIME: ${TAT_MAX_TIME:-1000.0}
      TAT_ALIVE_FILE: /tmp/tat-alive
      # One volume for every replica: each holds a folder of its own (flock-ed while it runs),
      # and a recreated container takes over a free one, its id, password and unacknowledged episodes.
      TAT_SPOOL: /data/spool
      TAT_WEIGHTS_KEY: /data/weights-key/weights.pub
    volumes:
      - access-actor:/data/credentials:ro
      - spool:/data/spool
      - weights-key:/data/weights-key:ro
    # An actor stops between rounds and keeps what is unacknowledged in its spool; this is
    # time for TensorFlow and its tat-server to go before compose kills it.
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "tat-healthcheck", "alive", "/tmp/tat-alive", "120"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 60s
    restart: on-failure
    depends_on:
      access:
        condition: service_completed_successfully
      router:
        condition: service_healthy
      learner:
        condition: service_started
      keys:
        condition: service_completed_successfully

volumes:
  replay:
  checkpoints:
  logs:
  spool:
  eval:
  signing-key:
  weights-key:
  access:
  access-replay:
  access-learner:
  access-evaluator:
  access-actor:
  access-observer:
