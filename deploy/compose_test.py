"""`make test-compose`: `docker compose up --scale actor=8`, for real, on this machine.

Run as root (it installs Debian packages and starts a Docker engine). In order:
1. installs what is missing: docker.io (the engine) and debootstrap, and Compose v2, the
   `docker compose` plugin the README names (`compose_plugin`: Debian's next release packages it,
   bookworm only v1);
2. starts a private engine: its own data root, exec root and socket under build/compose-test,
   overlay2, no iptables, no default bridge (compose makes its own network);
3. builds a Python 3.11 base image by debootstrap (no image can be pulled here) and the
   project's image from deploy/Dockerfile unchanged, with the locked wheels downloaded on the
   host first (`PIP_OFFLINE_ARGS`, deploy/wheels/README.md), in a build context of its own;
4. `docker compose up -d --scale actor=8` with small settings (tiny network, M = 8, 2 games,
   60 s episodes), and passes only when: eight actors are live with distinct ids on the
   dashboard API, episodes from eight distinct actors are stored, the learner publishes a new
   version and every actor plays it, `docker compose restart replay` loses nothing (every
   episode an actor finished is stored or still in its spool), and `docker compose stop` stops
   every service with exit 0 and the learner writes a final checkpoint;
5. removes every container, volume, image and the engine's data root, whatever happened.

Prints a progress line per step and the figures at the end (also build/compose-test/report.json).
Where the engine cannot start it says so in one line and exits 1, unless TAT_SKIP_COMPOSE=1.
Runs with the project's venv (`make test-compose`); `python deploy/compose_test.py --help` lists the knobs."""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from tat.supervise import WaitTimeout, free_port, wait_for

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "build" / "compose-test"
PROJECT = "tatct"
IMAGE = "tat:compose-test"
BASE = "tat-base:bookworm"
ACTORS = 8
BUDGET_S = 1500
"""Everything, from installing packages to the clean-up (the issue asks for at most 15 minutes
of the test itself; the first run on a machine also downloads ~1 GB of wheels and packages)."""
PACKAGES = {"dockerd": "docker.io", "debootstrap": "debootstrap"}
"""Command -> the Debian package that brings it."""
COMPOSE_PACKAGE, COMPOSE_VERSION, COMPOSE_SUITE = "docker-compose", "2.26.1-4", "trixie"
"""Compose v2, the `docker compose` CLI plugin: bookworm packages only the standalone v1
(1.29), so the plugin comes from Debian's next release, whose binary needs glibc >= 2.34
(bookworm has 2.36) and talks to bookworm's engine (20.10, API 1.41)."""
PLUGIN_CONFIG = REPO / "build" / "compose-plugin"
"""The DOCKER_CONFIG the test's `docker` runs with: `cli-plugins/docker-compose` (kept between
runs; the engine and images are what the clean-up removes)."""
BASE_PACKAGES = "python3,python3-venv,python-is-python3,ca-certificates"
PLATFORMS = [f"manylinux_2_{minor}_x86_64" for minor in range(36, 4, -1)] + [
    "manylinux2014_x86_64", "manylinux2010_x86_64", "manylinux1_x86_64", "linux_x86_64"]
"""Every platform tag bookworm's glibc 2.36 runs (pip does not widen a --platform by itself)."""
WHEEL_TAGS = ["--only-binary=:all:", "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311",
              *[arg for platform in PLATFORMS for arg in ("--platform", platform)]]
"""The wheels the base's Python (Debian bookworm's 3.11) installs."""
SETTINGS = {"TAT_RUN": "ct", "TAT_NETWORK": "tiny", "TAT_NODES": "8", "TAT_GAMES": "2", "TAT_MAX_TIME": "60",
            "TAT_PUBLISH_EVERY": "5", "TAT_EVAL_EPISODES": "4"}
"""Small settings: every actor finishes episodes within a minute and the learner publishes often."""

