"""The run's credentials made inside a Kubernetes cluster at its first start (`tat access cluster`).

deploy/k8s's Job `credentials` runs this once per `kubectl apply -k`: it makes the passwords,
the router's access control and TLS certificate (`tat access init`) and the weights' signing
pair (`tat keys init`) in a memory-backed folder of its pod and stores them as the three
Secrets and the ConfigMap the workloads mount (`OBJECTS`). Nothing is made on the operator's
machine and nothing is written to a disk; the pods that mount an object not made yet wait for
it (the kubelet retries the mount).

Made once, kept after: `tat-access` is written last, so its presence says the others are there
(a Job pod stopped half-way leaves no `tat-access`, and the next one deletes its leftovers and
starts again). Every object of one making carries the label `GENERATION_LABEL` with the same
random value, so that a mix of two makings is refused, never used.

The API is spoken over the standard library (four REST calls: the official client would bring
a dozen packages into the image for them): in a pod with its service account's token and CA,
or through `kubectl proxy` (`--api http://127.0.0.1:8001`) from anywhere.
"""
from __future__ import annotations

import base64
import json
import secrets
import ssl
import urllib.error
import urllib.request
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from tat.bus.access import AccessFiles, actor_slots, write_access, write_tls
from tat.bus.signing import PRIVATE_FILE, PUBLIC_FILE, make_pair

SERVICE_ACCOUNT = Path("/var/run/secrets/kubernetes.io/serviceaccount")
"""Where a pod finds its service account's token, the cluster's CA and its namespace."""

GENERATION_LABEL = "tat.credentials/generation"

ACCESS_KEYS = ("acl.json", "users", "router.pem", "router.key", "learner.secret", "replay.secret",
               "evaluator.secret", "observer.secret")
"""The files of `tat-access` (the Makefile's ACCESS_FILES): never `ca.key`, never an actor's."""


@dataclass(frozen=True)
class ClusterObject:
    kind: str
    """The API's plural: "secrets" or "configmaps"."""
    name: str


WEIGHTS = ClusterObject("secrets", "tat-weights")
CA = ClusterObject("configmaps", "tat-ca")
ACTORS = ClusterObject("secrets", "tat-actors")
ACCESS = ClusterObject("secrets", "tat-access")
OBJECTS = (WEIGHTS, CA, ACTORS, ACCESS)
"""In the order they are made: `tat-access`, the marker of a finished making, last."""


class ClusterError(Exception):
    """The API refused or could not be reached; the message says which call and why."""


@dataclass(frozen=True)
class Api:
    """The few calls of the Kubernetes API this needs, in one namespace."""

    base: str
    namespace: str
    token: str | None = None
    context: ssl.SSLContext | None = None
    timeout_s: float = 15.0

    @classmethod
    def in_cluster(cls, environ: Mapping[str, str], account: Path = SERVICE_ACCOUNT) -> Api:
        host, port = environ.get("KUBERNETES_SERVICE_HOST"), environ.get("KUBERNETES_SERVICE_PORT", "443")
        if not host or not (account / "token").is_file():
            raise ClusterError("not inside a Kubernetes pod with a service account token "
                               f"({account}/token); outside one, run `kubectl proxy` and give --api")
        if ":" in host:
            host = f"[{host}]"
        return cls(f"https://{host}:{port}", (account / "namespace").read_text().strip(),
                   (account / "token").read_text().strip(),
                   ssl.create_default_context(cafile=str(account / "ca.crt")))

    def _call(self, method: str, path: str, body: dict | None = None) -> tuple[int, dict]:
        request = urllib.request.Request(
            f"{self.base}/api/v1/namespaces/{self.namespace}/{path}", method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"Accept": "application/json", "Content-Type": "application/json",
                     **({"Authorization": f"Bearer {self.token}"} if self.token else {})})
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s, context=self.context) as response:
                return response.status, json.loads(response.read() or b"{}")
        except urllib.error.HTTPError as exc:
            try:
                reason = json.loads(exc.read()).get("message", "")
            except ValueError:
                reason = ""
            return exc.code, {"message": reason or exc.reason}
        except (urllib.error.URLError, OSError) as exc:
            raise ClusterError(f"{method} {path}: cannot reach the API at {self.base}: "
                               f"{getattr(exc, 'reason', exc)}") from None

    def get(self, obj: ClusterObject) -> dict | None:
        status, body = self._call("GET", f"{obj.kind}/{obj.name}")
        if status == 404:
            return None
        if status != 200:
            raise ClusterError(f"GET {obj.kind}/{obj.name}: {status} {body.get('message', '')}")
        return body

    def create(self, obj: ClusterObject, files: Mapping[str, bytes], generation: str) -> None:
        if obj.kind == "secrets":
            content = {"type": "Opaque", "data": {k: base64.b64encode(v).decode() for k, v in files.items()}}
        else:
            content = {"data": {k: v.decode() for k, v in files.items()}}
        manifest = {"apiVersion": "v1", "kind": "Secret" if obj.kind == "secrets" else "ConfigMap",
                    "metadata": {"name": obj.name, "labels": {GENERATION_LABEL: generation,
                                                             "app.kubernetes.io/part-of": "tat"}},
                    **content}
        status, body = self._call("POST", obj.kind, manifest)
        if status == 409:
            raise ClusterError(f"{obj.kind}/{obj.name} appeared while this pod made it: another making runs "
                               "beside this one (the Job's next pod will find a finished one)")
        if status not in (200, 201):
            raise ClusterError(f"POST {obj.kind}/{obj.name}: {status} {body.get('message', '')}")

    def delete(self, obj: ClusterObject) -> None:
        status, body = self._call("DELETE", f"{obj.kind}/{obj.name}")
        if status not in (200, 202, 404):
            raise ClusterError(f"DELETE {obj.kind}/{obj.name}: {status} {body.get('message', '')}")


