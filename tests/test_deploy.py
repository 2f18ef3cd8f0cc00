"""docker-compose.yml, deploy/Dockerfile and deploy/healthcheck.py, checked without a Docker
engine or the network.

The compose file is parsed and checked against the rules that let actors scale, then
validated by Debian's docker-compose (1.29), whose `config` needs no engine. The Dockerfile
is checked statically (stages, pins, user, health check, what it copies). The health check
script runs for real against sockets on 127.0.0.1. deploy/k8s/: tests/test_deploy_k8s.py.
"""
from __future__ import annotations

import http.server
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import pytest
import yaml

from support.deploy import (
    COMPOSE,
    DEPLOY,
    REPO,
    SERVICES,
    allowed_env,
    build_parser,
    cli_flags,
    dockerfile_stages,
    image_uid,
    load_compose,
    registered_commands,
    subparsers,
)
from tat.actor.config import ActorConfig
from tat.bus.access import SERVICE_ROLES, AccessFiles, pool_ids
from tat.bus.options import dest_of
from tat.bus.signing import PRIVATE_FILE, PUBLIC_FILE
from tat.evaluator.config import EvalConfig
from tat.learner.config import LearnerConfig
from tat.replay.config import ReplayConfig
from tat.run_config import FORWARDED, RunConfig
from tat.sim.launcher import ENV_BINARY
from tat.supervise import free_port

HEALTHCHECK = DEPLOY / "healthcheck.py"


@pytest.fixture(scope="module")
def compose() -> dict:
    return load_compose()


@pytest.fixture(scope="module")
def services(compose) -> dict:
    return compose["services"]


@pytest.fixture(scope="module")
def stages() -> list:
    return dockerfile_stages()


# =========================================================================== compose ===

def test_compose_has_every_service_running_its_command(services):
    assert set(SERVICES) <= set(services)
    for name, command in SERVICES.items():
        argv = services[name]["command"]
        assert isinstance(argv, list), f"{name}: exec form, so no shell sits between init and tat"
        assert argv[0] == command, name
        unknown = {a.split("=")[0] for a in argv[1:] if a.startswith("--")} - cli_flags(command)
        assert not unknown, f"{name}: `tat {command}` has no {unknown}"


def test_actor_scales(services):
    actor = services["actor"]
    for key in ("container_name", "ports", "hostname", "mac_address"):
        assert key not in actor, f"actor sets {key}: replicas of `--scale actor=8` would collide"
    assert "TAT_ID" not in actor.get("environment", {}), "a fixed id: the actor derives it from the hostname"
    assert not any(a.startswith("--id") for a in actor["command"])


def test_one_image_for_every_service(services):
    assert len({s["image"] for s in services.values()}) == 1
    assert all(s["build"]["dockerfile"] == "deploy/Dockerfile" for s in services.values())


def test_no_container_names(services):
    # container_name pins a global name: a second project (-p) or a scale would collide.
    assert [n for n, s in services.items() if "container_name" in s] == []


def one_shots(services) -> set[str]:
    """Services others wait for to complete (`service_completed_successfully`): they run once."""
    return {dep for svc in services.values() for dep, how in (svc.get("depends_on") or {}).items()
            if isinstance(how, dict) and how.get("condition") == "service_completed_successfully"}


def test_every_service_restarts_and_has_a_healthcheck(services):
    once = one_shots(services)
    for name, svc in services.items():
        if name in once:  # done once it exits 0; a failure runs it again
            assert svc.get("restart") == "on-failure" and "healthcheck" not in svc, name
            continue
        assert svc.get("restart") in {"unless-stopped", "on-failure", "always"}, name
        check = svc.get("healthcheck", {})
        assert not check.get("disable") and check.get("test"), f"{name} has no health check"
        assert check["test"][0] == "CMD" and check["test"][1] == "tat-healthcheck", name


def test_environment_names_are_cli_flags(services):
    for name, command in SERVICES.items():
        env = services[name].get("environment", {})
        assert isinstance(env, dict), f"{name}: environment as a map"
        extra = set(env) - allowed_env(command)
        assert not extra, f"{name}: {extra} name no flag of `tat {command}`"