BOOKS = """
import json, sqlite3
from pathlib import Path
from tat.actor.spool import Spool
from tat.replay.store import FILENAME
db = sqlite3.connect(str(Path("/r") / FILENAME))
stored = dict(db.execute("SELECT actor, COUNT(*) FROM episodes GROUP BY actor").fetchall())
ids = {row[0] for row in db.execute("SELECT id FROM episodes")}
finished, pending = set(), set()
for folder in sorted(Path("/s").iterdir()):
    if folder.is_dir():
        spool = Spool(folder)
        finished |= set(spool.finished())
        pending |= set(spool.ids())
lost = sorted(finished - ids - pending)
print(json.dumps({"stored": stored, "finished": len(finished), "pending": len(pending), "lost": lost[:20],
                  "lost_count": len(lost)}))
"""
"""Run in a one-off container of the image over the replay and spool volumes: what the
replay stored per actor, and what the actors' ledgers say they finished (`tat.actor.spool`)."""


class Failed(Exception):
    """A check that did not pass, or a step that could not be done: one line."""


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


class Steps:
    """Runs commands with a log file, a timeout and the engine's socket in the environment."""

    def __init__(self, log: Path, env: dict[str, str]) -> None:
        self.log, self.env = log, env

    def run(self, args: list[str], timeout: float, what: str, stdin: int | None = None,
            check: bool = True, **kwargs) -> subprocess.CompletedProcess:  # type: ignore[no-untyped-def]
        with open(self.log, "a") as log:
            log.write(f"\n$ {' '.join(args)}\n")
            log.flush()
            try:
                proc = subprocess.run(args, env=kwargs.pop("env", self.env), stdin=stdin, stdout=subprocess.PIPE, stderr=kwargs.pop("stderr", log), text=True,
                                      timeout=timeout, **kwargs)
            except subprocess.TimeoutExpired:
                raise Failed(f"{what}: no answer within {timeout:.0f} s (see {self.log})") from None
            log.write(proc.stdout[-20000:])
        if check and proc.returncode != 0:
            raise Failed(f"{what} failed with exit {proc.returncode} (see {self.log})")
        return proc


def install_missing(steps: Steps) -> None:
    missing = sorted({pkg for cmd, pkg in PACKAGES.items() if shutil.which(cmd) is None})
    if not missing:
        return
    say(f"installing {' '.join(missing)}")
    steps.run(["apt-get", "update", "-qq"], 600, "apt-get update")
    steps.run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *missing], 900, "apt-get install")


def debian_mirror() -> str:
    """The Debian mirror this machine's apt uses (read from its sources, never written here)."""
    sources = Path("/etc/apt/sources.list.d")
    for path in sorted(sources.glob("*.sources")) if sources.is_dir() else []:
        for stanza in path.read_text().split("\n\n"):
            uris = re.search(r"^URIs:\s*(\S+)", stanza, re.M)
            suites = re.search(r"^Suites:\s*(.+)$", stanza, re.M)
            if uris and suites and "bookworm" in suites.group(1).split():
                return uris.group(1)
    for path in [Path("/etc/apt/sources.list"), *sorted(sources.glob("*.list"))]:
        if path.is_file():
            found = re.search(r"^deb\s+(?:\[[^]]*\]\s+)?(\S+)\s+bookworm\s", path.read_text(), re.M)
            if found:
                return found.group(1)
    raise Failed("no Debian bookworm mirror in /etc/apt/sources.list(.d): debootstrap needs one")


