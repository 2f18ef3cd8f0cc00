"""deploy/k8s/, checked without a cluster or the network.

Every manifest is validated against the official Kubernetes client's models (strict types,
unknown fields and snake_case spellings rejected, required fields present), then checked for
what the deployment promises: 8 actors, resources and probes everywhere, the replay's own
volume, the learner's claim, Services for the router and the dashboard.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml
from pydantic import ValidationError  # the kubernetes client's models are pydantic models

from support.deploy import DEPLOY, SERVICES, allowed_env, dockerfile_stages, image_uid, load_compose
from support.tls import verified_names
from tat.bus.access import SERVICE_ROLES, AccessFiles
from tat.bus.signing import PRIVATE_FILE, PUBLIC_FILE

K8S = DEPLOY / "k8s"
CLUSTER_ONLY = ("TAT_CONNECT", "TAT_TLS_CA")
"""Settings where Kubernetes differs from compose: both speak TLS to the router, but a pod reads
the address from the ConfigMap and the CA from the ConfigMap tat-ca, a compose service both
from its environment and its role's volume."""


@pytest.fixture(scope="module")
def services() -> dict:
    return load_compose()["services"]


@pytest.fixture(scope="module")
def stages() -> list:
    return dockerfile_stages()


def models() -> dict[tuple[str, str], type]:
    from kubernetes import client  # ~0.3 s: only the tests that need it pay for it

    return {("apps/v1", "Deployment"): client.V1Deployment, ("apps/v1", "StatefulSet"): client.V1StatefulSet,
            ("v1", "Service"): client.V1Service, ("v1", "ConfigMap"): client.V1ConfigMap,
            ("v1", "PersistentVolumeClaim"): client.V1PersistentVolumeClaim, ("v1", "Namespace"): client.V1Namespace,
            ("networking.k8s.io/v1", "NetworkPolicy"): client.V1NetworkPolicy,
            ("batch/v1", "Job"): client.V1Job, ("v1", "ServiceAccount"): client.V1ServiceAccount,
            ("rbac.authorization.k8s.io/v1", "Role"): client.V1Role,
            ("rbac.authorization.k8s.io/v1", "RoleBinding"): client.V1RoleBinding}


@pytest.fixture(scope="module")
def kustomization() -> dict:
    return yaml.safe_load((K8S / "kustomization.yaml").read_text())


@pytest.fixture(scope="module")
def manifests(kustomization) -> dict[tuple[str, str], dict]:
    """(kind, name) -> document, for every document of every file the kustomization lists."""
    docs = [d for f in kustomization["resources"] for d in yaml.safe_load_all((K8S / f).read_text()) if d]
    by_name = {(d["kind"], d["metadata"]["name"]): d for d in docs}
    assert len(by_name) == len(docs), "two documents of the same kind and name"
    return by_name


def workloads(manifests):
    return {name: d for (kind, name), d in manifests.items() if kind in ("Deployment", "StatefulSet")}


def test_kustomization_lists_every_file(kustomization, manifests):
    files = {p.name for p in K8S.glob("*.y*ml")} - {"kustomization.yaml"}
    assert sorted(kustomization["resources"]) == sorted(files)
    assert ("Namespace", kustomization["namespace"]) in manifests


def test_every_container_runs_the_one_image(kustomization, manifests):
    # The same tag with `kubectl apply -k` (kustomization's images) and with plain `-f`.
    (image,) = kustomization["images"]
    for name, pod in pods(manifests).items():
        for c in pod["containers"]:
            assert c["image"] == f"{image['name']}:{image['newTag']}", name


def validate(doc: dict) -> None:
    """Strict schema check: unknown fields, wrong types, missing required fields, and (by
    the round trip) snake_case spellings that the models would otherwise accept."""
    model = models().get((doc.get("apiVersion"), doc.get("kind")))
    assert model, f"unexpected {doc.get('apiVersion')}/{doc.get('kind')}"
    assert model.model_validate(doc).model_dump(by_alias=True, exclude_unset=True) == doc


def test_every_manifest_matches_the_kubernetes_schema(manifests):
    for doc in manifests.values():
        validate(doc)


