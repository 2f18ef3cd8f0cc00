"""Who may do what on the bus: the roles of a run, the router's access control for them, and
their credentials.

With access control on, every service authenticates to the router with a user name and a
password (zenoh's usrpwd authentication, checked when the session opens), and the user name
is its role. The router then lets each role send and receive exactly the messages its service
uses (`ROLES`), on the keys of one run, and denies everything else: only the learner publishes
weights, only actors publish episodes, only the replay acknowledges them, and an observer (the
`tat run` status line, a dashboard elsewhere) only reads. A client without a valid password
cannot even open a session.

`write_access(directory, run)` (the command `tat access init`) writes, into a 0700 folder:

    DIR/acl.json          the router's `access_control` block (generated from ROLES)
    DIR/users             the router's password dictionary, one `user:password` line per role
    DIR/<role>.secret     one service's `user:password` (given to it with --credentials)

and with TLS hosts (`tat access init --tls-host`), for runs across machines: DIR/ca.pem (what
clients trust, `--tls-ca`), DIR/ca.key, DIR/router.pem and DIR/router.key, which the router
serves on its tls/ endpoints.

Passwords never appear on a command line (where `ps` shows them) or in a log.
"""
from __future__ import annotations

import ipaddress
import json
import os
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from tat.bus.lifecycle import write_atomically
from tat.bus.session import Keys, check_name, read_secret
from tat.bus.wire import NAME

if TYPE_CHECKING:
    import zenoh

KeySet = Callable[[Keys], tuple[str, ...]]


def _none(keys: Keys) -> tuple[str, ...]:
    return ()


@dataclass(frozen=True)
class Grant:
    """What one role may do, as the key expressions of a run."""

    put: KeySet = _none
    """Keys it publishes on."""
    subscribe: KeySet = _none
    """Keys it subscribes to (and receives publications on)."""
    query: KeySet = _none
    """Keys it sends queries to (and receives replies from)."""
    serve: KeySet = _none
    """Keys it declares queryables on (and receives queries and sends replies on)."""
    subscribers_seen: KeySet | None = None
    """Keys whose subscriber declarations it is told of (default: `put`'s). A declared publisher
    sends only where it knows of a subscriber, so one that may put on a single key of a
    wildcard (an actor on its own trajectory/<id>) must still hear of the wildcard subscriber."""

    def rules(self, keys: Keys) -> list[tuple[str, str, tuple[str, ...]]]:
        """(flow, message, key expressions) that this grant allows, as zenoh's ACL sees them
        from the router: ingress is what the client sends, egress what the router sends it."""
        out = []
        # A declared publisher sends only where the router has told it of a subscriber, so a
        # role that publishes receives the subscriber declarations on its keys.
        for keyset, sent, received in ((self.put, ("put",), ()),
                                       (self.subscribers_seen or self.put, (), ("declare_subscriber",)),
                                       (self.subscribe, ("declare_subscriber",), ("put",)),
                                       (self.query, ("query",), ("reply",)),
                                       (self.serve, ("declare_queryable", "reply"), ("query",))):
            exprs = keyset(keys)
            if exprs:
                out += [("ingress", m, exprs) for m in sent] + [("egress", m, exprs) for m in received]
        return out


def _replay_queryables(k: Keys) -> tuple[str, ...]:
    return (k.replay_sample, k.replay_transitions, k.replay_episodes, k.replay_returns)


