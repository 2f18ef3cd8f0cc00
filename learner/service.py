"""The learner service: replay data in, trained and versioned weights out.

One thread owns the networks: it runs the schedule (`tat.learner.schedule`) step by step,
publishes a new `Weights` version after every update (BLOCK, on tat/<run>/weights) and
keeps the newest payload for the `weights/latest` queryable, which zenoh answers from its
own thread. Version 0 (the random initialisation) or, after a restart, the checkpoint's
version is published at start, so actors can begin at once. Every snapshot is signed
(`tat.bus.signing`) with --signing-key, or else with the key pair the learner keeps in its
checkpoint directory, so that consumers given the public key take no weights but these.

With `config.dashboard`, the dashboard (`tat.dashboard.server`) serves the run's web page
and JSON API from threads of its own, reading `summary`; it never blocks the loop. With a
`config.log_dir` too, `tat.learner.summary.TrainingTimeCurves` writes what the dashboard
collects (evaluations, self-play returns, the actors' search) to TensorBoard from a thread
of its own.

Checkpoints are written every `checkpoint_every` seconds (or after every update when it is
0) and once more when `stop` is set (SIGTERM); a start resumes from the newest one.

The device (`tat.learner.device`: CPU or GPU, mixed precision, XLA, the batch size) is chosen
once, before the networks are built; the weights are float32 on every device, so checkpoints
and published weights are the same whichever trained them.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import fields, replace
from pathlib import Path

import keras
import numpy as np
import zenoh

from tat.actor.dqn_play import epsilon
from tat.bus.lifecycle import AliveFile, process_values
from tat.bus.schemas import Metrics, Weights, encode
from tat.bus.session import Keys, put_lossy, reliable_publisher, serve_latest
from tat.bus.signing import Signer, SigningError, make_pair
from tat.dashboard.server import Dashboard, open_dashboard
from tat.dashboard.summary import Summary, VersionRecord
from tat.learner import checkpoint
from tat.learner.checkpoint import Checkpoint, CheckpointError, published_version, record_published, start_identity
from tat.learner.config import LearnerConfig
from tat.learner.device import Device, choose
from tat.learner.replay_trainer import ReplayTrainer
from tat.learner.schedule import EpisodeFeed, Progress, Schedule, make_schedule
from tat.learner.summary import BY_TRAINING_TIME, ScalarWriter, TrainingTimeCurves
from tat.learner.training import (
    LossTotals,
    PolicyValueTrainer,
    QTrainer,
    ValueBootstrap,
    WeightAverage,
    loss_scaled,
    make_optimizer,
)
from tat.net.network import build_model, get_weights, model_fingerprint
from tat.replay.client import ReplayClient

log = logging.getLogger(__name__)


class LearnerService:
    """One learner on one zenoh session; `run(stop)` trains until `stop` is set."""

    def __init__(self, config: LearnerConfig, session: zenoh.Session, device: Device | None = None) -> None:
        self.alive = AliveFile(None)
        """Set by `tat learner --alive-file`; touched every turn of the loop."""
        self.device = device or choose(config.accelerator, config.mixed_precision, config.xla, config.batch_size)
        """Where and how the networks train (`tat.learner.device`); DeviceError if it cannot be had."""
        config = replace(config, batch_size=self.device.batch_size)  # auto resolved: the trainers read it
        self.config, self.session = config, session
        self.keys = Keys(config.run)
        self.identity, self.boot = start_identity(config.checkpoint_dir, config.id)
        """Who publishes this run's versions (in every Weights), and how many starts it has had."""
        self.signer = open_signer(config)
        """Signs every Weights published; None: unsigned (no key and no checkpoint directory)."""
        self.net = config.network_config()
        self.summary = Summary()
        """Latest metrics and version history for a dashboard (thread-safe)."""
        self.progress = Progress()
        self.totals = LossTotals.empty()
        self.client = ReplayClient(session, self.keys, timeout=config.query_timeout)
        self.rng = np.random.default_rng(config.seed)
        self._latest: bytes | None = None
        self._busy = 0.0  # seconds spent training since the last report
        self._samples = 0  # samples trained since the last report
        self._speed = 0.0  # samples per second of training, as last measured
        self._window_began = time.monotonic()  # when `_busy` began counting
        self._build()

    # --- networks and checkpoints -----------------------------------------------------

    def _build(self) -> None:
        c = self.config
        if c.seed is not None:
            keras.utils.set_random_seed(c.seed)
        d = self.device
        self.model = build_model(self.net, d.dtype_policy)
        self.fingerprint = model_fingerprint(self.model, self.net)
        self.optimizer = make_optimizer(c.learning_rate, c.beta_1, c.beta_2)
        """Adam, whose variables checkpoints keep; the trainers step with it `loss_scaled`."""
        stepping = loss_scaled(self.optimizer, d.mixed_precision)
        self.target: keras.Model | None = None
        if c.dqn:
            self.target = build_model(self.net, d.dtype_policy)
            trainer: PolicyValueTrainer | QTrainer = QTrainer(self.model, self.target, self.net, stepping,
                                                              xla_batch=d.xla_batch)
        else:
            trainer = PolicyValueTrainer(self.model, self.net, stepping, value_mix=c.value_mix, xla_batch=d.xla_batch)
        self.bootstrap = ValueBootstrap(build_model(self.net), self.net) if c.value_bootstrap and not c.dqn else None
        self.trainer = ReplayTrainer(c, self.client, trainer, self.rng, self.totals, self.bootstrap)
        self._restore()
        self.average = WeightAverage(self.model, c.weights_average) if c.weights_average else None
        """Starts at the model's weights, also after a restore (checkpoints keep the raw ones)."""
        feed = EpisodeFeed(self.trainer.fetch, self.progress.cursor, c.page)
        self.schedule: Schedule = make_schedule(
            c.schedule, c.dqn, self.progress, feed, self.trainer, episodes_per_update=c.episodes_per_update,
            target_sync=c.target_sync, replay_ratio=c.replay_ratio, publish_every=c.publish_every,
            chunk=c.sample_chunk)

    def _restore(self) -> None:
        directory = self.config.checkpoint_dir
        if directory is None:
            log.warning("no --checkpoint-dir: this learner's training is lost when it stops")
            return
        self._restore_checkpoint(directory)
        self._continue_numbering(directory)

    def _continue_numbering(self, directory: Path) -> None:
        """A learner that crashed after its last checkpoint had published newer versions than
        the checkpoint holds; receivers take only versions above the highest they took, so the
        checkpoint's weights go out as the next new number (a step back in training, never in
        numbering). After a clean stop the checkpoint holds the last version: nothing to do."""
        published = published_version(directory)
        if published > self.progress.version:
            log.info("versions up to %d were published before this start, the checkpoint holds %d: its weights "
                     "go out as version %d", published, self.progress.version, published + 1)
            self.progress.version = published + 1

    def _restore_checkpoint(self, directory: Path) -> None:
        found = checkpoint.load_latest(directory)
        if found is None:
            log.info("no checkpoint in %s: starting from random weights", directory)
            return
        path, ckpt = found
        mine = {"agent": self.config.agent, "network": self.config.network, "fingerprint": self.fingerprint}
        theirs = {k: ckpt.meta.get(k) for k in mine}
        if theirs != mine:
            raise CheckpointError(f"{path} was written by a learner with {theirs}, this one has {mine}; "
                                  "use another --checkpoint-dir or the same --agent/--network")
        self.model.set_weights(ckpt.model)
        _assign(self.optimizer.variables, ckpt.optimizer, f"{path} optimizer")
        if self.target is not None:
            if ckpt.target is None:
                raise CheckpointError(f"{path} has no DQN target network")
            self.target.set_weights(ckpt.target)
        restored = Progress.from_dict(ckpt.meta["progress"])
        for f in fields(Progress):
            setattr(self.progress, f.name, getattr(restored, f.name))
        log.info("resumed from %s: version %d, %d steps, %d episodes, %.0f s of training", path,
                 restored.version, restored.steps, restored.episodes, restored.train_time)

    def _checkpoint(self) -> None:
        if self.config.checkpoint_dir is None:
            return
        meta = {"progress": self.progress.to_dict(), "agent": self.config.agent, "network": self.config.network,
                "fingerprint": self.fingerprint, "run": self.config.run}
        ckpt = Checkpoint(meta, self.model.get_weights(), [np.asarray(v) for v in self.optimizer.variables],
                          None if self.target is None else self.target.get_weights())
        try:
            path = checkpoint.save(self.config.checkpoint_dir, ckpt)
        except OSError as exc:  # disk full or read-only: one line; training goes on, the next one retries
            kept = checkpoint.newest_path(self.config.checkpoint_dir)
            log.error("checkpoint of version %d failed: %s; %s", self.progress.version, exc.strerror or exc,
                      f"the newest one kept is {kept}" if kept else "no checkpoint is kept yet")
            return
        log.info("checkpoint %s (version %d, %d steps)", path, self.progress.version, self.progress.steps)

    # --- the loop -----------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Publish the current version, then train and publish until `stop` (an Event) is set."""
        writer = ScalarWriter(self.config.log_dir) if self.config.log_dir else None
        self.publisher = reliable_publisher(self.session, self.keys.weights)
        queryable = serve_latest(self.session, self.keys.weights_latest, lambda: self._latest)
        dashboard = curves = None
        try:
            log.info("learner %s (%s, %s schedule, %s network) on %s/, identity %s, start %d; training on %s",
                     self.config.id, self.config.agent, self.config.schedule, self.config.network, self.keys.root,
                     self.identity, self.boot, self.device.describe())
            dashboard = self._open_dashboard()
            curves = self._open_curves(dashboard)
            self._publish()
            self._loop(stop, writer)
        finally:
            try:
                self._checkpoint()
            finally:
                if curves is not None:
                    curves.close()
                if dashboard is not None:
                    dashboard.close()
                queryable.undeclare()
                self.publisher.undeclare()
                if writer is not None:
                    writer.close()
                log.info("learner %s stopped at version %d", self.config.id, self.progress.version)

    def _open_dashboard(self) -> Dashboard | None:
        """The dashboard on config.dashboard, or None (not asked for, or the address is taken:
        like all telemetry, it must not stop training)."""
        c = self.config
        if not c.dashboard:
            return None
        try:
            dashboard = open_dashboard(c.dashboard, self.session, self.keys, c.agent, self.summary, c.id,
                                       history_dir=c.checkpoint_dir)
        except OSError as exc:  # the address is taken or not ours, or the static files are missing
            log.error("dashboard on %s not served: %s; training goes on without it "
                      "(choose another --dashboard HOST:PORT, or --dashboard off)", c.dashboard, exc)
            return None
        log.info("dashboard at %s", dashboard.url)
        return dashboard

    def _open_curves(self, dashboard: Dashboard | None) -> TrainingTimeCurves | None:
        """The dashboard's main chart in TensorBoard (`tat.learner.summary`), from what the
        dashboard collects: with a --log-dir and a dashboard only. None if it cannot be had
        (like all telemetry, it must not stop training)."""
        c = self.config
        if c.log_dir is None:
            return None
        if dashboard is None:
            log.info("no dashboard: TensorBoard gets the learner's own scalars, not the evaluations, the self-play "
                     "returns or the search figures the dashboard collects")
            return None
        data = dashboard.collector.data
        try:
            return TrainingTimeCurves(c.log_dir / BY_TRAINING_TIME, data.evals, data.monitor,
                                      lambda: self.progress.train_time, search=not c.dqn).start()
        except Exception as exc:  # an unreadable or unwritable directory, a TensorFlow error
            log.error("TensorBoard curves in %s not written: %s; training goes on without them",
                      c.log_dir / BY_TRAINING_TIME, exc)
            return None

    def _loop(self, stop: threading.Event, writer: ScalarWriter | None) -> None:
        c = self.config
        last = time.monotonic()
        next_checkpoint = last + c.checkpoint_every
        next_metrics = last
        while not stop.is_set():
            self.alive.beat()
            began = time.monotonic()
            result = self.schedule.step()
            now = time.monotonic()
            self.progress.train_time += now - last  # wall time, waits included
            if result.trained.samples:
                self._busy += now - began
                self._samples += result.trained.samples
                if self.average is not None:
                    self.average.update(self.model, result.trained.steps)
            last = now
            if result.publish:
                self.progress.version += 1
                self._publish()
                self._report(writer)
                next_metrics = now + c.metrics_interval
                if c.checkpoint_every == 0:
                    self._checkpoint()
            elif now >= next_metrics:
                self._report(writer)
                next_metrics = now + c.metrics_interval
            if c.checkpoint_every > 0 and now >= next_checkpoint:
                self._checkpoint()
                next_checkpoint = time.monotonic() + c.checkpoint_every
            if result.idle:
                stop.wait(c.poll_interval)

    # --- publishing ---------------------------------------------------------------------

    def _publish(self) -> None:
        p = self.progress
        w = get_weights(self.model, self.net, p.version)
        arrays = w.arrays if self.average is None else tuple(a.copy() for a in self.average.arrays)
        weights = Weights(w.version, w.fingerprint, arrays, episodes=p.episodes, train_time=p.train_time,
                          learner=self.identity, boot=self.boot)
        payload = encode(weights if self.signer is None else self.signer.signed(weights))
        if self.config.checkpoint_dir is not None:  # before the put: the record is never behind the bus
            try:
                record_published(self.config.checkpoint_dir, p.version)
            except OSError as exc:  # training goes on; a restart may then repeat numbers
                log.warning("could not record the published version %d: %s", p.version, exc)
        self._latest = payload  # first, so a query racing the put already gets this version
        self.publisher.put(payload)
        if self.bootstrap is not None:
            self.bootstrap.load(arrays)
        self.summary.record_version(VersionRecord(p.version, time.time(), p.train_time, p.steps, p.episodes))
        log.info("published weights v%d (%d steps, %d episodes, %.0f s of training)",
                 p.version, p.steps, p.episodes, p.train_time)

    def metrics(self) -> dict[str, float]:
        """The current values under their slash-namespaced names (losses since the last report)."""
        p = self.progress
        if self._busy > 0:
            self._speed = self._samples / self._busy
        values = {**self.totals.means(),
                  "learner/learning_rate": float(np.asarray(self.optimizer.learning_rate)),
                  "learner/samples_per_s": self._speed,
                  "learner/replay_ratio": p.samples / p.positions if p.positions else 0.0,
                  "learner/version": float(p.version), "learner/steps": float(p.steps),
                  "learner/samples": float(p.samples), "learner/episodes": float(p.episodes),
                  "learner/positions": float(p.positions), "learner/train_time": p.train_time,
                  # The share of wall time spent in gradient steps since the last report; the rest
                  # is waiting for data (the replay ratio) or for the replay's answers.
                  "learner/busy_fraction": self._busy / max(time.monotonic() - self._window_began, 1e-9),
                  **process_values(data=(self.config.checkpoint_dir, self.config.log_dir))}
        if self.bootstrap is not None and self.bootstrap.rows:
            b = self.bootstrap
            values["learner/bootstrapped_fraction"] = b.bootstrapped / b.rows
            values["learner/bootstrap_shift_s"] = b.shift / max(b.bootstrapped, 1)
        if self.config.schedule == "continuous":  # the ratio it keeps: what the dashboard's bottleneck reads
            values["learner/replay_ratio_target"] = float(self.config.replay_ratio)
        if self.config.dqn:
            values["learner/target_syncs"] = float(p.target_syncs)
            values["learner/epsilon"] = epsilon(p.episodes)
        return values

    def _report(self, writer: ScalarWriter | None) -> None:
        """Metrics on the bus and in the summary; TensorBoard too after training."""
        values = self.metrics()
        if writer is not None and self.totals.samples:
            writer.write(values, self.progress.steps)
        if self.totals.samples:
            log.info("v%d: %s", self.progress.version,
                     ", ".join(f"{k} {v:.4g}" for k, v in values.items() if k.startswith("losses/")))
            self.totals.reset()
            if self.bootstrap is not None:
                self.bootstrap.reset()
            self._busy, self._samples = 0.0, 0
            self._window_began = time.monotonic()
        self.summary.record_metrics(values)
        try:
            put_lossy(self.session, self.keys.metrics("learner", self.config.id),
                      encode(Metrics("learner", self.config.id, values, time.time())))
        except Exception:  # telemetry must never stop training
            log.warning("could not publish metrics", exc_info=True)


