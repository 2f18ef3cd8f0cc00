"""`tat access cluster` (tat/cluster_secrets.py) against a Kubernetes API on loopback.

No cluster runs here: the API is a small HTTP server that keeps Secrets and ConfigMaps in one
namespace with the API's answers for these calls (GET 200/404, POST 201/409, DELETE 200/404,
401 without the bearer token it was given), which is what `kubectl proxy` forwards. The files it
stores are then checked as the workloads use them: the CA verifies the router's certificate,
every actor's password is the one of the router's dictionary.
"""
from __future__ import annotations

import base64
import json
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from support.tls import verified_names
from tat.cluster_secrets import (
    ACCESS,
    ACCESS_KEYS,
    ACTORS,
    CA,
    GENERATION_LABEL,
    OBJECTS,
    WEIGHTS,
    Api,
    ClusterError,
    ensure,
)

NAMESPACE = "tat"
HOSTS = ["router", "router.tat.svc.cluster.local"]


class FakeApi(ThreadingHTTPServer):
    def __init__(self, token: str | None) -> None:
        super().__init__(("127.0.0.1", 0), Handler)
        self.token = token
        self.objects: dict[tuple[str, str], dict] = {}
        self.calls: list[tuple[str, str]] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"


class Handler(BaseHTTPRequestHandler):
    server: FakeApi

    def log_message(self, *args) -> None:
        pass

    def _answer(self, status: int, body: dict) -> None:
        data = json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def _route(self, method: str) -> None:
        self.server.calls.append((method, self.path))
        if self.server.token and self.headers.get("Authorization") != f"Bearer {self.server.token}":
            return self._answer(401, {"message": "Unauthorized"})
        parts = self.path.strip("/").split("/")
        if parts[:4] != ["api", "v1", "namespaces", NAMESPACE] or len(parts) not in (5, 6) \
                or parts[4] not in ("secrets", "configmaps"):
            return self._answer(404, {"message": f"the server could not find {self.path}"})
        kind, name = parts[4], (parts[5] if len(parts) == 6 else None)
        objects = self.server.objects
        if method == "GET" and name:
            found = objects.get((kind, name))
            return self._answer(200, found) if found else self._answer(404, {"message": f'{kind} "{name}" not found'})
        if method == "DELETE" and name:
            if objects.pop((kind, name), None) is None:
                return self._answer(404, {"message": f'{kind} "{name}" not found'})
            return self._answer(200, {"status": "Success"})
        if method == "POST" and name is None:
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            key = (kind, body["metadata"]["name"])
            if key in objects:
                return self._answer(409, {"message": f'{kind} "{key[1]}" already exists'})
            objects[key] = body
            return self._answer(201, body)
        return self._answer(405, {"message": "method not allowed"})

    def do_GET(self) -> None:
        self._route("GET")

    def do_POST(self) -> None:
        self._route("POST")

    def do_DELETE(self) -> None:
        self._route("DELETE")


@pytest.fixture
def cluster() -> Iterator[FakeApi]:
    server = FakeApi(token="the-service-account-token")
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.shutdown()
    server.server_close()


def api_of(server: FakeApi) -> Api:
    return Api(server.url, NAMESPACE, token=server.token, timeout_s=5)


def files_of(found: dict) -> dict[str, bytes]:
    if found["kind"] == "Secret":
        return {k: base64.b64decode(v) for k, v in found["data"].items()}
    return {k: v.encode() for k, v in found["data"].items()}


def stored(server: FakeApi) -> dict[str, dict[str, bytes]]:
    return {name: files_of(body) for (_, name), body in server.objects.items()}


def test_the_first_start_makes_four_objects_that_fit_together(cluster, tmp_path):
    line = ensure(api_of(cluster), "exp1", 3, HOSTS, tmp_path)
    assert line.startswith("made the credentials of run 'exp1' in namespace tat: tat-weights, tat-ca, tat-actors, "
                           "tat-access (3 actor passwords")
    assert [(m, p.rsplit("/", 1)[-1]) for m, p in cluster.calls if m == "POST"] == \
        [("POST", "secrets"), ("POST", "configmaps"), ("POST", "secrets"), ("POST", "secrets")]
    made = stored(cluster)
    assert set(made) == {o.name for o in OBJECTS}
    generations = {body["metadata"]["labels"][GENERATION_LABEL] for body in cluster.objects.values()}
    assert len(generations) == 1
    assert set(made["tat-access"]) == set(ACCESS_KEYS)
    assert set(made["tat-actors"]) == {"actor-0.secret", "actor-1.secret", "actor-2.secret"}
    assert set(made["tat-weights"]) == {"weights.key", "weights.pub"}
    assert set(made["tat-ca"]) == {"ca.pem"} and b"PRIVATE" not in made["tat-ca"]["ca.pem"]
    users = dict(line.split(":", 1) for line in made["tat-access"]["users"].decode().split())
    for key, text in made["tat-actors"].items():
        user, _, password = text.decode().strip().partition(":")
        assert key == f"{user}.secret" and users[user] == password
    acl = json.loads(made["tat-access"]["acl.json"])
    assert "exp1" in json.dumps(acl)
    sans = verified_names(made["tat-ca"]["ca.pem"], made["tat-access"]["router.pem"], tmp_path / "check")
    assert "DNS:router," in sans and "DNS:router.tat.svc.cluster.local" in sans