ROLES: dict[str, Grant] = {
    "learner": Grant(put=lambda k: (k.weights, k.component_metrics("learner")),
                     serve=lambda k: (k.weights_latest,),
                     query=_replay_queryables,
                     subscribe=lambda k: (k.weights, k.evals, k.all_metrics)),  # its dashboard's monitor
    "actor": Grant(put=lambda k: (k.trajectories, k.reanalysed_all, k.component_metrics("actor")),
                   subscribe=lambda k: (k.acks, k.weights),
                   query=lambda k: (k.weights_latest, k.replay_positions)),
    "replay": Grant(put=lambda k: (k.acks, k.component_metrics("replay")),
                    subscribe=lambda k: (k.trajectories, k.reanalysed_all, k.weights),  # versions bound reanalyse
                    query=lambda k: (k.weights_latest,),  # at start: the version that bounds reanalyse
                    serve=lambda k: (*_replay_queryables(k), k.replay_positions)),
    "evaluator": Grant(put=lambda k: (k.evals, k.component_metrics("eval")),
                       subscribe=lambda k: (k.weights,),
                       query=lambda k: (k.weights_latest,)),
    "observer": Grant(subscribe=lambda k: (k.weights, k.evals, k.all_metrics),
                      query=lambda k: (k.weights_latest, k.replay_episodes, k.replay_returns)),
}
"""Each service's role (its user name). The services use exactly these keys (`tat.bus.session`
lists them); a key a service needs and its role lacks shows as messages that never arrive."""

SERVICE_ROLES = {"learner": "learner", "actor": "actor", "replay": "replay", "eval": "evaluator"}
"""The role of each `tat <command>` that opens a session."""


def actor_grant(actor: str) -> Grant:
    """What actor `actor` may do when it has a password of its own: publish only its own
    trajectory, reanalysed targets and metrics, receive only its own acks (so it can neither
    publish under another actor's ids nor learn them), and read the weights and positions."""
    return Grant(put=lambda k: (k.trajectory(actor), k.reanalysed(actor), k.metrics("actor", actor)),
                 subscribers_seen=lambda k: (k.trajectories, k.reanalysed_all, k.component_metrics("actor")),
                 subscribe=lambda k: (k.ack(actor), k.weights),
                 query=lambda k: (k.weights_latest, k.replay_positions))


def actor_slots(count: int) -> list[str]:
    """The ids of `count` actors known in advance: actor-0 .. actor-<count - 1>, as `tat run`
    names its actors and a Kubernetes StatefulSet its pods."""
    if count < 0:
        raise ValueError(f"the number of actors must be ≥ 0, not {count}")
    return [f"actor-{i}" for i in range(count)]


def grants(actors: Sequence[str] = ()) -> dict[str, Grant]:
    """User name -> grant: the roles, and with `actors` (ids known in advance, as `tat run`
    knows them) one user per actor in place of the shared actor role."""
    if not actors:
        return dict(ROLES)
    clash = sorted(set(actors) & set(ROLES))
    if clash:
        raise ValueError(f"actor ids {clash} are role names")
    return {**{r: g for r, g in ROLES.items() if r != "actor"}, **{a: actor_grant(check_name(a)) for a in actors}}


def access_control(runs: str | Sequence[str], actors: Sequence[str] = ()) -> dict:
    """The router's `access_control` config for run `runs` (or each of several runs sharing
    one router, as `tat compare`'s legs do): deny by default, each role (and each of `actors`,
    see `grants`) allowed exactly its grant, in every one of the runs."""
    every = [Keys(run) for run in ([runs] if isinstance(runs, str) else runs)]
    if not every:
        raise ValueError("an access control needs at least one run")
    rules, subjects, policies = [], [], []
    for role, grant in grants(actors).items():
        ids = []
        merged: dict[tuple[str, str], list[str]] = {}  # (flow, message) -> every run's key expressions
        for keys in every:
            for flow, message, exprs in grant.rules(keys):
                known = merged.setdefault((flow, message), [])
                known.extend(e for e in exprs if e not in known)
        for (flow, message), key_exprs in merged.items():
            ids.append(f"{role}-{flow}-{message}")
            rules.append({"id": ids[-1], "permission": "allow", "flows": [flow], "messages": [message],
                          "key_exprs": key_exprs})
        subjects.append({"id": role, "usernames": [role]})
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class AccessFiles:
    """The files of one run's access control (see the module's docstring)."""

    directory: Path

    @property
    def acl(self) -> Path:
        return self.directory / "acl.json"

    @property
    def users(self) -> Path:
        return self.directory / "users"

    def secret(self, user: str) -> Path:
        """The credentials file of `user`: a role, or an actor with a password of its own."""
        if user not in ROLES and not NAME.fullmatch(user):
            raise ValueError(f"user {user!r} is neither one of {', '.join(ROLES)} nor an actor id")
        return self.directory / f"{user}.secret"

    @property
    def ca(self) -> Path:
        """The CA certificate clients trust for tls/ endpoints (`--tls-ca`)."""
        return self.directory / "ca.pem"

    @property
    def router_certificate(self) -> Path:
        return self.directory / "router.pem"

    @property
    def router_key(self) -> Path:
        return self.directory / "router.key"

    @property
    def router_hosts(self) -> Path:
        """The hosts router.pem is valid for, one a line (so that a changed list makes a new one)."""
        return self.directory / "router.hosts"

    def exists(self) -> bool:
        return self.acl.is_file() and self.users.is_file()


