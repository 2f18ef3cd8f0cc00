"""The learner's GPU deployment, checked without a GPU, a Docker engine or a cluster: the compose
override deploy/compose.gpu.yml (merged by docker-compose's `config` where it is installed,
else by reading both files), the kustomize overlay deploy/k8s-gpu (rendered by `kubectl
kustomize` where it is installed, else read from its patch), the Dockerfile's TF_VARIANT and
the GPU lock. That the image builds and the learner trains on a real GPU is not checked here:
deploy/README.md, "A learner on a GPU"."""
from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib

import pytest
import yaml

from support.deploy import COMPOSE, DEPLOY, REPO, allowed_env, build_parser, defaults, instructions, load_compose
from tat.learner.device import Gpu, decide
from tat.learner.main import config_from_args

OVERRIDE = DEPLOY / "compose.gpu.yml"
OVERLAY = DEPLOY / "k8s-gpu"
GPU_LOCK = REPO / "requirements-gpu.lock"
DEVICE_ENV = {"TAT_ACCELERATOR": "gpu", "TAT_MIXED_PRECISION": "auto", "TAT_XLA": "auto", "TAT_BATCH_SIZE": "auto"}
"""What both deployments set on the learner: a GPU required, the rest resolved on it."""


def env_of(container: dict) -> dict[str, str]:
    return {e["name"]: e.get("value") for e in container.get("env", [])}


def check_gpu_learner(image: str, env: dict[str, str], monkeypatch: pytest.MonkeyPatch) -> None:
    """The GPU image, and an environment that `tat learner` reads as a GPU required, which
    resolves on a tensor-core GPU to mixed precision, XLA and a batch of 512."""
    assert image.endswith("-gpu"), image
    assert {k: env.get(k) for k in DEVICE_ENV} == DEVICE_ENV
    for key in [k for k in os.environ if k.startswith("TAT_")]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        if value is not None:
            monkeypatch.setenv(key, str(value))
    config = config_from_args(build_parser().parse_args(["learner"]))
    assert (config.accelerator, config.mixed_precision, config.xla, config.batch_size) == ("gpu", "auto", "auto", None)
    device = decide(config.accelerator, config.mixed_precision, config.xla, config.batch_size,
                    [Gpu("/physical_device:GPU:0", "NVIDIA T4", (7, 5))])
    assert (device.kind, device.dtype_policy, device.xla, device.batch_size) == ("gpu", "mixed_float16", True, 512)


# === compose =============================================================================

def merged_by_hand() -> dict:
    """docker-compose.yml with the override laid over it as compose merges them: mappings
    merge key by key, the rest is replaced (enough for what the override holds)."""
    def merge(base, over):
        if isinstance(base, dict) and isinstance(over, dict):
            return {**base, **{k: merge(base.get(k), v) for k, v in over.items()}}
        return over
    return merge(load_compose(), defaults(yaml.safe_load(OVERRIDE.read_text())))