def generation_of(found: dict) -> str | None:
    return (found.get("metadata", {}).get("labels") or {}).get(GENERATION_LABEL)


def actor_count(found: dict) -> int:
    return sum(1 for key in found.get("data") or {} if key.endswith(".secret"))


def ensure(api: Api, run: str, actors: int, hosts: list[str], workdir: Path) -> str:
    """Make the run's credentials in the cluster unless a finished making is there; returns the
    line to log. ClusterError if the API refuses, or if what is there is a mix of makings."""
    slots = actor_slots(actors)
    access = api.get(ACCESS)
    if access is not None:
        return _kept(api, access, actors)
    for leftover in (CA, ACTORS):  # of a making stopped half-way: nothing can have used them
        api.delete(leftover)
    generation = secrets.token_hex(8)
    made = []
    if api.get(WEIGHTS) is None:  # kept across makings: only the learner's signature depends on it
        keys = make_pair(workdir / "keys")
        api.create(WEIGHTS, {PRIVATE_FILE: keys.private.read_bytes(), PUBLIC_FILE: keys.public.read_bytes()},
                   generation)
        made.append(WEIGHTS.name)
    files = write_access(workdir / "access", run, actors=slots)
    write_tls(files, hosts)
    api.create(CA, {"ca.pem": files.ca.read_bytes()}, generation)
    api.create(ACTORS, {f"{a}.secret": files.secret(a).read_bytes() for a in slots}, generation)
    api.create(ACCESS, _access_files(files), generation)
    made += [CA.name, ACTORS.name, ACCESS.name]
    return (f"made the credentials of run {run!r} in namespace {api.namespace}: {', '.join(made)} "
            f"({actors} actor passwords, a router certificate for {', '.join(hosts)})")


def _access_files(files: AccessFiles) -> dict[str, bytes]:
    return {key: (files.directory / key).read_bytes() for key in ACCESS_KEYS}


def _kept(api: Api, access: dict, actors: int) -> str:
    generation = generation_of(access)
    found = {obj: api.get(obj) for obj in (CA, ACTORS)}
    missing = [obj.name for obj, body in found.items() if body is None]
    mixed = [obj.name for obj, body in found.items() if body is not None and generation_of(body) != generation]
    if missing or mixed:
        problem = (f"{', '.join(missing)} missing" if missing else "") + \
                  ("; " if missing and mixed else "") + (f"{', '.join(mixed)} of another making" if mixed else "")
        raise ClusterError(f"tat-access is there but {problem}: the run's credentials do not fit together; "
                           f"delete {', '.join(o.name for o in OBJECTS if o is not WEIGHTS)} to make them anew "
                           "(every pod then needs a restart)")
    have = actor_count(found[ACTORS] or {})
    short = (f"; {actors} actor passwords asked, {have} kept: pods past actor-{have - 1} wait for one (delete the "
             "objects to make more)" if have < actors else "")
    return f"kept the credentials namespace {api.namespace} has ({have} actor passwords){short}"
