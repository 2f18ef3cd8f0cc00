"""Receiving weights: the newest version the learner has published, and a model to hold it.

Actors and the evaluator both start by asking `weights/latest` (the learner answers with
its newest snapshot) and then listen on `weights` for every new version. `WeightsFeed`
keeps only the newest version not yet taken, so a slow consumer skips versions instead
of queueing them. Given the learner's public key (`tat.bus.signing.Verifier`, `--weights-key`),
it refuses every snapshot the learner did not sign before the snapshot counts for anything.
`Networks` finds the architecture of received weights by their fingerprint among the known
presets (`tat.net.network.PRESETS`), so receivers need no flag that could disagree with the
learner's."""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from tat.bus.schemas import SchemaError, Weights, decode
from tat.bus.session import BusError, Keys, payload_of, query
from tat.net.architecture import ENGINES

if TYPE_CHECKING:
    import zenoh

    from tat.bus.signing import Verifier
    from tat.net.lite import Engine
    from tat.net.network import Inference

log = logging.getLogger(__name__)


FOLLOW_TIMEOUT_S = 300.0
"""A feed switches to another learner identity only after the one it follows has published
nothing (not even `weights/latest` answers) for this long."""


class WeightsFeed:
    """The newest weights seen on the bus and not taken yet (thread-safe)."""

    def __init__(self, session: zenoh.Session, keys: Keys,
                 accept: Callable[[Weights], bool] = lambda w: True, query_timeout: float = 5.0,
                 follow_timeout_s: float = FOLLOW_TIMEOUT_S, clock: Callable[[], float] = time.monotonic,
                 verifier: Verifier | None = None) -> None:
        self.session, self.keys, self.accept = session, keys, accept
        self.verifier = verifier
        """The learner's public key: weights it did not sign are refused. None: every snapshot
        is taken unverified (said once, here)."""
        if verifier is None:
            log.warning("weights on %s are not verified (no --weights-key): whoever can publish there is "
                        "followed", keys.weights)
        else:
            log.info("weights on %s are checked with the learner's public key %s", keys.weights, verifier.path)
        self.query_timeout = query_timeout
        self.newest_seen = -1
        self.learner: str | None = None
        """The learner identity this feed follows: the first one it saw (see `offer`)."""
        self.follow_timeout_s, self.clock = follow_timeout_s, clock
        self._followed_at = clock()
        self.refused: dict[str, int] = {}
        """Snapshots refused per other learner identity."""
        self.invalid: dict[str, int] = {}
        """Weights refused by reason: a SchemaError's for payloads that were no valid Weights,
        "signature" for valid ones the learner did not sign (with a verifier), and what the
        consumer refuses after taking them (`reject`, e.g. "fingerprint")."""
        self._lock = threading.Lock()
        self._pending: Weights | None = None
        self._taken = -1
        self._taken_before = -1
        self._subscriber = session.declare_subscriber(keys.weights, self._on_sample)

    def offer(self, weights: Weights) -> None:
        """Keep `weights` if it comes from the learner this feed follows, is acceptable and
        is newer than anything kept or taken. Versions only count within one learner identity:
        another learner's (a second learner started on the run by mistake, a forgery) are
        refused rather than let one large number capture the feed for good, until the
        followed learner has been silent for `follow_timeout_s` (then the feed follows the
        one that publishes). Without access control on the bus, whoever publishes first is
        followed: turn it on where others can reach the router. With a verifier, only weights
        the learner signed get that far: an unsigned or forged one is refused first (counted
        under "signature"), so no version number or identity it claims is believed."""
        if self.verifier is not None and not self.verifier.verify(weights):
            self.reject(weights, "signature", f"unsigned or not signed by the key in {self.verifier.path} "
                                              f"(claims learner {weights.learner})")
            return
        with self._lock:
            now = self.clock()
            if self.learner is not None and weights.learner != self.learner \
                    and now - self._followed_at > self.follow_timeout_s:
                # The followed learner has been silent for long (its checkpoints lost, a new
                # learner for the run): follow the one that publishes, numbering afresh.
                log.warning("learner %s silent for %.0f s: following learner %s from its v%d on", self.learner,
                            now - self._followed_at, weights.learner, weights.version)
                self.learner, self._taken, self._pending = None, -1, None
            if self.learner is None:
                self.learner = weights.learner
            elif weights.learner != self.learner:
                self.refused[weights.learner] = self.refused.get(weights.learner, 0) + 1
                if self.refused[weights.learner] == 1:
                    log.warning("refused weights v%d from learner %s: this process follows learner %s",
                                weights.version, weights.learner, self.learner)
                return
            self._followed_at = now
            self.newest_seen = max(self.newest_seen, weights.version)
            if weights.version <= self._taken or not self.accept(weights):
                return
            if self._pending is None or weights.version > self._pending.version:
                self._pending = weights

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self.offer(decode(payload_of(sample), Weights))
        except SchemaError as exc:
            self._count(exc.reason, f"invalid weights on {sample.key_expr}: {exc}")

    def ask_latest(self) -> None:
        """Query the learner's newest snapshot (nothing happens while there is none)."""
        try:
            self.offer(decode(query(self.session, self.keys.weights_latest, b"", self.query_timeout), Weights))
        except BusError:
            pass  # no learner yet, or nothing published: the caller keeps waiting
        except SchemaError as exc:
            self._count(exc.reason, f"invalid weights from {self.keys.weights_latest}: {exc}")

    def reject(self, weights: Weights, reason: str, why: str) -> None:
        """Refuse `weights` for `reason` (the feed's own, or a consumer's that cannot use a
        snapshot it took: "fingerprint"): counted in `invalid`, the first of each reason logged.
        A refused snapshot that was taken no longer counts as taken, so that an unusable one of
        a huge version does not shut out the real versions after it."""
        with self._lock:
            if weights.version == self._taken:
                self._taken = self._taken_before
        self._count(reason, f"refused weights v{weights.version}: {why}")

    def _count(self, reason: str, text: str) -> None:
        """One more refusal for `reason`; logged the first time (a flood stays one line, the
        count goes on in the consumer's metrics)."""
        with self._lock:
            self.invalid[reason] = self.invalid.get(reason, 0) + 1
            first = self.invalid[reason] == 1
        if first:
            log.warning("%s (further refusals for %r are counted, not logged)", text, reason)

    def take(self) -> Weights | None:
        """The newest weights not taken yet, or None."""
        with self._lock:
            weights, self._pending = self._pending, None
            if weights is not None:
                self._taken_before, self._taken = self._taken, weights.version
            return weights

    def close(self) -> None:
        self._subscriber.undeclare()