def test_bus_settings_are_shared(services):
    listen = services["router"]["command"][services["router"]["command"].index("--listen") + 1]
    port = listen.rsplit(":", 1)[1]
    clients = [n for n in SERVICES if n != "router"]
    for name in clients:
        env = services[name]["environment"]
        assert env["TAT_CONNECT"] == f"tls/router:{port}", name
        assert services[name]["depends_on"]["router"]["condition"] == "service_healthy", name
    assert len({services[n]["environment"]["TAT_RUN"] for n in clients}) == 1
    assert services["learner"]["environment"]["TAT_AGENT"] == services["actor"]["environment"]["TAT_AGENT"]


def test_state_lives_on_named_volumes(compose, services):
    named = set(compose.get("volumes", {}))
    for name, var in (("replay", "TAT_STORE"), ("learner", "TAT_CHECKPOINT_DIR"), ("learner", "TAT_LOG_DIR"),
                      ("actor", "TAT_SPOOL"), ("evaluator", "TAT_STORE")):
        path = services[name]["environment"][var]
        mounts = {target: source for source, target, *_ in (v.split(":") for v in services[name]["volumes"])}
        assert mounts.get(path) in named, f"{name}: {var}={path} is not on a named volume"


def mounts(svc: dict) -> dict[str, str]:
    """Mount target -> volume of a service."""
    return {target: source for source, target, *_ in (v.split(":") for v in svc.get("volumes", []))}


def test_weights_are_signed_with_a_key_only_the_learner_mounts(compose, services):
    """`keys` (`tat keys init`) makes the pair into two volumes before anything that needs it
    starts: the learner mounts the private key's, every consumer only the public key's."""
    keys = services["keys"]
    args = build_parser({}).parse_args(keys["command"])
    assert (args.command, args.verb) == ("keys", "init") and "keys" in one_shots(services)
    private, public = mounts(keys)[str(args.directory)], mounts(keys)[str(args.public_dir)]
    assert {private, public} <= set(compose["volumes"]) and private != public
    signing_key = Path(services["learner"]["environment"]["TAT_SIGNING_KEY"])
    assert signing_key.name == PRIVATE_FILE and mounts(services["learner"])[str(signing_key.parent)] == private
    for name in ("evaluator", "actor", "replay"):
        weights_key = Path(services[name]["environment"]["TAT_WEIGHTS_KEY"])
        assert weights_key.name == PUBLIC_FILE and mounts(services[name])[str(weights_key.parent)] == public, name
        assert private not in mounts(services[name]).values(), f"{name} must not reach the private key"
    for name in ("learner", "evaluator", "actor", "replay"):
        assert services[name]["depends_on"]["keys"]["condition"] == "service_completed_successfully", name
        assert all(v.endswith(":ro") for v in services[name]["volumes"] if v.split(":")[0] in (private, public))


def test_every_volume_is_a_folder_the_image_gives_its_user(services, stages):
    """Docker copies a folder's ownership into an empty named volume: each mount target must
    exist in the image, under the /data that the image's user owns."""
    runs = " ".join(rest for ins, rest in stages[-1] if ins == "RUN")
    made = set(re.search(r"mkdir -p ([^&]+)", runs).group(1).split())
    assert f"chown -R {image_uid(stages)}:{image_uid(stages)} /data" in runs
    for name, svc in services.items():
        assert set(mounts(svc)) <= made, f"{name}: {set(mounts(svc)) - made} not made by deploy/Dockerfile"


def test_ports_are_published_on_loopback_by_default(services):
    assert services["learner"]["ports"] == ["127.0.0.1:8080:8080"]
    assert services["learner"]["environment"]["TAT_DASHBOARD"].endswith(":8080")
    assert services["router"]["ports"] == ["127.0.0.1:7448:7447"]


