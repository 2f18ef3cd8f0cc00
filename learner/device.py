"""Where the learner trains: the device, its precision, whether XLA compiles the step, and the
batch size that fits it, decided once at start from LearnerConfig's `accelerator`,
`mixed_precision`, `xla` and `batch_size` and from the GPUs TensorFlow sees.

    accelerator      auto: the first visible GPU, else the CPU; gpu: a GPU or a DeviceError;
                     cpu: the CPU, the GPUs hidden from TensorFlow
    mixed_precision  auto: on for a GPU of compute capability >= 7.0 (tensor cores), off on a
                     CPU (float16 there is emulated, slower than float32)
    xla              auto: on for a GPU, off on a CPU (measured slower here: deploy/README.md)
    batch_size       None: 32 on a CPU (§8.1), 512 on a GPU (a step of 32 leaves a GPU idle)

`decide` is the rule alone, on a list of `Gpu` descriptions, so the tests can check the GPU
branch on a machine without one; `choose` asks TensorFlow and applies the decision. Nothing
here imports TensorFlow at module level: LearnerConfig validates its settings with it.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

ACCELERATORS = ("auto", "cpu", "gpu")
SWITCHES = ("auto", "on", "off")
BATCH_SIZES = {"cpu": 32, "gpu": 512}
"""The batch size when none is set: §8.1's 32 on a CPU; on a GPU 512, within the 256-1,024
where a ResNet-20 step on 13x13 inputs stops being bound by the kernels' launch overhead."""
TENSOR_CORES = (7, 0)
"""Compute capability from which float16 matrix units make mixed precision pay (Volta on)."""
MIXED_POLICY = "mixed_float16"
"""The Keras dtype policy of mixed precision: float16 compute, float32 variables."""


class DeviceError(ValueError):
    """A device setting this machine cannot honour (e.g. a GPU asked for, none visible)."""


@dataclass(frozen=True)
class Gpu:
    """A GPU as TensorFlow describes it."""

    name: str
    """TensorFlow's physical device name, e.g. /physical_device:GPU:0."""
    model: str = ""
    """The device's own name (e.g. NVIDIA A100-SXM4-40GB), empty when TensorFlow gives none."""
    capability: tuple[int, int] | None = None
    """CUDA compute capability (major, minor); None when unknown (e.g. ROCm)."""


@dataclass(frozen=True)
class Device:
    """What the learner trains with: the result of `decide`."""

    kind: str
    """cpu or gpu."""
    description: str
    """For the log: the GPU's model and capability, or "CPU"."""
    mixed_precision: bool
    """float16 compute with float32 variables and a scaled loss."""
    xla: bool
    """The training step is compiled with jit_compile=True."""
    batch_size: int
    """Positions (or transitions) per gradient step."""

    @property
    def dtype_policy(self) -> str:
        """The Keras dtype policy of the trained models' body."""
        return MIXED_POLICY if self.mixed_precision else "float32"

    @property
    def xla_batch(self) -> int | None:
        """The batch size whose steps XLA compiles (`tat.learner.training.Step`), or None."""
        return self.batch_size if self.xla else None

    def describe(self) -> str:
        """One line, e.g. "GPU NVIDIA T4 (compute 7.5), mixed_float16, XLA, batch 512"."""
        xla = "XLA" if self.xla else "no XLA"
        return f"{self.description}, {self.dtype_policy}, {xla}, batch {self.batch_size}"

    def as_dict(self) -> dict:
        return {"kind": self.kind, "description": self.description, "dtype_policy": self.dtype_policy,
                "xla": self.xla, "batch_size": self.batch_size}


def check_settings(accelerator: str, mixed_precision: str, xla: str) -> None:
    """ValueError unless each setting is one of its words."""
    for name, value, words in (("accelerator", accelerator, ACCELERATORS),
                               ("mixed_precision", mixed_precision, SWITCHES), ("xla", xla, SWITCHES)):
        if value not in words:
            raise ValueError(f"{name} must be one of {', '.join(words)}, not {value!r}")


def decide(accelerator: str, mixed_precision: str, xla: str, batch_size: int | None,
           gpus: Sequence[Gpu]) -> Device:
    """The device of these settings on a machine with `gpus` visible (DeviceError if
    accelerator is gpu and there is none). A setting of on or off is obeyed as it is, also
    where it is slower (mixed precision on a CPU), so that it can be measured."""
    check_settings(accelerator, mixed_precision, xla)
    if accelerator == "gpu" and not gpus:
        raise DeviceError("--accelerator gpu, but TensorFlow sees no GPU (no device, no driver, or a CPU-only "
                          "tensorflow: build the image with TF_VARIANT=gpu); use --accelerator auto or cpu")
    gpu = gpus[0] if gpus and accelerator != "cpu" else None
    kind = "cpu" if gpu is None else "gpu"
    tensor_cores = gpu is not None and gpu.capability is not None and gpu.capability >= TENSOR_CORES
    return Device(kind=kind, description="CPU" if gpu is None else describe_gpu(gpu),
                  mixed_precision=tensor_cores if mixed_precision == "auto" else mixed_precision == "on",
                  xla=(kind == "gpu") if xla == "auto" else xla == "on",
                  batch_size=BATCH_SIZES[kind] if batch_size is None else batch_size)


def describe_gpu(gpu: Gpu) -> str:
    capability = "" if gpu.capability is None else f"compute {gpu.capability[0]}.{gpu.capability[1]}"
    details = ", ".join(d for d in (gpu.model, capability) if d)
    return f"GPU {gpu.name.rsplit(':', 1)[-1]}" + (f" ({details})" if details else "")


# === TensorFlow =====================================================================

def visible_gpus() -> list[Gpu]:
    """The GPUs TensorFlow sees, with what it says about them."""
    import tensorflow as tf

    out = []
    for physical in tf.config.list_physical_devices("GPU"):
        try:
            details = tf.config.experimental.get_device_details(physical)
        except (ValueError, RuntimeError):  # a device it cannot describe still trains
            details = {}
        capability = details.get("compute_capability")
        out.append(Gpu(physical.name, str(details.get("device_name", "")),
                       (int(capability[0]), int(capability[1])) if capability else None))
    return out


def apply(device: Device) -> None:
    """Make TensorFlow place the training where `device` says: hide the GPUs for a CPU
    device; on a GPU, let memory grow as needed (by default TensorFlow takes all of it at the
    first op; a ResNet-20 step at batch 1,024 needs a small part). Call before any op has run."""
    import tensorflow as tf

    gpus = tf.config.list_physical_devices("GPU")
    try:
        if device.kind == "cpu":
            if gpus:
                tf.config.set_visible_devices([], "GPU")
        else:
            for gpu in gpus:
                tf.config.experimental.set_memory_growth(gpu, True)
    except RuntimeError as exc:  # TensorFlow already initialised its devices (another model ran first)
        if device.kind == "cpu" and gpus:
            raise DeviceError(f"cannot hide the GPU from TensorFlow any more: {exc}") from None


def choose(accelerator: str = "auto", mixed_precision: str = "auto", xla: str = "auto",
           batch_size: int | None = None) -> Device:
    """The device of these settings on this machine, applied (`apply`); DeviceError if it
    cannot be had."""
    device = decide(accelerator, mixed_precision, xla, batch_size, visible_gpus())
    apply(device)
    return device
