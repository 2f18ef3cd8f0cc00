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
from tat.bus.access import SERVICE_ROLES, AccessFiles
from tat.bus.signing import PRIVATE_FILE, PUBLIC_FILE

K8S = DEPLOY / "k8s"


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
            ("networking.k8s.io/v1", "NetworkPolicy"): client.V1NetworkPolicy}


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
    actor = manifests[("Deployment", "actor")]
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
            assert c.get("livenessProbe") and c.get("readinessProbe"), f"{name}/{c['name']}: probes"
            assert "command" not in c, "args only: the image's ENTRYPOINT is tat"
            assert c["args"][0] == SERVICES[name]


def test_container_env_is_cli_flags_set_as_in_compose(manifests, services):
    settings = manifests[("ConfigMap", "tat-settings")]["data"]
    for name, pod in pods(manifests).items():
        assert not pod["containers"][0].get("envFrom"), "env by name: each container gets its own flags"
        env = {}
        for e in pod["containers"][0].get("env", []):
            ref = e.get("valueFrom", {}).get("configMapKeyRef")
            assert not ref or (ref["name"] == "tat-settings" and ref["key"] in settings), e
            env[e["name"]] = settings[ref["key"]] if ref else e["value"]
        assert set(env) <= allowed_env(SERVICES[name]), f"{name}: {set(env) - allowed_env(SERVICES[name])}"
        # The same settings as compose's defaults: one system, two ways to run it.
        assert env == services[name].get("environment", {}), f"{name}: compose and k8s differ"


def test_actor_deployment(manifests):
    actor = manifests[("Deployment", "actor")]
    assert actor["spec"]["replicas"] == 8
    pod = actor["spec"]["template"]["spec"]
    assert "hostname" not in pod, "the id comes from the pod name; a fixed hostname collides"
    assert "TAT_ID" not in {e["name"] for e in pod["containers"][0].get("env", [])}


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
    settings = manifests[("ConfigMap", "tat-settings")]["data"]
    assert settings["TAT_CONNECT"] == f"tcp/router:{manifests[('Service', 'router')]['spec']['ports'][0]['port']}"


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
        volume = next(v for v in pod["volumes"] if v["name"] == "access")["secret"]
        assert volume["secretName"] == "tat-access"
        items = {i["key"]: i["path"] for i in volume["items"]}
        mount = next(m for m in container["volumeMounts"] if m["name"] == "access")
        assert mount["readOnly"]
        if name == "router":
            args = container["args"]
            files = AccessFiles(Path(args[args.index("--access") + 1]))
            assert mount["mountPath"] == str(files.directory)
            assert items == {files.acl.name: files.acl.name, files.users.name: files.users.name}
        else:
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