def test_the_validator_rejects_mistakes(manifests):
    actor = manifests[("StatefulSet", "actor")]
    container = actor["spec"]["template"]["spec"]["containers"][0]
    broken = [{**actor, "spec": {**actor["spec"], "replicas": "8"}},
              {**actor, "spec": {**actor["spec"], "replica": 8}}]
    for bad_container in ({**container, "resource": {}}, {**container, "liveness_probe": container["livenessProbe"]}):
        spec = {**actor["spec"]["template"]["spec"], "containers": [bad_container]}
        broken.append({**actor, "spec": {**actor["spec"], "template": {**actor["spec"]["template"], "spec": spec}}})
    for doc in broken:
        with pytest.raises((ValidationError, AssertionError)):  # a field / the round trip
            validate(doc)


def pods(manifests):
    return {name: w["spec"]["template"]["spec"] for name, w in workloads(manifests).items()}


def test_every_container_has_resources_probes_and_its_command(manifests, stages):
    assert set(pods(manifests)) == set(SERVICES)
    for name, pod in pods(manifests).items():
        assert pod["securityContext"]["runAsNonRoot"] is True
        assert pod["securityContext"]["runAsUser"] == image_uid(stages), f"{name}: not the image's user"
        for c in pod.get("initContainers", []) + pod["containers"]:
            for kind in ("requests", "limits"):
                assert {"cpu", "memory"} <= set(c["resources"][kind]), f"{name}/{c['name']}: {kind}"
        for c in pod["containers"]:  # an init container has no probes: it runs to its end
            assert c.get("livenessProbe") and c.get("readinessProbe"), f"{name}/{c['name']}: probes"
            assert "command" not in c, "args only: the image's ENTRYPOINT is tat"
            assert c["args"][0] == SERVICES[name]


def test_container_env_is_cli_flags_set_as_in_compose(manifests, services):
    settings = manifests[("ConfigMap", "tat-settings")]["data"]
    for name, pod in pods(manifests).items():
        assert not pod["containers"][0].get("envFrom"), "env by name: each container gets its own flags"
        env = {}
        for e in pod["containers"][0].get("env", []):
            if "fieldRef" in e.get("valueFrom", {}):  # the pod's own name: see test_actor_statefulset
                continue
            if e["name"] in CLUSTER_ONLY:  # TLS inside the cluster: test_the_pods_speak_tls_to_the_router
                continue
            ref = e.get("valueFrom", {}).get("configMapKeyRef")
            assert not ref or (ref["name"] == "tat-settings" and ref["key"] in settings), e
            env[e["name"]] = settings[ref["key"]] if ref else e["value"]
        assert set(env) <= allowed_env(SERVICES[name]), f"{name}: {set(env) - allowed_env(SERVICES[name])}"
        # The same settings as compose's defaults: one system, two ways to run it.
        compose = {k: v for k, v in services[name].get("environment", {}).items() if k not in CLUSTER_ONLY}
        assert env == compose, f"{name}: compose and k8s differ"


def test_actor_statefulset(manifests):
    """Each actor pod is actor-<ordinal>: its id (TAT_ID from its own name, which compose's
    replicas leave unset to claim one), the name of its password in the pool, and a spool
    claim of its own; the governing Service is headless."""
    actor = manifests[("StatefulSet", "actor")]
    assert actor["spec"]["replicas"] == 8
    assert actor["spec"]["podManagementPolicy"] == "Parallel"
    assert manifests[("Service", actor["spec"]["serviceName"])]["spec"]["clusterIP"] == "None"
    pod = actor["spec"]["template"]["spec"]
    assert "hostname" not in pod, "the id comes from the pod name; a fixed hostname collides"
    (container,) = pod["containers"]
    env = {e["name"]: e for e in container["env"]}
    assert env["TAT_ID"]["valueFrom"] == {"fieldRef": {"fieldPath": "metadata.name"}}
    spool = env["TAT_SPOOL"]["value"]
    claims = {t["metadata"]["name"] for t in actor["spec"]["volumeClaimTemplates"]}
    assert {m["mountPath"]: m["name"] for m in container["volumeMounts"]}[spool] in claims
    assert pod["securityContext"]["fsGroup"] == pod["securityContext"]["runAsGroup"]