def compose_plugin(steps: Steps) -> Path:
    """A DOCKER_CONFIG folder whose `docker compose` is Compose v2: the machine's own plugin if
    it has one, else Debian's package of it, fetched by apt with a state of its own (this
    machine's sources, lists and packages stay as they are; the archive's signature is checked
    with the keyring bookworm ships) and unpacked, not installed."""
    home = Path(os.environ.get("DOCKER_CONFIG", Path.home() / ".docker"))
    for config in (home, PLUGIN_CONFIG):
        if steps.run(["docker", "compose", "version"], 60, "docker compose version", check=False,
                     env={**steps.env, "DOCKER_CONFIG": str(config)}).returncode == 0:
            return config
    apt = WORK / "apt"
    shutil.rmtree(apt, ignore_errors=True)
    for folder in ("sources", "lists/partial", "cache/archives/partial", "deb"):
        (apt / folder).mkdir(parents=True)
    (apt / "sources.list").write_text("")
    (apt / "sources" / "next.sources").write_text(
        f"Types: deb\nURIs: {debian_mirror()}\nSuites: {COMPOSE_SUITE}\nComponents: main\n"
        "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg\n")
    options = [f"-o{key}={apt / value}" for key, value in (
        ("Dir::Etc::SourceList", "sources.list"), ("Dir::Etc::SourceParts", "sources"),
        ("Dir::State::Lists", "lists"), ("Dir::Cache", "cache"))]
    steps.run(["apt-get", "-qq", *options, "update"], 600, f"apt-get update ({COMPOSE_SUITE}'s lists, private)")
    fetched = steps.run(["apt-get", "-qq", *options, "download", f"{COMPOSE_PACKAGE}={COMPOSE_VERSION}"], 600,
                        "apt-get download", check=False, cwd=apt / "deb")
    if fetched.returncode != 0:  # the suite moved on (a stable update): its current build, said in the log
        say(f"{COMPOSE_PACKAGE} {COMPOSE_VERSION} is no longer served; taking {COMPOSE_SUITE}'s current one")
        steps.run(["apt-get", "-qq", *options, "download", COMPOSE_PACKAGE], 600, "apt-get download", cwd=apt / "deb")
    deb = next((apt / "deb").glob("*.deb"))
    steps.run(["dpkg-deb", "-x", str(deb), str(apt / "unpacked")], 120, "dpkg-deb -x")
    plugins = PLUGIN_CONFIG / "cli-plugins"
    plugins.mkdir(parents=True, exist_ok=True)
    shutil.copy2(apt / "unpacked" / "usr" / "libexec" / "docker" / "cli-plugins" / "docker-compose", plugins)
    shutil.rmtree(apt, ignore_errors=True)
    steps.run(["docker", "compose", "version"], 60, "docker compose version (the unpacked plugin)",
              env={**steps.env, "DOCKER_CONFIG": str(PLUGIN_CONFIG)})
    return PLUGIN_CONFIG