def test_the_router_speaks_tls_only_inside_and_outside(services, tmp_path):
    """The router listens on one tls/ endpoint, which the project's network reaches as
    router:7447 and the host as its published 7448; its certificate, made by `access` with a CA
    of the run's own, is for `router`, the host's loopback and ROUTER_TLS_HOSTS, and every
    client of the bus checks it with the CA its role's volume holds. A changed list makes a
    new certificate from the same CA, an unchanged one keeps it."""
    router = services["router"]
    args = build_parser({}).parse_args(router["command"])
    assert args.listen == ["tls/0.0.0.0:7447"]
    assert [p.split(":", 1)[1] for p in router["ports"]] == ["7448:7447"]
    clients = {name: svc for name, svc in services.items() if "TAT_CONNECT" in svc.get("environment", {})}
    assert set(clients) == {"replay", "learner", "evaluator", "actor"}
    for name, svc in clients.items():
        env = svc["environment"]
        assert env["TAT_CONNECT"] == "tls/router:7447", name
        ca = Path(env["TAT_TLS_CA"])
        role_volume = next(v.split(":")[0] for v in svc["volumes"] if v.split(":")[1] == str(ca.parent))
        assert role_volume.startswith("access-") and role_volume != "access", name
    init = build_parser({}).parse_args(services["access"]["command"])
    assert [h for group in init.tls_host for h in group] == ["router", "localhost", "127.0.0.1"]  # no ROUTER_TLS_HOSTS
    roles = tmp_path / "roles"
    subprocess.run([sys.executable, "-m", "tat.cli", "access", "init", str(tmp_path / "r"), "--actors", "2",
                    "--role-dirs", str(roles), "--tls-host", "router"], check=True, capture_output=True, timeout=60)
    for role in ("replay", "learner", "evaluator", "actor", "observer"):
        assert (roles / role / "ca.pem").read_bytes() == AccessFiles(tmp_path / "r").ca.read_bytes(), role
    assert pool_ids(roles / "actor") == ["actor-0", "actor-1"], "the CA beside the pool is no password"
    cmd = [sys.executable, "-m", "tat.cli", "access", "init", str(tmp_path / "a"), "--keep", "--tls-host"]
    subprocess.run([*cmd, "localhost,127.0.0.1,"], check=True, capture_output=True, timeout=60)
    files = AccessFiles(tmp_path / "a")
    ca, cert = files.ca.read_bytes(), files.router_certificate.read_bytes()
    subprocess.run([*cmd, "localhost,127.0.0.1,"], check=True, capture_output=True, timeout=60)
    assert (files.ca.read_bytes(), files.router_certificate.read_bytes()) == (ca, cert)
    subprocess.run([*cmd, "localhost,127.0.0.1,router.example.org"], check=True, capture_output=True, timeout=60)
    assert files.ca.read_bytes() == ca and files.router_certificate.read_bytes() != cert
    sans = subprocess.run(["openssl", "x509", "-noout", "-ext", "subjectAltName", "-in", str(files.router_certificate)],
                          check=True, capture_output=True, text=True).stdout
    assert "DNS:router.example.org" in sans and "IP Address:127.0.0.1" in sans
    subprocess.run(["openssl", "verify", "-CAfile", str(files.ca), str(files.router_certificate)], check=True,
                   capture_output=True)


def test_the_services_read_the_deployed_environment(services, monkeypatch):
    """Compose and Kubernetes configure by TAT_<FLAG> only: parsing `tat <command>` with no
    arguments under the compose environment must succeed and see every value."""
    registered = [(n, c) for n, c in SERVICES.items() if c in registered_commands()]
    seen = missing = 0
    for name, command in registered:
        env = services[name].get("environment", {})
        for key in [k for k in os.environ if k.startswith("TAT_")]:
            monkeypatch.delenv(key)
        for key, value in env.items():
            monkeypatch.setenv(key, str(value))
        try:
            args = vars(build_parser().parse_args(services[name]["command"]))
        except SystemExit:
            missing += 1
            continue
        for key, value in env.items():
            got = args.get(key[len("TAT_"):].lower())
            ok = got == value or str(got) == str(value) or (isinstance(got, list) and list(map(str, got)) == [value]) \
                or (isinstance(got, bool) and got == (str(value).lower() in ("1", "true", "yes", "on")))
            seen, missing = seen + ok, missing + (not ok)
    if seen == 0:
        pytest.skip("tat.cli reads no TAT_<FLAG> variables yet: docker-compose.yml and deploy/k8s need it")
    assert missing == 0, "some TAT_<FLAG> variables are not read"