def test_replay_is_a_statefulset_with_its_own_volume(manifests):
    replay = manifests[("StatefulSet", "replay")]
    claims = {t["metadata"]["name"] for t in replay["spec"]["volumeClaimTemplates"]}
    container = replay["spec"]["template"]["spec"]["containers"][0]
    store = next(e["value"] for e in container["env"] if e["name"] == "TAT_STORE")
    assert {m["mountPath"]: m["name"] for m in container["volumeMounts"]}[store] in claims
    assert manifests[("Service", replay["spec"]["serviceName"])]["spec"]["clusterIP"] == "None"


def test_learner_keeps_checkpoints_and_logs_on_a_claim(manifests):
    learner = manifests[("Deployment", "learner")]
    assert learner["spec"]["strategy"]["type"] == "Recreate"
    pod = learner["spec"]["template"]["spec"]
    claims = {v["name"] for v in pod["volumes"]
              if ("PersistentVolumeClaim", v.get("persistentVolumeClaim", {}).get("claimName")) in manifests}
    container = pod["containers"][0]
    mounts = {m["mountPath"]: m["name"] for m in container["volumeMounts"]}
    for var in ("TAT_CHECKPOINT_DIR", "TAT_LOG_DIR"):
        assert mounts[next(e["value"] for e in container["env"] if e["name"] == var)] in claims, var


def test_weights_are_signed_with_a_secret_whose_private_key_only_the_learner_mounts(manifests):
    """The Secret tat-weights (`tat keys init`, deploy/README.md "Signed weights"): the
    learner mounts its weights.key where TAT_SIGNING_KEY points, each consumer only its
    weights.pub where TAT_WEIGHTS_KEY points, and nothing else mounts it."""
    wants = {"learner": ("TAT_SIGNING_KEY", PRIVATE_FILE), "evaluator": ("TAT_WEIGHTS_KEY", PUBLIC_FILE),
             "actor": ("TAT_WEIGHTS_KEY", PUBLIC_FILE), "replay": ("TAT_WEIGHTS_KEY", PUBLIC_FILE)}
    for name, pod in pods(manifests).items():
        container = pod["containers"][0]
        secrets = {v["name"]: v["secret"] for v in pod.get("volumes", []) if "secret" in v}
        if name not in wants:
            assert all(s["secretName"] != "tat-weights" for s in secrets.values()), name
            continue
        var, item = wants[name]
        path = Path(next(e["value"] for e in container["env"] if e["name"] == var))
        mount = next(m for m in container["volumeMounts"] if m["mountPath"] == str(path.parent))
        secret = secrets[mount["name"]]
        assert mount["readOnly"] and secret["secretName"] == "tat-weights", name
        assert secret["items"] == [{"key": item, "path": path.name}], f"{name} mounts more than its key"


def service_target(manifests, service: str) -> tuple[str, int]:
    """(workload, container port) that `service` routes its first port to."""
    spec = manifests[("Service", service)]["spec"]
    for name, pod in pods(manifests).items():
        labels = workloads(manifests)[name]["spec"]["template"]["metadata"]["labels"]
        if spec["selector"].items() <= labels.items():
            ports = {p.get("name"): p["containerPort"] for p in pod["containers"][0].get("ports", [])}
            target = spec["ports"][0]["targetPort"]
            return name, ports[target] if isinstance(target, str) else target
    raise AssertionError(f"Service {service} selects no workload")


def test_services_reach_the_router_and_the_dashboard(manifests):
    assert service_target(manifests, "router") == ("router", 7447)
    assert service_target(manifests, "dashboard") == ("learner", 8080)
    assert manifests[("Deployment", "learner")]["spec"]["template"]["metadata"]["annotations"] == {
        "prometheus.io/scrape": "true", "prometheus.io/port": "8080", "prometheus.io/path": "/metrics"}
    settings = manifests[("ConfigMap", "tat-settings")]["data"]
    assert settings["TAT_CONNECT"] == f"tls/router:{manifests[('Service', 'router')]['spec']['ports'][0]['port']}"


