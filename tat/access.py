"""`tat access init DIR`: passwords and the router's access control for one run.

Writes DIR/acl.json and DIR/users for `tat router --access DIR`, and one DIR/<role>.secret
per role for the services' `--credentials` (`tat.bus.access` says which role may do what).
`tat run` does this by itself in the run's directory (a password per actor there).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from tat.bus.access import SERVICE_ROLES, AccessFiles, write_access, write_tls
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
    init.add_argument("--force", action="store_true", help="replace the passwords DIR already has")
    init.add_argument("--keep", action="store_true",
                      help="keep the passwords DIR already has and exit 0 (safe at every start: "
                           "docker-compose.yml's access service)")
    init.add_argument("--role-dirs", type=Path, default=None, metavar="DIR",
                      help="also copy each service role's secret to DIR/<role>/credentials: one folder per role, "
                           "which only that role's containers mount (docker-compose.yml)")
    init.add_argument("--tls-host", action="append", default=[], metavar="HOST",
                      help="also make a CA and a router certificate valid for HOST (a name or an IP address the "
                           "clients connect to; repeatable), for tls/ endpoints")
    init.add_argument("--for-containers", action="store_true",
                      help="files readable by any user (0644), so that containers bind-mounting them can read "
                           "them; DIR itself stays 0700, reachable by you only (docker-compose.yml)")
    init.set_defaults(func=run_init)


def run_init(args: argparse.Namespace) -> int:
    files = AccessFiles(args.directory)
    kept = files.exists() and args.keep and not args.force
    if files.exists() and not args.force and not args.keep:
        raise SystemExit(f"tat access init: {args.directory} already has passwords; --force replaces them "
                         "(every service then needs its new .secret), --keep keeps them")
    try:
        if not kept:
            files = write_access(args.directory, args.run, args.for_containers)  # ValueError: a folder in use
            if args.tls_host:
                write_tls(files, args.tls_host, args.for_containers)
        if args.role_dirs is not None:
            for role in sorted(set(SERVICE_ROLES.values()) | {"observer"}):
                (args.role_dirs / role).mkdir(parents=True, exist_ok=True)
                write_atomically(args.role_dirs / role / "credentials", files.secret(role).read_bytes(),
                                 mode=0o644 if args.for_containers else 0o600)
    except OSError as exc:
        raise SystemExit(f"tat access init: cannot write {args.directory}: {exc.strerror}") from None
    except ValueError as exc:
        raise SystemExit(f"tat access init: {exc}") from None
    if kept:
        print(f"kept the access control {files.directory}/ has"
              + (f"; each role's secret in {args.role_dirs}/<role>/credentials" if args.role_dirs else ""))
        return 0
    who = "reachable by you only" if args.for_containers else "readable by you only"
    print(f"wrote the access control of run {args.run!r} into {files.directory}/ ({who}):")
    print(f"  router:   tat router --access {files.directory}")
    for command, role in SERVICE_ROLES.items():
        print(f"  {command + ':':9} tat {command} --credentials {files.secret(role)} ...")
    print(f"  readers (status, dashboards): --credentials {files.secret('observer')}")
    if args.tls_host:
        print(f"  TLS for {', '.join(args.tls_host)}: the router listens on tls/<host>:<port>; every client adds "
              f"--tls-ca {files.ca}")
    return 0