def open_signer(config: LearnerConfig) -> Signer | None:
    """The Signer of --signing-key, else of the pair in the checkpoint directory (made at the
    first start, its public key's path logged for the consumers' --weights-key), else None.
    SigningError for a key file that cannot be used."""
    if config.signing_key is not None:
        signer = Signer.load(config.signing_key)
        log.info("signing weights with %s", config.signing_key)
        return signer
    if config.checkpoint_dir is None:
        log.warning("no --signing-key and no --checkpoint-dir: weights go out unsigned, and consumers given a "
                    "--weights-key refuse them")
        return None
    try:
        files = make_pair(config.checkpoint_dir)
    except OSError as exc:
        raise SigningError(f"cannot make the signing key pair in {config.checkpoint_dir}: "
                           f"{exc.strerror or exc}") from None
    log.info("signing weights with %s (no --signing-key); consumers check them with --weights-key %s",
             files.private, files.public)
    return Signer.load(files.private)


def _assign(variables: Sequence, arrays: Sequence[np.ndarray], what: str) -> None:
    """Assign saved arrays to variables, or CheckpointError saying what does not fit."""
    if len(variables) != len(arrays):
        raise CheckpointError(f"{what}: {len(arrays)} arrays for {len(variables)} variables")
    for i, (v, a) in enumerate(zip(variables, arrays)):
        if tuple(v.shape) != a.shape:
            raise CheckpointError(f"{what}: array {i} has shape {a.shape}, the variable {tuple(v.shape)}")
        v.assign(a)