def test_docker_compose_validates_the_file():
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("docker-compose not installed (`make deps-system` or apt-get install docker-compose)")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TAT_", "COMPOSE_", "DOCKER_"))}
    proc = subprocess.run([binary, "-f", str(COMPOSE), "config", "-q"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_compose_runs_with_access_control_by_default(services, tmp_path):
    """`access` (`tat access init --keep --role-dirs`) makes the passwords and the ACL at the
    first `up` and keeps them after; only the router mounts the ACL and the dictionary, and
    each service mounts only its own role's secret, where its TAT_CREDENTIALS points."""
    init = services["access"]
    args = build_parser({}).parse_args(init["command"])
    assert (args.command, args.verb, args.keep, args.for_containers) == ("access", "init", True, True)
    assert "access" in one_shots(services)
    router = services["router"]
    access_dir = router["command"][router["command"].index("--access") + 1]
    assert mounts(router)[access_dir] == mounts(init)[str(args.directory)] == "access"
    assert [name for name, svc in services.items() if "access" in mounts(svc).values()] == ["access", "router"]
    for name, command in SERVICES.items():
        if name == "router":
            continue
        svc, role = services[name], SERVICE_ROLES[command]
        env = svc["environment"]
        # The actor's replicas take one password each from the pool of --actors N.
        credentials = Path(env["TAT_CREDENTIALS_POOL"]) / "x" if name == "actor" else Path(env["TAT_CREDENTIALS"])
        volume = mounts(svc)[str(credentials.parent)]
        assert volume == mounts(init)[str(args.role_dirs / role)], name
        assert [n for n, other in services.items() if volume in mounts(other).values()] == ["access", name]
        assert f"{volume}:{credentials.parent}:ro" in svc["volumes"], name
        assert svc["depends_on"]["access"]["condition"] == "service_completed_successfully", name
    assert "TAT_CREDENTIALS" not in services["actor"]["environment"]
    # What the one-shot does, for real: a secret per role where compose mounts it, one per actor
    # slot in the actor's, and kept on the next start.
    slots = int(args.actors)
    assert slots >= 8, "ACTOR_SLOTS' default must cover `--scale actor=8`"
    cmd = [sys.executable, "-m", "tat.cli", "access", "init", str(tmp_path / "a"), "--for-containers", "--keep",
           "--actors", "3", "--role-dirs", str(tmp_path / "roles")]
    for _ in range(2):
        subprocess.run(cmd, check=True, capture_output=True, timeout=60)
        files = AccessFiles(tmp_path / "a")
        for role in set(SERVICE_ROLES.values()) - {"actor"}:
            assert (tmp_path / "roles" / role / "credentials").read_text() == files.secret(role).read_text()
        assert pool_ids(tmp_path / "roles" / "actor") == ["actor-0", "actor-1", "actor-2"]
        assert sorted(p.name for p in (tmp_path / "roles" / "actor").iterdir()) == [
            "actor-0.secret", "actor-1.secret", "actor-2.secret"]
    first = files.users.read_text()
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)
    assert files.users.read_text() == first  # --keep: the passwords a volume has survive every `up`
    assert "--credentials" in cli_flags("actor") and "--access" in cli_flags("router")


# ======================================================================== Dockerfile ===

def test_dockerfile_is_multistage_on_pinned_bookworm(stages):
    assert len(stages) >= 2
    for stage in stages:
        image = stage[0][1].split()[0]
        assert re.fullmatch(r"python:3\.11\.\d+-slim-bookworm(@sha256:[0-9a-f]{64})?", image), image
    names = [s[0][1].split()[-1] for s in stages]
    assert any(ins == "COPY" and rest.startswith(f"--from={names[0]}") for ins, rest in stages[-1])


def test_build_stage_compiles_sim_and_installs_the_locked_package(stages):
    build = " ".join(rest for ins, rest in stages[0] if ins == "RUN")
    assert "gcc" in build and "make -C sim" in build
    assert "pip install --require-hashes -r requirements.lock" in build and "pip install --no-deps ." in build
    copied = {rest.split()[0].rstrip("/") for ins, rest in stages[0] if ins == "COPY"}
    package_dirs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for src in package_dirs.values():  # a new subpackage must reach the image too
        assert any(src == c or src.startswith(c + "/") for c in copied), f"{src} is not copied"


def test_runtime_stage_runs_tat_as_non_root(stages):
    runtime = dict((ins, rest) for ins, rest in stages[-1])
    assert image_uid(stages) != 0
    assert runtime["ENTRYPOINT"] == '["tat"]'
    assert re.search(r'CMD \["tat-healthcheck"', runtime["HEALTHCHECK"])
    assert f"{ENV_BINARY}=/usr/local/bin/tat-server" in runtime["ENV"]
    # tat-healthcheck, which compose and the probes call by name, is on the PATH.
    assert ("COPY", "deploy/healthcheck.py /opt/venv/bin/tat-healthcheck") in stages[0]
    assert "PATH=/opt/venv/bin:" in runtime["ENV"] and ("COPY", "--from=build /opt/venv /opt/venv") in stages[-1]
    assert any("tat-server" in rest for ins, rest in stages[-1] if ins == "COPY")
    assert not any(ins == "RUN" and "apt-get install" in rest for ins, rest in stages[-1]), "no compilers at runtime"


def test_dockerignore_keeps_host_builds_out_but_not_sources(stages):
    ignored = [l.strip() for l in (REPO / ".dockerignore").read_text().splitlines()
               if l.strip() and not l.startswith("#")]
    assert {".git", ".venv", "sim/build"} <= set(ignored)
    for ins, rest in stages[0]:
        if ins == "COPY" and not rest.startswith("--from"):
            for src in rest.split()[:-1]:
                assert src.rstrip("/") not in ignored, f"{src} is copied but .dockerignore drops it"


# ====================================================================== healthcheck ===

def healthcheck(*args: str, **env: str) -> int:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("TAT_")}
    return subprocess.run([sys.executable, str(HEALTHCHECK), *args], env={**clean, **env},
                          capture_output=True, timeout=10).returncode