class Engine:
    """A private dockerd; `stop` removes it and everything it stored."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.socket = root / "docker.sock"
        self.proc: subprocess.Popen | None = None

    @property
    def host(self) -> str:
        return f"unix://{self.socket}"

    def start(self, timeout: float = 60.0, reuse: bool = False) -> None:
        """Start the engine; with `reuse`, take the one a `--keep` run left answering."""
        if reuse and self.socket.exists() and _answers(self.socket):
            return
        old = self.root / "dockerd.pid"
        if old.is_file():  # an engine a `--keep` run left: stopped and wiped, so the run starts clean
            try:
                os.kill(int(old.read_text()), signal.SIGTERM)
                time.sleep(5)
            except (OSError, ValueError):
                pass
            self.stop()
        self.root.mkdir(parents=True, exist_ok=True)
        log = open(self.root / "dockerd.log", "w")
        self.proc = subprocess.Popen(
            ["dockerd", "--data-root", str(self.root / "data"), "--exec-root", str(self.root / "exec"),
             "--host", self.host, "--pidfile", str(self.root / "dockerd.pid"), "--iptables=false",
             "--bridge=none", "--storage-driver", "overlay2"], stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                tail = (self.root / "dockerd.log").read_text().strip().splitlines()[-1:] or ["(no output)"]
                raise Failed(f"the Docker engine cannot start here (exit {self.proc.returncode}): {tail[0][-300:]}")
            if self.socket.exists() and _answers(self.socket):
                return
            time.sleep(0.5)
        raise Failed(f"the Docker engine did not answer on {self.socket} within {timeout:.0f} s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        # overlay and shm mounts a killed engine may leave behind, innermost first
        mounts = [line.split()[1] for line in Path("/proc/mounts").read_text().splitlines()
                  if line.split()[1].startswith(str(self.root))]
        for mount in sorted(mounts, key=len, reverse=True):
            subprocess.run(["umount", "-l", mount], capture_output=True)
        shutil.rmtree(self.root, ignore_errors=True)


def _answers(sock: Path) -> bool:
    try:
        with socket.socket(socket.AF_UNIX) as s:
            s.settimeout(2)
            s.connect(str(sock))
            s.sendall(b"GET /_ping HTTP/1.0\r\n\r\n")
            return b"OK" in s.recv(1024)
    except OSError:
        return False


def disk_mb(path: Path) -> float:
    out = subprocess.run(["du", "-sxm", str(path)], capture_output=True, text=True)
    return float(out.stdout.split()[0]) if out.returncode == 0 and out.stdout else 0.0


def api(port: int, path: str) -> dict:
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
    with opener.open(f"http://127.0.0.1:{port}/api/{path}", timeout=5) as resp:
        return json.loads(resp.read())


def wait(what: str, timeout: float, check):  # type: ignore[no-untyped-def]
    """`tat.supervise.wait_for` on `check()`, a service that is not up yet (refused, half an
    answer) counting as not yet; Failed after `timeout`, with the last such error."""
    last_error = [""]

    def quietly():  # type: ignore[no-untyped-def]
        try:
            return check()
        except (OSError, ValueError, KeyError) as exc:
            last_error[0] = f" (last: {exc})"
            return None
    try:
        return wait_for(quietly, timeout, what, poll_s=2.0)
    except WaitTimeout:
        raise Failed(f"{what}: not within {timeout:.0f} s{last_error[0]}") from None


def build_base(steps: Steps) -> None:
    """A Python 3.11 base image from Debian's packages: debootstrap, then docker import."""
    rootfs = WORK / "rootfs"
    shutil.rmtree(rootfs, ignore_errors=True)
    steps.run(["debootstrap", "--variant=minbase", f"--include={BASE_PACKAGES}", "bookworm", str(rootfs),
               debian_mirror()], 900, "debootstrap")
    tar = subprocess.Popen(["tar", "-C", str(rootfs), "-c", "."], stdout=subprocess.PIPE)
    steps.run(["docker", "import", "-", BASE], 600, "docker import", stdin=tar.stdout)
    tar.wait()
    shutil.rmtree(rootfs, ignore_errors=True)


def build_context(steps: Steps, context: Path) -> None:
    """The repository's files (tracked and new, not ignored) and the wheels, in a folder."""
    files = subprocess.run(["git", "-C", str(REPO), "ls-files", "-co", "--exclude-standard", "-z"],
                           capture_output=True, check=True).stdout.decode().split("\0")
    shutil.rmtree(context, ignore_errors=True)
    for name in filter(None, files):
        source = REPO / name
        if source.is_file():
            (context / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, context / name)
    wheels = context / "deploy" / "wheels"
    steps.run([sys.executable, "-m", "pip", "download", "--quiet", "--require-hashes", "-r",
               str(REPO / "requirements.lock"), "-d", str(wheels), *WHEEL_TAGS], 1800, "pip download (the locked wheels)")
    steps.run([sys.executable, "-m", "pip", "download", "--quiet", "-d", str(wheels), *WHEEL_TAGS,
               "setuptools>=69", "wheel"], 600, "pip download (setuptools, wheel)")