def test_a_later_start_keeps_them(cluster, tmp_path):
    ensure(api_of(cluster), "default", 2, HOSTS, tmp_path / "first")
    before = json.dumps(sorted(cluster.objects.items()), sort_keys=True)
    cluster.calls.clear()
    line = ensure(api_of(cluster), "default", 2, HOSTS, tmp_path / "second")
    assert line == "kept the credentials namespace tat has (2 actor passwords)"
    assert json.dumps(sorted(cluster.objects.items()), sort_keys=True) == before
    assert {m for m, _ in cluster.calls} == {"GET"}
    more = ensure(api_of(cluster), "default", 5, HOSTS, tmp_path / "third")
    assert "5 actor passwords asked, 2 kept" in more


def test_the_leftovers_of_a_making_stopped_half_way_are_made_anew(cluster, tmp_path):
    api = api_of(cluster)
    ensure(api, "default", 2, HOSTS, tmp_path / "first")
    weights = cluster.objects[(WEIGHTS.kind, WEIGHTS.name)]
    old_ca = cluster.objects[(CA.kind, CA.name)]
    del cluster.objects[(ACCESS.kind, ACCESS.name)]  # the pod died before its last POST
    line = ensure(api, "default", 2, HOSTS, tmp_path / "second")
    assert line.startswith("made the credentials") and "tat-weights" not in line
    assert cluster.objects[(WEIGHTS.kind, WEIGHTS.name)] == weights, "the signing pair is kept"
    assert cluster.objects[(CA.kind, CA.name)]["data"] != old_ca["data"]
    generations = {body["metadata"]["labels"][GENERATION_LABEL] for key, body in cluster.objects.items()
                   if key != (WEIGHTS.kind, WEIGHTS.name)}
    assert len(generations) == 1


def test_a_mix_of_two_makings_is_refused(cluster, tmp_path):
    api = api_of(cluster)
    ensure(api, "default", 2, HOSTS, tmp_path / "first")
    cluster.objects[(ACTORS.kind, ACTORS.name)]["metadata"]["labels"][GENERATION_LABEL] = "another"
    with pytest.raises(ClusterError, match="tat-actors of another making"):
        ensure(api, "default", 2, HOSTS, tmp_path / "second")
    del cluster.objects[(CA.kind, CA.name)]
    with pytest.raises(ClusterError, match="tat-ca missing; tat-actors of another making"):
        ensure(api, "default", 2, HOSTS, tmp_path / "third")


def test_a_refusal_of_the_api_says_which_call_and_why(cluster, tmp_path):
    wrong = Api(cluster.url, NAMESPACE, token="not-the-token", timeout_s=5)
    with pytest.raises(ClusterError, match="GET secrets/tat-access: 401 Unauthorized"):
        ensure(wrong, "default", 2, HOSTS, tmp_path)
    assert cluster.objects == {}


def tat(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tat", *args], capture_output=True, text=True, timeout=120,
                          env=env)


def test_the_command_through_kubectl_proxy_and_its_errors(tmp_path):
    server = FakeApi(token=None)  # kubectl proxy adds the credentials itself
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        first = tat("access", "cluster", "--api", server.url + "/", "--actors", "2", "--tls-host", "router")
        assert first.returncode == 0, first.stderr
        assert first.stdout.startswith("made the credentials of run 'default' in namespace tat")
        again = tat("access", "cluster", "--api", server.url, "--actors", "2", "--tls-host", "router")
        assert again.returncode == 0 and again.stdout.startswith("kept the credentials"), again.stderr
    finally:
        server.shutdown()
        server.server_close()
    gone = tat("access", "cluster", "--api", server.url, "--tls-host", "router")
    assert gone.returncode != 0 and "Traceback" not in gone.stderr
    assert gone.stderr.strip().startswith("tat access cluster: GET secrets/tat-access: cannot reach the API at"), \
        gone.stderr
    outside = tat("access", "cluster", "--tls-host", "router", env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)})
    assert outside.returncode != 0 and "Traceback" not in outside.stderr
    assert "not inside a Kubernetes pod" in outside.stderr and "kubectl proxy" in outside.stderr


def test_in_cluster_reads_the_service_account(tmp_path):
    account = tmp_path / "serviceaccount"
    account.mkdir()
    (account / "token").write_text("abc\n")
    (account / "namespace").write_text("tat\n")
    ca = subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                         "-keyout", str(account / "ca.key"), "-out", str(account / "ca.crt"), "-subj", "/CN=k8s",
                         "-days", "1"], capture_output=True)
    assert ca.returncode == 0, ca.stderr
    api = Api.in_cluster({"KUBERNETES_SERVICE_HOST": "10.96.0.1", "KUBERNETES_SERVICE_PORT": "443"}, account)
    assert (api.base, api.namespace, api.token) == ("https://10.96.0.1:443", "tat", "abc")
    assert api.context is not None
    six = Api.in_cluster({"KUBERNETES_SERVICE_HOST": "fd00::1"}, account)
    assert six.base == "https://[fd00::1]:443"