class Networks:
    """One model per known architecture (preset × head), found by the weights' fingerprint.
    `load` gives TensorFlow's engine over it; `serve` the inference engine `engine` ("tf" or
    "tflite": `tat.net.lite`). An engine that cannot run here, or cannot reproduce a version's
    outputs within `tat.net.lite.TOLERANCE`, gives way to TensorFlow's for that architecture,
    saying why in the log."""

    def __init__(self, presets: tuple[str, ...] | None = None, heads: tuple[str, ...] = ("policy_value", "q"),
                 engine: str = "tf", threads: int = 1) -> None:
        from tat.net.network import PRESETS
        if engine not in ENGINES:
            raise ValueError(f"inference engine must be one of {', '.join(ENGINES)}, not {engine!r}")
        self.presets = tuple(PRESETS) if presets is None else presets
        self.heads = heads
        self.engine = engine
        self.threads = threads
        """The engine's threads (0: one per core); TensorFlow's are set process-wide instead."""
        self.load_s = 0.0
        """Seconds the last `serve` took (the weights into the model, and into the engine's copy)."""
        self._known: dict[str, tuple[str, Inference]] | None = None
        self._engines: dict[str, Engine] = {}

    def _build(self) -> dict[str, tuple[str, Inference]]:
        from tat.net.network import Inference, build_model, model_fingerprint, preset
        known = {}
        for name in self.presets:
            for head in self.heads:
                config = preset(name, head)
                model = build_model(config)
                known[model_fingerprint(model, config)] = (f"{name}/{head}", Inference(model, config))
        return known

    def load(self, weights: Weights) -> tuple[str, Inference]:
        """(architecture name, TensorFlow's engine holding `weights`); WeightsMismatch if unknown."""
        from tat.net.network import Weights as NetWeights
        from tat.net.network import WeightsMismatch, set_weights
        if self._known is None:
            self._known = self._build()
        found = self._known.get(weights.fingerprint)
        if found is None:
            raise WeightsMismatch(f"weights v{weights.version} have fingerprint {weights.fingerprint}, which is "
                                  f"none of the presets {self.presets} with heads {self.heads}")
        name, inference = found
        set_weights(inference.model, inference.config, NetWeights(weights.version, weights.fingerprint, weights.arrays))
        return name, inference

    def serve(self, weights: Weights) -> tuple[str, Engine]:
        """`load`, then (architecture name, the engine `self.engine` holding `weights`);
        `load_s` says how long both took."""
        began = time.perf_counter()
        name, inference = self.load(weights)
        served = self._serve(weights.fingerprint, name, inference)
        self.load_s = time.perf_counter() - began
        return name, served

    def _serve(self, fingerprint: str, name: str, inference: Inference) -> Engine:
        """The engine of `fingerprint`'s model, holding the weights just set on the model."""
        if self.engine == "tf":
            return inference
        from tat.net.lite import EngineMismatch, EngineUnavailable, LiteInference
        lite = self._engines.get(fingerprint)
        try:
            if lite is None:
                lite = self._engines[fingerprint] = LiteInference(inference.model, inference.config, self.threads)
            elif isinstance(lite, LiteInference):
                lite.refresh()
        except (EngineUnavailable, EngineMismatch) as exc:
            log.error("the %s inference engine cannot serve %s (%s): TensorFlow's serves it from now on",
                      self.engine, name, exc)
            lite = self._engines[fingerprint] = inference
        return lite
