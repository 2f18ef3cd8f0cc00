"""`tat access init DIR`: passwords and the router's access control for one run.

Writes DIR/acl.json and DIR/users for `tat router --access DIR`, and one DIR/<role>.secret
per role for the services' `--credentials` (`tat.bus.access` says which role may do what);
with --actors N, a password per actor in place of the shared one (`tat actor
--credentials-pool`). `tat run` does this by itself in the run's directory.

`tat access cluster` makes the same as Kubernetes Secrets, inside the cluster
(`tat.cluster_secrets`).
"""
from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from tat import cluster_secrets
from tat.bus.access import SERVICE_ROLES, AccessFiles, actor_slots, read_users, tls_hosts, write_access, write_tls
from tat.bus.lifecycle import write_atomically
from tat.bus.session import DEFAULT_RUN, run_name


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register `tat access`."""
    p = subparsers.add_parser("access", help="make the bus's passwords and access control",
                              description=__doc__.split("\n\n")[0])
    verbs = p.add_subparsers(dest="verb", required=True, metavar="<verb>")
    init = verbs.add_parser("init", help="write fresh passwords and the router's access control into DIR",
                            description=__doc__.split("\n\n")[1])
    init.add_argument("directory", type=Path, metavar="DIR")
    init.add_argument("--run", default=DEFAULT_RUN, type=run_name,
                      help=f"the run whose keys the roles may use (default {DEFAULT_RUN})")
    init.add_argument("--actors", type=int, default=0, metavar="N",
                      help="a password of its own for each of N actors, actor-0 .. actor-<N-1>, each allowed only "
                           "its own episodes and acks (`tat actor --credentials-pool`); 0 (the default): one "
                           "password shared by every actor")
    init.add_argument("--force", action="store_true", help="replace the passwords DIR already has")
    init.add_argument("--keep", action="store_true",
                      help="keep the passwords DIR already has, add those it lacks (more --actors) and exit 0 "
                           "(safe at every start: docker-compose.yml's access service)")
    init.add_argument("--role-dirs", type=Path, default=None, metavar="DIR",
                      help="also copy each service role's secret to DIR/<role>/credentials, and with --actors each "
                           "actor's to DIR/actor/<id>.secret: one folder per role, which only that role's "
                           "containers mount (docker-compose.yml)")
    init.add_argument("--tls-host", action="append", default=[], metavar="HOST", type=host_list,
                      help="also make a CA and a router certificate valid for HOST (a name or an IP address the "
                           "clients connect to; repeatable, or several separated by commas), for tls/ endpoints; "
                           "with --keep the CA is kept and the certificate made anew only if the hosts changed")
    init.add_argument("--for-containers", action="store_true",
                      help="files readable by any user (0644), so that containers bind-mounting them can read "
                           "them; DIR itself stays 0700, reachable by you only (docker-compose.yml)")
    init.set_defaults(func=run_init)
    cluster = verbs.add_parser(
        "cluster", help="make the run's credentials as Kubernetes Secrets, or keep the ones there (deploy/k8s's Job)",
        description="Make the run's passwords, access control, router certificate and weights signing pair as the "
                    "Secrets tat-access, tat-actors, tat-weights and the ConfigMap tat-ca (deploy/k8s's Job "
                    "`credentials` runs this at first start). Made once, kept after: safe at every start. Inside "
                    "a pod it uses the pod's service account; elsewhere give --api (kubectl proxy).")
    cluster.add_argument("--run", default=DEFAULT_RUN, type=run_name,
                         help=f"the run whose keys the roles may use (default {DEFAULT_RUN})")
    cluster.add_argument("--actors", type=int, default=64, metavar="N",
                         help="a password for each of actor-0 .. actor-<N-1>: the most actor replicas (default 64)")
    cluster.add_argument("--tls-host", action="append", default=[], metavar="HOST", type=host_list, required=True,
                         help="a name or address the router's certificate is for (repeatable, or comma-separated)")
    cluster.add_argument("--api", default=None, metavar="URL",
                         help="the API server, e.g. http://127.0.0.1:8001 of `kubectl proxy` (default: the pod's "
                              "own, with its service account)")
    cluster.add_argument("--namespace", default="tat", help="with --api: the namespace (default tat)")
    cluster.set_defaults(func=run_cluster)


def run_init(args: argparse.Namespace) -> int:
    files = AccessFiles(args.directory)
    existed = files.exists()
    keep = existed and args.keep and not args.force
    if existed and not args.force and not args.keep:
        raise SystemExit(f"tat access init: {args.directory} already has passwords; --force replaces them "
                         "(every service then needs its new .secret), --keep keeps them")
    try:
        actors = actor_slots(args.actors)
        before = set(read_users(files)) if keep else set()
        files = write_access(args.directory, args.run, args.for_containers, actors=actors,
                             keep_passwords=keep)  # ValueError: a folder in use
        hosts = [h for group in args.tls_host for h in group]
        if hosts and not (keep and tls_hosts(files) == hosts):
            write_tls(files, hosts, args.for_containers, keep_ca=keep)
        if args.role_dirs is not None:
            _copy_to_role_dirs(files, args.role_dirs, actors, 0o644 if args.for_containers else 0o600)
    except OSError as exc:
        raise SystemExit(f"tat access init: cannot write {args.directory}: {exc.strerror}") from None
    except ValueError as exc:
        raise SystemExit(f"tat access init: {exc}") from None
    where = f"; each role's secret in {args.role_dirs}/<role>/" if args.role_dirs else ""
    if keep:
        added = sorted(set(read_users(files)) - before)
        print(f"kept the passwords {files.directory}/ has" + (f", added {len(added)} ({', '.join(added[:4])}"
              f"{', …' if len(added) > 4 else ''})" if added else "") + where)
        return 0
    who = "reachable by you only" if args.for_containers else "readable by you only"
    print(f"wrote the access control of run {args.run!r} into {files.directory}/ ({who}):")
    print(f"  router:   tat router --access {files.directory}")
    for command, role in SERVICE_ROLES.items():
        if role == "actor" and actors:
            print(f"  actor:    tat actor --credentials-pool DIR (a folder of {actors[0]}.secret .. "
                  f"{actors[-1]}.secret; one per actor) ...")
        else:
            print(f"  {command + ':':9} tat {command} --credentials {files.secret(role)} ...")
    print(f"  readers (status, dashboards): --credentials {files.secret('observer')}")
    if hosts:
        print(f"  TLS for {', '.join(hosts)}: the router listens on tls/<host>:<port>; every client adds "
              f"--tls-ca {files.ca}")
    return 0


def run_cluster(args: argparse.Namespace) -> int:
    hosts = [h for group in args.tls_host for h in group]
    try:
        api = (cluster_secrets.Api(args.api.rstrip("/"), args.namespace) if args.api
               else cluster_secrets.Api.in_cluster(os.environ))
        with tempfile.TemporaryDirectory(prefix="tat-credentials-") as work:
            print(cluster_secrets.ensure(api, args.run, args.actors, hosts, Path(work)), flush=True)
    except (cluster_secrets.ClusterError, ValueError) as exc:
        raise SystemExit(f"tat access cluster: {exc}") from None
    return 0


def host_list(text: str) -> list[str]:
    """argparse type of --tls-host: one host or several separated by commas (empty items, as
    an unset variable leaves in docker-compose.yml's list, are skipped)."""
    hosts = [h.strip() for h in text.split(",") if h.strip()]
    for host in hosts:
        if not all(c.isalnum() or c in ".-:[]" for c in host):
            raise argparse.ArgumentTypeError(f"{host!r} is not a host name or an IP address")
    return hosts


def _copy_to_role_dirs(files: AccessFiles, role_dirs: Path, actors: list[str], mode: int) -> None:
    """Each service role's secret to role_dirs/<role>/credentials; with per-actor passwords,
    role_dirs/actor/ holds one <id>.secret per actor instead (and no other secret). Each
    folder also gets the run's CA certificate (public), if there is one, as ca.pem."""
    for role in sorted(set(SERVICE_ROLES.values()) | {"observer"}):
        folder = role_dirs / role
        folder.mkdir(parents=True, exist_ok=True)
        if files.ca.is_file():
            write_atomically(folder / files.ca.name, files.ca.read_bytes(), mode=0o644)
        if role == "actor" and actors:
            (folder / "credentials").unlink(missing_ok=True)  # a shared password the router no longer takes
            for stale in folder.glob("*.secret"):
                if stale.name.removesuffix(".secret") not in actors:
                    stale.unlink()
            for actor in actors:
                write_atomically(folder / f"{actor}.secret", files.secret(actor).read_bytes(), mode=mode)
            continue
        if role == "actor":
            for stale in folder.glob("*.secret"):
                stale.unlink()
        write_atomically(folder / "credentials", files.secret(role).read_bytes(), mode=mode)
