# Access control on the bus, over docker-compose.yml: every service logs in to the router
# with its role's password, and the router lets each role do only its part (tat.bus.access).
# Once, from the repository root (the run name must be the one the services use):
#
#   tat access init deploy/access --run "${TAT_RUN:-default}" --for-containers
#   docker compose -f docker-compose.yml -f deploy/compose.access.yml up -d
#
# ACCESS_DIR chooses another folder (relative to the repository root). Each service sees
# only its own secret, at /run/secrets/credentials; the router sees its ACL and dictionary.

x-credentials: &credentials
  TAT_CREDENTIALS: /run/secrets/credentials

services:
  router:
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--access", "/run/secrets"]
    secrets:
      - {source: acl, target: acl.json}
      - {source: users, target: users}

  replay:
    environment: *credentials
    secrets:
      - {source: replay, target: credentials}

  learner:
    environment: *credentials
    secrets:
      - {source: learner, target: credentials}

  evaluator:
    environment: *credentials
    secrets:
      - {source: evaluator, target: credentials}

  actor:
    environment: *credentials
    secrets:
      - {source: actor, target: credentials}

secrets:
  acl:
    file: ${ACCESS_DIR:-./deploy/access}/acl.json
  users:
    file: ${ACCESS_DIR:-./deploy/access}/users
  replay:
    file: ${ACCESS_DIR:-./deploy/access}/replay.secret
  learner:
    file: ${ACCESS_DIR:-./deploy/access}/learner.secret
  evaluator:
    file: ${ACCESS_DIR:-./deploy/access}/evaluator.secret
  actor:
    file: ${ACCESS_DIR:-./deploy/access}/actor.secret