def _natural(name: str) -> tuple[str, int]:
    stem, _, number = name.rpartition("-")
    return (stem, int(number)) if number.isdigit() else (name, -1)


def pool_ids(directory: Path) -> list[str]:
    """The actor ids of a folder of actor credentials (`<id>.secret` files, each naming its own
    id as its user: `tat access init --actors N --role-dirs`), in order (actor-2 before
    actor-10); ValueError if it has none or a file names another user."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"the credentials pool {directory} is not a folder")
    ids = []
    for path in directory.glob("*.secret"):
        user = path.name.removesuffix(".secret")
        if user in ROLES or not NAME.fullmatch(user):
            continue
        if read_secret(path)[0] != user:
            raise ValueError(f"{path} holds the credentials of another user than {user!r}")
        ids.append(user)
    if not ids:
        raise ValueError(f"the credentials pool {directory} holds no actor's <id>.secret "
                         "(write them with `tat access init --actors N --role-dirs DIR`)")
    return sorted(ids, key=_natural)


def _write(path: Path, text: str, mode: int) -> None:
    """Atomically and durably (the router and every service read these at each start), with
    exactly `mode`, also when the file existed with other permissions."""
    write_atomically(path, text, mode=mode)


def write_access(directory: Path, run: str | Sequence[str], for_containers: bool = False,
                 actors: Sequence[str] = (), keep_passwords: bool = False) -> AccessFiles:
    """Fresh passwords for every role (and each of `actors`: `grants`) and the router's ACL
    for `run` (or several runs on one router: `access_control`), into `directory` (0700).
    `keep_passwords` keeps the password of every user the folder already has (a resumed run
    with more actors adds theirs).

    The files are 0600; `for_containers` makes them 0644 so that a container's own user
    (uid 10001 in deploy/Dockerfile) reads the ones bind-mounted into it, while on the host
    the 0700 folder still keeps every other user out."""
    files = AccessFiles(Path(directory))
    if files.directory.is_dir() and any(files.directory.iterdir()) and not files.exists():
        raise ValueError(f"{files.directory} is not empty and holds no access files: choose an empty or new folder "
                         "(it becomes readable by you only)")
    files.directory.mkdir(parents=True, exist_ok=True)
    os.chmod(files.directory, 0o700)
    mode = 0o644 if for_containers else 0o600
    kept = read_users(files) if keep_passwords and files.exists() else {}
    passwords = {user: kept.get(user) or secrets.token_urlsafe(24) for user in grants(actors)}
    _write(files.acl, json.dumps(access_control(run, actors), indent=1) + "\n", mode)
    _write(files.users, "".join(f"{role}:{pw}\n" for role, pw in passwords.items()), mode)
    for role, pw in passwords.items():
        _write(files.secret(role), f"{role}:{pw}\n", mode)
    return files


def read_users(files: AccessFiles) -> dict[str, str]:
    """User -> password of the router's dictionary."""
    return dict(line.split(":", 1) for line in files.users.read_text().split() if ":" in line)