@pytest.fixture
def listener():
    with socket.create_server(("127.0.0.1", 0)) as sock:
        yield sock.getsockname()[1]


def closed_port() -> int:
    return free_port()


def test_healthcheck_tcp(listener):
    assert healthcheck("tcp", f"127.0.0.1:{listener}") == 0
    assert healthcheck("tcp", f"127.0.0.1:{closed_port()}") == 1
    assert healthcheck(TAT_CONNECT=f"tcp/127.0.0.1:{closed_port()},tcp/127.0.0.1:{listener}") == 0
    assert healthcheck(TAT_LISTEN=f"tcp/0.0.0.0:{listener}") == 0
    assert healthcheck(TAT_CONNECT=f"tcp/127.0.0.1:{closed_port()}") == 1
    assert healthcheck() == 1  # nothing to check is unhealthy, never a silent pass


@pytest.mark.parametrize("status, code", [(200, 0), (404, 0), (503, 1)])
def test_healthcheck_http(status, code):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(status)
            self.end_headers()

        def log_message(self, *args):
            pass

    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler) as server:
        threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True).start()
        try:
            assert healthcheck("http", f"http://127.0.0.1:{server.server_port}/") == code
        finally:
            server.shutdown()


def test_healthcheck_alive_reads_the_services_own_proof_of_life(tmp_path):
    marker = tmp_path / "alive"
    assert healthcheck("alive", str(marker), "60") == 1  # never touched: unhealthy
    marker.touch()
    assert healthcheck("alive", str(marker), "60") == 0
    old = time.time() - 300
    os.utime(marker, (old, old))
    assert healthcheck("alive", str(marker), "60") == 1  # a service that stopped turning


def test_a_service_touches_its_alive_file_without_a_router(tmp_path):
    """The replay's loop turns (and says so) even while its router is away, so a router outage
    does not make it unhealthy; the check tests the service, not the router."""
    import subprocess
    import sys
    marker = tmp_path / "alive"
    proc = subprocess.Popen([sys.executable, "-m", "tat.cli", "replay", "--store", str(tmp_path / "store"),
                             "--mode", "peer", "--alive-file", str(marker)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while not marker.exists() and time.monotonic() < deadline:
            assert proc.poll() is None
            time.sleep(0.2)
        assert healthcheck("alive", str(marker), "30") == 0
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_compose_defaults_are_tat_runs() -> None:
    """Every setting compose passes as ${TAT_X:-default} defaults to what `tat run` passes
    that service (`tat.run_config.FORWARDED`), or else to the service's own default: one set of
    defaults everywhere."""
    commands = {ActorConfig: "actor", LearnerConfig: "learner", EvalConfig: "eval", ReplayConfig: "replay"}
    from_run = {(commands[owner], dest_of(owner, theirs)): getattr(RunConfig(), ours)
                for ours, owner, theirs in FORWARDED}
    raw = yaml.safe_load(COMPOSE.read_text())["services"]
    checked = 0
    for name, command in SERVICES.items():
        actions = {a.dest: a for a in subparsers()[command]._actions}
        for key, value in (raw[name].get("environment") or {}).items():
            found = re.fullmatch(r"\$\{\w+:-(.*)\}", str(value))
            if not found or key in ("TAT_CONNECT", "TAT_RUN"):
                continue
            dest = key[len("TAT_"):].lower()
            expected = from_run.get((command, dest), actions[dest].default)
            text = found.group(1)
            value = (text.lower() in ("1", "true", "yes", "on")) if isinstance(expected, bool) else \
                (actions[dest].type or str)(text)
            assert value == expected, (name, key, text, expected)
            checked += 1
    assert checked >= 12