def test_kustomize_build_is_valid(kustomization):
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl not installed: the built-in kustomize is not checked")
    proc = subprocess.run([kubectl, "kustomize", str(K8S)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for doc in yaml.safe_load_all(proc.stdout):
        validate(doc)
        if doc["kind"] != "Namespace":
            assert doc["metadata"]["namespace"] == kustomization["namespace"]


def test_every_workload_logs_in_with_its_role_and_only_the_runs_pods_reach_the_router(manifests):
    """Access control is on in the base (deploy/README.md, "Access control"): the router
    applies the ACL from the Secret tat-access, each other workload mounts only its role's
    secret where TAT_CREDENTIALS points, and a NetworkPolicy admits only the run's pods."""
    for name, command in SERVICES.items():
        pod = pods(manifests)[name]
        (container,) = pod["containers"]
        access = "credential" if name == "actor" else "access"
        volume = next(v for v in pod["volumes"] if v["name"] == access)
        volume = volume.get("secret", volume)
        items = {i["key"]: i["path"] for i in volume.get("items", [])}
        mount = next(m for m in container["volumeMounts"] if m["name"] == access)
        assert mount["readOnly"]
        if name == "router":
            assert volume["secretName"] == "tat-access"
            args = container["args"]
            files = AccessFiles(Path(args[args.index("--access") + 1]))
            assert mount["mountPath"] == str(files.directory)
            assert items == {f.name: f.name for f in (files.acl, files.users, files.router_certificate,
                                                     files.router_key)}
        elif name == "actor":  # its own password alone (test_an_actor_pod_takes_its_own_password_only)
            assert "secret" not in volume and volume["emptyDir"]["medium"] == "Memory"
            pool = next(e["value"] for e in container["env"] if e["name"] == "TAT_CREDENTIALS_POOL")
            assert mount["mountPath"] == pool
        else:
            assert volume["secretName"] == "tat-access"
            credentials = Path(next(e["value"] for e in container["env"] if e["name"] == "TAT_CREDENTIALS"))
            assert mount["mountPath"] == str(credentials.parent)
            assert items == {f"{SERVICE_ROLES[command]}.secret": credentials.name}, name
    policy = manifests[("NetworkPolicy", "router")]["spec"]
    router_labels = manifests[("Deployment", "router")]["spec"]["template"]["metadata"]["labels"]
    assert policy["podSelector"]["matchLabels"].items() <= router_labels.items()
    assert policy["policyTypes"] == ["Ingress"]
    (rule,) = policy["ingress"]
    (peer,) = rule["from"]
    assert set(peer) == {"podSelector"}  # pods of this namespace only, no ipBlock, no other namespace
    for name, pod in workloads(manifests).items():
        assert peer["podSelector"]["matchLabels"].items() <= pod["spec"]["template"]["metadata"]["labels"].items(), name


def test_the_pods_speak_tls_to_the_router(manifests):
    """The router listens on TLS only, with the certificate and key of tat-access; every other
    workload connects over tls/ to the router Service and checks its certificate with the CA of
    the ConfigMap tat-ca, mounted where TAT_TLS_CA points."""
    settings = manifests[("ConfigMap", "tat-settings")]["data"]
    router = pods(manifests)["router"]["containers"][0]
    args = router["args"]
    listens = [args[i + 1] for i, a in enumerate(args) if a == "--listen"]
    assert listens == ["tls/0.0.0.0:7447"]
    assert settings["TAT_CONNECT"] == "tls/router:7447"
    for name, pod in pods(manifests).items():
        if name == "router":
            continue
        (container,) = pod["containers"]
        env = {e["name"]: e for e in container["env"]}
        assert env["TAT_CONNECT"]["valueFrom"]["configMapKeyRef"]["key"] == "TAT_CONNECT", name
        ca = Path(env["TAT_TLS_CA"]["value"])
        mount = next(m for m in container["volumeMounts"] if m["mountPath"] == str(ca.parent))
        volume = next(v for v in pod["volumes"] if v["name"] == mount["name"])
        assert mount["readOnly"] and volume["configMap"]["name"] == "tat-ca", name


def test_k8s_secret_files_hold_what_the_manifests_mount(manifests, tmp_path):
    """`make k8s-secret-files` (what `make k8s-secrets` applies), rendered without a cluster:
    each Secret has every key a workload mounts from it, tat-access no actor's password and no
    private key but the learner's signing key in tat-weights, tat-actors one password per actor
    pod, each the one the router's dictionary has for it; a second run keeps the passwords and
    a larger K8S_ACTORS adds to them."""
    import base64

    if shutil.which("kubectl") is None:
        pytest.skip("kubectl not installed: `make k8s-secret-files` renders the Secrets with it")
    access, keys, out = tmp_path / "access", tmp_path / "keys", tmp_path / "secrets"

    def render(actors: int) -> dict[str, dict[str, str]]:
        subprocess.run(["make", "--no-print-directory", "-C", str(DEPLOY.parent), "k8s-secret-files",
                        f"K8S_ACCESS={access}", f"K8S_KEYS={keys}", f"K8S_SECRETS={out}", f"K8S_ACTORS={actors}"],
                       check=True, capture_output=True, timeout=120)
        docs = [yaml.safe_load(f.read_text()) for f in sorted(out.glob("tat-*.yaml"))]
        return {d["metadata"]["name"]: {k: base64.b64decode(v).decode() if d["kind"] == "Secret" else v
                                        for k, v in d["data"].items()} for d in docs}

    secrets = render(3)
    assert set(secrets) == {"tat-access", "tat-actors", "tat-weights", "tat-ca"}
    assert set(secrets["tat-ca"]) == {"ca.pem"} and "PRIVATE" not in secrets["tat-ca"]["ca.pem"]
    sans = verified_names(secrets["tat-ca"]["ca.pem"].encode(), secrets["tat-access"]["router.pem"].encode(), out)
    assert "DNS:router," in sans and "DNS:router.tat.svc.cluster.local" in sans, sans
    assert set(secrets["tat-actors"]) == {"actor-0.secret", "actor-1.secret", "actor-2.secret"}
    users = dict(line.split(":", 1) for line in secrets["tat-access"]["users"].split())
    for key, text in secrets["tat-actors"].items():
        user, _, password = text.strip().partition(":")
        assert key == f"{user}.secret" and users[user] == password
    assert "actor" not in users, "with a password per actor the shared actor role is gone"
    assert not any(k.startswith("actor") for k in secrets["tat-access"])
    assert [k for k in secrets["tat-access"] if k.endswith(".key")] == ["router.key"], "never ca.key"
    for name, pod in pods(manifests).items():
        for volume in (v["secret"] for v in pod.get("volumes", []) if "secret" in v):
            wanted = {i["key"] for i in volume.get("items", [])}
            assert wanted <= set(secrets[volume["secretName"]]), (
                f"{name}: {wanted - set(secrets[volume['secretName']])}")
        for volume in (v["configMap"] for v in pod.get("volumes", []) if "configMap" in v):
            assert volume["name"] in secrets, f"{name} mounts the ConfigMap {volume['name']}, which nothing makes"
    more = render(5)
    assert set(more["tat-actors"]) == {f"actor-{i}.secret" for i in range(5)}
    assert all(more["tat-actors"][k] == v for k, v in secrets["tat-actors"].items()), "--keep kept them"


def init_script(pod: dict) -> tuple[dict, str]:
    (init,) = pod["initContainers"]
    assert init["command"][:2] == ["sh", "-c"]
    return init, init["command"][2]


def test_an_actor_pod_takes_its_own_password_only(manifests, tmp_path):
    """The pool of every actor's password (the Secret tat-actors) is mounted by the actor pod's
    init container alone, which copies the pod's own password into memory, where the actor's
    container finds it; a pod with no password in the pool says so and fails (the kubelet
    retries it). The script is run here as written, on a pool folder of two passwords."""
    pod = pods(manifests)["actor"]
    init, script = init_script(pod)
    (actor,) = pod["containers"]
    volumes = {v["name"]: v for v in pod["volumes"]}
    init_mounts = {m["name"]: m["mountPath"] for m in init["volumeMounts"]}
    actor_mounts = {m["name"]: m["mountPath"] for m in actor["volumeMounts"]}
    pool = next(n for n in init_mounts if volumes[n].get("secret", {}).get("secretName") == "tat-actors")
    own = next(n for n in init_mounts if n != pool)
    assert pool not in actor_mounts, "the actor's container never mounts the pool"
    assert all(volumes.get(n, {}).get("secret", {}).get("secretName") != "tat-actors" for n in actor_mounts)
    assert volumes[own]["emptyDir"]["medium"] == "Memory" and actor_mounts[own] == init_mounts[own]
    env = {e["name"]: e for e in init["env"]}
    assert env["TAT_ID"]["valueFrom"]["fieldRef"]["fieldPath"] == "metadata.name"
    assert "$(" not in script, "Kubernetes would expand $(NAME) in a command"
    folder, into = tmp_path / "pool", tmp_path / "own"
    folder.mkdir()
    into.mkdir()
    for i in range(2):
        (folder / f"actor-{i}.secret").write_text(f"actor-{i}:pw{i}\n")
    local = script.replace(init_mounts[pool], str(folder)).replace(init_mounts[own], str(into))

    def run(pod_name: str) -> subprocess.CompletedProcess:
        return subprocess.run(["sh", "-c", local], env={"TAT_ID": pod_name, "PATH": "/usr/bin:/bin"},
                              capture_output=True, text=True, timeout=10)

    taken = run("actor-1")
    assert taken.returncode == 0, taken.stderr
    assert [p.name for p in into.iterdir()] == ["actor-1.secret"]
    assert (into / "actor-1.secret").read_text() == "actor-1:pw1\n"
    beyond = run("actor-2")
    assert beyond.returncode == 1 and "pod actor-2 has no password in the Secret tat-actors" in beyond.stderr


def test_the_credentials_job_makes_what_the_pods_mount_and_may_touch_nothing_else(manifests):
    """The Job `credentials` (`tat access cluster`) makes, in the cluster, the four objects the
    workloads mount; its Role grants the few verbs it uses on those names alone; it is the one
    pod with a service account token; the router certificate is for the router Service's
    names; there are passwords for at least the actor StatefulSet's replicas."""
    from tat.cluster_secrets import OBJECTS

    job = manifests[("Job", "credentials")]["spec"]["template"]["spec"]
    (container,) = job["containers"]
    args = container["args"]
    assert args[:2] == ["access", "cluster"]
    hosts = args[args.index("--tls-host") + 1].split(",")
    service = manifests[("Service", "router")]["metadata"]["name"]
    namespace = "tat"
    assert hosts == [service, f"{service}.{namespace}", f"{service}.{namespace}.svc",
                     f"{service}.{namespace}.svc.cluster.local"]
    assert int(args[args.index("--actors") + 1]) >= manifests[("StatefulSet", "actor")]["spec"]["replicas"]
    assert job["automountServiceAccountToken"] is True and job["serviceAccountName"] == "credentials"
    assert job["securityContext"]["runAsNonRoot"] is True
    work = next(v for v in job["volumes"] if v["name"] == "work")
    assert work["emptyDir"]["medium"] == "Memory"
    tmpdir = next(e["value"] for e in container["env"] if e["name"] == "TMPDIR")
    assert {"name": "work", "mountPath": tmpdir} in container["volumeMounts"]
    for name, pod in pods(manifests).items():
        assert pod["automountServiceAccountToken"] is False, name
    assert manifests[("ServiceAccount", "credentials")]["automountServiceAccountToken"] is False
    binding = manifests[("RoleBinding", "credentials")]
    assert binding["roleRef"] == {"apiGroup": "rbac.authorization.k8s.io", "kind": "Role", "name": "credentials"}
    assert binding["subjects"] == [{"kind": "ServiceAccount", "name": "credentials"}]
    granted: dict[tuple[str, str], set[str]] = {}
    for rule in manifests[("Role", "credentials")]["rules"]:
        assert rule["apiGroups"] == [""]
        for resource in rule["resources"]:
            for name in rule.get("resourceNames", ["*"]):
                granted.setdefault((resource, name), set()).update(rule["verbs"])
    wanted = {(o.kind, o.name): {"get", "delete"} for o in OBJECTS}
    assert {k: v for k, v in granted.items() if k[1] != "*"} == wanted
    assert {k: v for k, v in granted.items() if k[1] == "*"} == {("secrets", "*"): {"create"},
                                                                 ("configmaps", "*"): {"create"}}
    mounted = {v["secret"]["secretName"] for p in pods(manifests).values() for v in p["volumes"] if "secret" in v}
    mounted |= {v["configMap"]["name"] for p in pods(manifests).values() for v in p["volumes"] if "configMap" in v}
    assert mounted - {"tat-settings"} == {o.name for o in OBJECTS}


def test_the_makefile_and_the_job_put_the_same_files_into_tat_access():
    from tat.cluster_secrets import ACCESS_KEYS

    makefile = (DEPLOY.parent / "Makefile").read_text()
    line = next(l for l in makefile.splitlines() if l.startswith("ACCESS_FILES :="))
    assert tuple(line.split(":=", 1)[1].split()) == ACCESS_KEYS