def read_acl(files: AccessFiles) -> dict:
    """The router's access_control block, or ValueError."""
    try:
        acl = json.loads(files.acl.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read {files.acl}: {exc.strerror} (write it with `tat access init`)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{files.acl} is not JSON: {exc}") from None
    if not isinstance(acl, dict) or acl.get("enabled") is not True:
        raise ValueError(f"{files.acl} is not an enabled access_control block")
    if not files.users.is_file():
        raise ValueError(f"{files.users} is missing (write it with `tat access init`)")
    return acl


def protect(config: zenoh.Config, files: AccessFiles) -> None:
    """Turn a router's config into one that authenticates every client against `files.users`
    and applies `files.acl`, and serves tls/ endpoints with the router's certificate if the
    files have one; ValueError if the files are not usable."""
    acl = read_acl(files)
    config.insert_json5("access_control", json.dumps(acl))
    config.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": str(files.users.resolve())}))
    if files.router_certificate.is_file() and files.router_key.is_file():
        config.insert_json5("transport/link/tls", json.dumps({
            "listen_certificate": str(files.router_certificate.resolve()),
            "listen_private_key": str(files.router_key.resolve())}))


def tls_hosts(files: AccessFiles) -> list[str] | None:
    """The hosts the router's certificate was made for (`write_tls`), or None if it has none."""
    if not (files.router_certificate.is_file() and files.ca.is_file() and files.router_hosts.is_file()):
        return None
    return files.router_hosts.read_text().split()


def write_tls(files: AccessFiles, hosts: list[str], for_containers: bool = False, keep_ca: bool = False) -> None:
    """A CA of its own (ca.pem, and ca.key to sign more) and a router certificate for
    `hosts` (names or IP addresses the actors connect to), made with the openssl command;
    each key 0600 (0644 `for_containers`, as `write_access`). `keep_ca` signs the new router
    certificate with the CA the folder has, if it has one, so clients keep trusting it."""

    if shutil.which("openssl") is None:
        raise ValueError("TLS certificates need the openssl command (apt-get install openssl)")
    names = []
    for host in hosts:
        try:
            names.append(f"IP:{ipaddress.ip_address(host)}")
        except ValueError:
            names.append(f"DNS:{host}")
    d = files.directory
    curve = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]

    def openssl(*args: str) -> None:
        done = subprocess.run(["openssl", *args], capture_output=True, text=True)
        if done.returncode != 0:
            raise ValueError(f"openssl {args[0]} failed: {done.stderr.strip()[-300:]}")

    if not (keep_ca and files.ca.is_file() and (d / "ca.key").is_file()):
        openssl("req", "-x509", *curve, "-keyout", str(d / "ca.key"), "-out", str(files.ca), "-days", "3650",
                "-subj", "/CN=tat bus CA")
    with tempfile.TemporaryDirectory() as tmp:
        ext = Path(tmp) / "ext.cnf"
        ext.write_text(f"subjectAltName={','.join(names)}\nbasicConstraints=CA:FALSE\n"
                       "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n")
        csr = Path(tmp) / "router.csr"
        openssl("req", *curve, "-keyout", str(files.router_key), "-out", str(csr), "-subj", "/CN=tat router")
        openssl("x509", "-req", "-in", str(csr), "-CA", str(files.ca), "-CAkey", str(d / "ca.key"),
                "-CAcreateserial", "-out", str(files.router_certificate), "-days", "3650", "-extfile", str(ext))
    (d / "ca.srl").unlink(missing_ok=True)
    os.chmod(files.ca, 0o644)
    os.chmod(files.router_certificate, 0o644)
    os.chmod(d / "ca.key", 0o600)  # signs router certificates: never for a container
    os.chmod(files.router_key, 0o644 if for_containers else 0o600)
    write_atomically(files.router_hosts, "".join(f"{h}\n" for h in hosts), mode=0o644)