def compose_config(*files) -> dict:
    """`docker-compose -f ... config`: the files merged and normalised by compose itself."""
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("docker-compose not installed: merged by hand only")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TAT_", "COMPOSE_", "DOCKER_"))}
    proc = subprocess.run([binary, *[a for f in files for a in ("-f", str(f))], "config"], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return yaml.safe_load(proc.stdout)


@pytest.mark.parametrize("merge", ["by hand", "docker-compose"])
def test_the_override_gives_the_learner_a_gpu_and_the_gpu_image(merge: str, monkeypatch) -> None:
    if merge == "by hand":
        base, merged = load_compose(), merged_by_hand()
    else:
        base, merged = compose_config(COMPOSE), compose_config(COMPOSE, OVERRIDE)
    base, services = base["services"], merged["services"]
    learner = services["learner"]
    assert learner["deploy"]["resources"]["reservations"]["devices"] == [
        {"driver": "nvidia", "count": 1, "capabilities": ["gpu"]}]
    assert learner["build"]["args"] == {"TF_VARIANT": "gpu"}
    assert learner["build"]["dockerfile"] == "deploy/Dockerfile"
    assert learner["build"]["context"] in (".", str(REPO))  # the repository, as for the base's services
    check_gpu_learner(learner["image"], learner["environment"], monkeypatch)
    assert set(learner["environment"]) <= allowed_env("learner")
    for key in ("command", "healthcheck", "depends_on", "ports"):  # the rest of the learner is the base's
        assert learner[key] == base["learner"][key], key
    assert sorted(learner["volumes"]) == sorted(base["learner"]["volumes"])  # compose may reorder a merge's
    assert {k: v for k, v in learner["environment"].items() if k not in DEVICE_ENV} == base["learner"]["environment"]
    for name in set(services) - {"learner"}:  # only the learner changes
        assert services[name]["image"] == base[name]["image"] and "deploy" not in services[name], name


def test_the_override_touches_only_the_learner() -> None:
    override = yaml.safe_load(OVERRIDE.read_text())
    assert set(override) == {"services"} and set(override["services"]) == {"learner"}


# === Kubernetes ==========================================================================

def overlay() -> dict:
    return yaml.safe_load((OVERLAY / "kustomization.yaml").read_text())


def test_the_overlay_is_the_base_with_one_patch_on_the_learner(monkeypatch) -> None:
    k = overlay()
    assert k["resources"] == ["../k8s"]
    (patch,) = k["patches"]
    doc = yaml.safe_load((OVERLAY / patch["path"]).read_text())
    assert (doc["kind"], doc["metadata"]["name"]) == ("Deployment", "learner")
    base = next(d for d in yaml.safe_load_all((DEPLOY / "k8s" / "learner.yaml").read_text())
                if d and d["kind"] == "Deployment")
    (container,) = doc["spec"]["template"]["spec"]["containers"]
    assert container["name"] == base["spec"]["template"]["spec"]["containers"][0]["name"]  # the patch lands
    assert container["resources"]["limits"] == {"nvidia.com/gpu": "1"}
    (image,) = k["images"]
    assert container["image"] == image["name"]  # the overlay's images entry gives its registry and tag
    check_gpu_learner(f"{image['newName']}:{image['newTag']}", env_of(container), monkeypatch)


def test_kustomize_renders_the_learner_on_a_gpu_and_the_rest_as_the_base(monkeypatch) -> None:
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        pytest.skip("kubectl not installed: the overlay is checked from its patch only")
    docs = {}
    for path in (OVERLAY, DEPLOY / "k8s"):
        proc = subprocess.run([kubectl, "kustomize", str(path)], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        docs[path.name] = {(d["kind"], d["metadata"]["name"]): d for d in yaml.safe_load_all(proc.stdout) if d}
    gpu, base = docs["k8s-gpu"], docs["k8s"]
    assert set(gpu) == set(base)
    learner = gpu[("Deployment", "learner")]
    pod = learner["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == "1"
    (base_container,) = base[("Deployment", "learner")]["spec"]["template"]["spec"]["containers"]
    for kind in ("requests", "limits"):  # the base's CPU and memory stay
        assert {k: v for k, v in container["resources"][kind].items() if k != "nvidia.com/gpu"} == \
            base_container["resources"][kind]
    check_gpu_learner(container["image"], env_of(container), monkeypatch)
    assert {k: v for k, v in env_of(container).items() if k not in DEVICE_ENV} == env_of(base_container)
    assert learner["metadata"]["namespace"] == "tat"
    assert {t["key"] for t in pod["tolerations"]} == {"nvidia.com/gpu"}
    for key, doc in gpu.items():
        if key != ("Deployment", "learner"):
            assert doc == base[key], key
    from kubernetes import client  # strictly, as tests/test_deploy_k8s.py checks the base's manifests

    assert client.V1Deployment.model_validate(learner).model_dump(by_alias=True, exclude_unset=True) == learner


# === the image ===========================================================================

def test_the_dockerfile_builds_the_cpu_image_by_default_and_the_gpu_one_when_asked() -> None:
    steps = instructions(DEPLOY / "Dockerfile")
    assert ("ARG", "TF_VARIANT=cpu") in steps
    run = next(rest for ins, rest in steps if ins == "RUN" and "TF_VARIANT" in rest)
    cpu = re.search(r"\bcpu\)\s*;;", run)
    assert cpu, "TF_VARIANT=cpu installs nothing more"
    assert "pip uninstall --yes tensorflow-cpu" in run
    assert "pip install --require-hashes -r requirements-gpu.lock" in run
    assert re.search(r"\*\)\s*echo .*exit 1", run), "an unknown variant fails the build"
    copied = [rest for ins, rest in steps if ins == "COPY"]
    assert "requirements-gpu.lock ./" in copied
    ignored = {line.strip() for line in (REPO / ".dockerignore").read_text().splitlines()}
    assert "requirements-gpu.lock" not in ignored


def lock_pins(path) -> dict[str, str]:
    return dict(re.findall(r"^([A-Za-z0-9_.\-]+)==(\S+)", path.read_text(), re.M))


def test_the_gpu_lock_is_the_cpu_trees_tensorflow_with_cuda_hashed() -> None:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (tf_pin,) = [d for d in deps if d.startswith("tensorflow-cpu==")]
    gpu, cpu = lock_pins(GPU_LOCK), lock_pins(REPO / "requirements.lock")
    assert gpu["tensorflow"] == tf_pin.split("==")[1] == cpu["tensorflow-cpu"]
    assert any(name.startswith("nvidia-cudnn") for name in gpu), "the CUDA libraries come as wheels"
    assert {k: v for k, v in gpu.items() if k in cpu and cpu[k] != v} == {}, "one version of each shared package"
    blocks = [b for b in re.split(r"\n(?=\S)", GPU_LOCK.read_text().strip()) if "==" in b]
    assert len(blocks) == len(gpu) and all("--hash=sha256:" in b for b in blocks), "pip --require-hashes needs them"
    (wanted,) = [line for line in (DEPLOY / "requirements-gpu.in").read_text().splitlines()
                 if line and not line.startswith("#")]
    assert wanted == f"tensorflow[and-cuda]=={gpu['tensorflow']}"