def keep_restarted_logs(steps: Steps, containers: list[str]) -> dict[str, int]:
    """Container -> restarts, for those the engine restarted (`restart: on-failure`); their
    logs, which the clean-up would take with them, are kept in WORK/restarted-<name>.log."""
    restarted = {}
    for name in containers:
        count = steps.run(["docker", "inspect", "--format", "{{.RestartCount}}", name], 60, "docker inspect",
                          check=False).stdout.strip()
        if count.isdigit() and int(count) > 0:
            restarted[name] = int(count)
            logs = steps.run(["docker", "logs", name], 60, "docker logs", check=False, stderr=subprocess.STDOUT)
            (WORK / f"restarted-{name}.log").write_text(logs.stdout)
            say(f"{name} was restarted {count} time(s) by the engine; its log: {WORK / f'restarted-{name}.log'}")
    return restarted


def over_tls(steps: Steps, port: int) -> int:
    """What an actor on another machine does: trust the run's CA (ca.pem from the volume
    access), log in with a role's password (here the observer's) on the published tls/
    endpoint, and fetch the newest weights; their version, or Failed."""
    import zenoh

    from tat.bus.schemas import Weights, decode
    from tat.bus.session import Keys, authenticate, make_config, query, trust

    def cat(volume: str, path: str) -> str:
        return steps.run(["docker", "run", "--rm", "--entrypoint", "cat", "-v", f"{PROJECT}_{volume}:/v:ro", IMAGE,
                          f"/v/{path}"], 120, f"copy {path} out of {volume}").stdout

    with tempfile.TemporaryDirectory() as tmp:
        ca, secret = Path(tmp) / "ca.pem", Path(tmp) / "observer.secret"
        ca.write_text(cat("access", "ca.pem"))
        secret.write_text(cat("access-observer", "credentials"))
        secret.chmod(0o600)
        config = make_config([f"tls/127.0.0.1:{port}"], [], mode="client")
        trust(config, ca)
        authenticate(config, secret)
        try:
            with zenoh.open(config) as session:
                weights = decode(query(session, Keys(SETTINGS["TAT_RUN"]).weights_latest, b""), Weights)
        except Exception as exc:  # noqa: BLE001 - whatever it is, the test says so in one line
            raise Failed(f"no weights from the router's TLS endpoint 127.0.0.1:{port}: {exc}") from None
    return weights.version


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="compose_test", description=__doc__.split("\n\n")[0])
    parser.add_argument("--keep", action="store_true", help="leave the engine, containers and images (debugging)")
    parser.add_argument("--reuse", action="store_true",
                        help="use the engine and base image a --keep run left (debugging; not a clean test)")
    parser.add_argument("--budget", type=int, default=BUDGET_S, help="seconds for everything (default %(default)s)")
    args = parser.parse_args(argv)
    if os.environ.get("TAT_SKIP_COMPOSE") == "1":
        print("test-compose: skipped (TAT_SKIP_COMPOSE=1)")
        return 0
    if os.geteuid() != 0:
        print("test-compose: needs root (it installs docker.io and starts a Docker engine); "
              "set TAT_SKIP_COMPOSE=1 to skip it deliberately", file=sys.stderr)
        return 1
    began = time.monotonic()
    WORK.mkdir(parents=True, exist_ok=True)
    log = WORK / "steps.log"
    log.write_text("")
    engine = Engine(WORK / "engine")
    env = {**os.environ, "DOCKER_HOST": engine.host, "DOCKER_BUILDKIT": "0", "COMPOSE_HTTP_TIMEOUT": "600",
           "DEBIAN_FRONTEND": "noninteractive"}
    steps = Steps(log, env)
    report: dict = {}

    def over_budget(signum: int, frame: object) -> None:
        raise Failed(f"over the budget of {args.budget} s")
    signal.signal(signal.SIGALRM, over_budget)
    signal.alarm(args.budget)
    compose = ["docker", "compose", "-p", PROJECT, "-f", str(WORK / "context" / "docker-compose.yml")]
    try:
        install_missing(steps)
        steps.env["DOCKER_CONFIG"] = str(compose_plugin(steps))
        report["compose"] = steps.run(["docker", "compose", "version", "--short"], 60, "docker compose version").stdout.strip()
        say(f"Compose {report['compose']} (docker compose), config in {steps.env['DOCKER_CONFIG']}")
        engine.start(reuse=args.reuse)
        say(f"engine up: {engine.socket} (overlay2)")
        if args.reuse:
            steps.run([*compose, "down", "-v", "--timeout", "10"], 300, "docker compose down (a previous run's)",
                      check=False)

        t0 = time.monotonic()
        has_base = steps.run(["docker", "image", "inspect", BASE], 60, "docker image inspect", check=False)
        if args.reuse and has_base.returncode == 0:
            say(f"base image {BASE} reused")
        else:
            build_base(steps)
        report["base_image_s"] = round(time.monotonic() - t0, 1)
        say(f"base image {BASE} in {report['base_image_s']:.0f} s")

        t0 = time.monotonic()
        context = WORK / "context"
        build_context(steps, context)
        report["wheels_s"] = round(time.monotonic() - t0, 1)
        say(f"build context with {len(list((context / 'deploy' / 'wheels').glob('*.whl')))} wheels "
            f"in {report['wheels_s']:.0f} s")
        t0 = time.monotonic()
        steps.run(["docker", "build", "--network", "host", "-f", str(context / "deploy" / "Dockerfile"),
                   "--build-arg", f"PYTHON_IMAGE={BASE}", "--build-arg",
                   "PIP_OFFLINE_ARGS=--no-index --find-links /wheels", "-t", IMAGE, str(context)], 1800, "docker build")
        report["image_build_s"] = round(time.monotonic() - t0, 1)
        size = steps.run(["docker", "image", "inspect", IMAGE, "--format", "{{.Size}}"], 60, "docker image inspect")
        report["image_mb"] = round(int(size.stdout.strip()) / 2**20)
        say(f"image {IMAGE} ({report['image_mb']} MB) built in {report['image_build_s']:.0f} s")

        dashboard, router = free_port(), free_port()
        steps.env.update(SETTINGS, TAT_IMAGE=IMAGE, DASHBOARD_PORT=str(dashboard), ROUTER_PORT=str(router))
        t0 = time.monotonic()
        steps.run([*compose, "up", "-d", "--no-build", "--scale", f"actor={ACTORS}"], 900, "docker compose up")
        live = wait(f"{ACTORS} live actors with distinct ids on the dashboard", 420, lambda: (
            lambda ids: ids if len(ids) >= ACTORS else None)(
            sorted({a["id"] for a in api(dashboard, "actors")["actors"] if not a["stale"]})))
        report["actors_playing_s"] = round(time.monotonic() - t0, 1)
        report["actor_ids"] = live
        # Each replica logged in with a password of its own, taken from the pool (ACTOR_SLOTS).
        assert set(live) == {f"actor-{i}" for i in range(ACTORS)}, f"not the pool's first ids: {live}"
        say(f"{len(live)} actors live {report['actors_playing_s']:.0f} s after `up`: {', '.join(live)}")
        report["disk_peak_mb"] = disk_mb(engine.root)

        def books() -> dict:
            out = steps.run(["docker", "run", "--rm", "--entrypoint", "python", "-v", f"{PROJECT}_replay:/r",
                             "-v", f"{PROJECT}_spool:/s", IMAGE, "-c", BOOKS], 120, "the books")
            return json.loads(out.stdout.strip().splitlines()[-1])

        stored = wait(f"episodes stored from {ACTORS} distinct actors", 420,
                      lambda: (lambda b: b if len(b["stored"]) >= ACTORS else None)(books()))
        say(f"episodes stored from {len(stored['stored'])} actors: {sorted(stored['stored'].values())}")

        def playing_new() -> list | None:
            rows = [a for a in api(dashboard, "actors")["actors"] if not a["stale"]]
            versions = [a["weights_version"] for a in rows]
            return versions if len(rows) >= ACTORS and all(v is not None and v >= 1 for v in versions) else None
        versions = wait("every actor playing a weights version >= 1", 420, playing_new)
        say(f"every actor plays a new version: {sorted(versions)}")
        report["tls_weights_version"] = over_tls(steps, router)
        say(f"from the host over TLS (the published port, the run's CA, the observer's password): weights "
            f"v{report['tls_weights_version']}")

        before = books()
        steps.run([*compose, "restart", "replay"], 300, "docker compose restart replay")
        say("replay restarted; letting the actors resend")
        wait("episodes stored after the replay's restart", 300,
             lambda: sum(books()["stored"].values()) > sum(before["stored"].values()))
        time.sleep(20)
        report["actors_ended_on"] = sorted(a["weights_version"] for a in api(dashboard, "actors")["actors"]
                                           if not a["stale"])
        report["learner_version"] = api(dashboard, "summary")["learner_state"]["version"]
        steps.run([*compose, "stop", "actor"], 300, "docker compose stop actor")
        after = books()
        report.update(stored_per_actor=after["stored"], finished=after["finished"], pending=after["pending"],
                      lost_in_replay_restart=after["lost_count"])
        say(f"books: {after['finished']} finished, {sum(after['stored'].values())} stored, {after['pending']} "
            f"still spooled, lost {after['lost_count']}")
        if after["lost_count"]:
            raise Failed(f"the replay's restart lost {after['lost_count']} episodes: {after['lost'][:5]}")

        t0 = time.monotonic()
        steps.run([*compose, "stop"], 300, "docker compose stop")
        report["stop_s"] = round(time.monotonic() - t0, 1)
        states = steps.run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={PROJECT}",
                            "--format", "{{.Names}} {{.Status}}"], 60, "docker ps").stdout.split("\n")
        bad = [s for s in states if s and "Exited (0)" not in s]
        report["restarted"] = keep_restarted_logs(steps, [s.split()[0] for s in states if s])
        learner_log = steps.run([*compose, "logs", "--no-color", "learner"], 60, "docker compose logs").stdout
        if bad:
            raise Failed(f"not every service stopped with exit 0: {bad}")
        if not re.search(r"checkpoint /data/checkpoints/\S+", learner_log.split("stopping")[-1] if "stopping" in
                         learner_log else learner_log):
            raise Failed("the learner wrote no final checkpoint when stopped")
        say(f"every container stopped with exit 0 in {report['stop_s']:.0f} s; the learner checkpointed")
        report["passed"] = True
        return 0
    except Failed as exc:
        report["passed"] = False
        report["failure"] = str(exc)
        if "restarted" not in report and engine.proc is not None and engine.proc.poll() is None:
            names = steps.run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={PROJECT}",
                               "--format", "{{.Names}}"], 60, "docker ps", check=False).stdout.split()
            report["restarted"] = keep_restarted_logs(steps, names)
        print(f"test-compose: FAILED: {exc}", file=sys.stderr)
        return 1
    finally:
        signal.alarm(0)
        if not args.keep:
            if engine.proc is not None and engine.proc.poll() is None:
                subprocess.run([*compose, "down", "-v", "--rmi", "all", "--timeout", "30"], env=steps.env,
                               capture_output=True, timeout=300)
            engine.stop()
            shutil.rmtree(WORK / "context", ignore_errors=True)
            report["disk_after_cleanup_mb"] = disk_mb(WORK)
        report["total_s"] = round(time.monotonic() - began, 1)
        (WORK / "report.json").write_text(json.dumps(report, indent=1) + "\n")
        say("report: " + json.dumps(report))


if __name__ == "__main__":
    sys.exit(main())
