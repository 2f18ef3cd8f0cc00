"""The learner: losses on hand-made numbers, the schedules and checkpoints alone, DQN's step
and target sync on replay transitions, then `tat learner` as a process behind a router and a
replay, fed with episodes played on a real tat-server, stopped and killed and restarted."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf
import zenoh

from support.bus import endpoint, free_port, make_episode, start_router, stop, wait_until
from support.learn import play_uniform, publish_episodes, start_learner, start_replay, wait_version
from tat.actor.dqn_play import epsilon
from tat.bus.schemas import Episode, Metrics, decode
from tat.bus.session import Keys, make_config, payload_of
from tat.learner import checkpoint
from tat.learner.checkpoint import Checkpoint, CheckpointError
from tat.learner.config import LearnerConfig, network_config
from tat.learner.replay_trainer import ReplayTrainer
from tat.learner.schedule import ContinuousSchedule, EpisodeFeed, Progress, ThesisDQNSchedule, ThesisSchedule, Trained
from tat.learner.summary import read_scalars
from tat.learner.training import LossTotals, PolicyValueTrainer, QTrainer, make_optimizer, policy_loss, value_loss
from tat.net.network import build_model
from tat.replay.messages import Positions
from tat.replay.window import MoveWindow
from tat.sim.launcher import TatServer

pytestmark = pytest.mark.timeout(60)


# === Losses =========================================================================

def test_value_mse_and_policy_cross_entropy_on_a_hand_made_batch() -> None:
    assert float(value_loss(tf.constant([0.5, -1.0]), tf.constant([1.0, 1.0]))) == pytest.approx((0.25 + 4.0) / 2)
    logits = tf.constant([[0.0, np.log(3.0)], [1.0, 1.0]])
    valid = tf.constant([[True, True], [True, True]])
    target = tf.constant([[1.0, 0.0], [0.5, 0.5]])
    # q = (1/4, 3/4) and (1/2, 1/2): CE = -log(1/4) and -log(1/2)
    assert float(policy_loss(logits, valid, target)) == pytest.approx((np.log(4.0) + np.log(2.0)) / 2, rel=1e-6)


def test_the_policy_is_a_softmax_over_the_valid_actions_only() -> None:
    valid = tf.constant([[True, False, True, False]])
    target = tf.constant([[0.25, 1e-6, 0.75, 0.0]])  # the schema tolerates 1e-6 on invalid actions
    logits = tf.Variable([[0.0, 50.0, 0.0, -50.0]])  # invalid logits must not matter at all
    with tf.GradientTape() as tape:
        loss = policy_loss(logits, valid, target)
    assert float(loss) == pytest.approx(np.log(2.0), rel=1e-6)  # q = (1/2, 1/2) over the valid pair
    grad = tape.gradient(loss, logits).numpy()
    assert np.all(np.isfinite(grad)) and grad[0, 1] == 0.0 and grad[0, 3] == 0.0
    np.testing.assert_allclose(grad[0, [0, 2]], [0.5 - 0.25, 0.5 - 0.75], atol=1e-6)  # softmax - target


def _positions(n: int, seed: int = 0) -> Positions:
    eps = [make_episode("p", seed + i, moves=n // 4) for i in range(4)]
    return Positions.from_episodes(eps)


def test_a_few_train_steps_reduce_the_loss_on_a_fixed_batch() -> None:
    config = network_config("tiny", "expire")
    trainer = PolicyValueTrainer(build_model(config), config, make_optimizer())
    batch = _positions(32)
    before = trainer.losses(batch)
    assert before["losses/total"] == pytest.approx(before["losses/value"] + before["losses/policy"])
    for _ in range(100):  # the heads start at zero (a uniform prior), so the policy moves slowly at first
        trainer.train_batch(batch)
    after = trainer.losses(batch)
    assert after["losses/total"] < 0.8 * before["losses/total"], (before, after)


def test_positions_of_episodes_carry_their_returns_to_go() -> None:
    eps = [make_episode("p", 1, moves=3), make_episode("p", 2, moves=2)]
    batch = Positions.from_episodes(eps)
    assert len(batch) == 5
    np.testing.assert_allclose(batch.values, [2.5, 1.5, 0.5, 1.5, 0.5])  # rewards 1, 1, 0.5
    np.testing.assert_array_equal(batch.maps[3], eps[1].maps[0])


# === DQN ============================================================================

def _window(episodes: list[Episode]) -> MoveWindow:
    window = MoveWindow(5000)
    for ep in episodes:
        window.add(ep)
    return window


def test_dqn_targets_bootstrap_from_the_target_network_over_valid_actions() -> None:
    config = network_config("tiny", "dqn")
    trainer = QTrainer(build_model(config), build_model(config), config, make_optimizer())
    t = _window([make_episode("d", 1, moves=6, agent="dqn")]).sample_transitions(64, 5000, np.random.default_rng(0))
    q_next = trainer.target(tf.constant(_features(t, "next_")))["q"].numpy()
    best = np.where(t.next_valid, q_next, -np.inf).max(axis=1)
    expected = t.rewards / config.value_scale + np.where(t.done, 0.0, best)  # gamma = 1
    np.testing.assert_allclose(trainer.targets(t), expected, rtol=1e-5, atol=1e-6)
    assert t.done.any() and not t.done.all()


def _features(t, prefix: str = "") -> np.ndarray:
    from tat.sim.observation import encode_states

    return encode_states(getattr(t, prefix + "maps"), getattr(t, prefix + "gold"), getattr(t, prefix + "target"))


@dataclass
class FakeReplay:
    """The ReplayClient calls ReplayTrainer makes, answered from a MoveWindow and a list."""

    episodes_list: list[Episode]

    def __post_init__(self) -> None:
        self.window = _window(self.episodes_list)
        self.rng = np.random.default_rng(1)

    def transitions(self, n: int):
        return self.window.sample_transitions(n, 5000, self.rng)

    def sample(self, n: int, bootstrap: int = 0):
        return self.window.sample_positions(n, 5000, self.rng, bootstrap)

    def episodes(self, after: int, limit: int):
        from tat.replay.messages import EpisodeBatch

        items = [(i + 1, e) for i, e in enumerate(self.episodes_list)][after:after + limit]
        return EpisodeBatch(tuple(items), len(self.episodes_list))


def test_dqn_steps_train_the_candidate_and_sync_the_target_every_k_episodes() -> None:
    config = LearnerConfig(agent="dqn", network="tiny", dqn_epochs=3, target_sync=3, batch_size=16)
    net = config.network_config()
    q = QTrainer(build_model(net), build_model(net), net, make_optimizer())
    replay = FakeReplay([make_episode("d", i, moves=8, agent="dqn") for i in range(7)])
    trainer = ReplayTrainer(config, replay, q, np.random.default_rng(0), LossTotals.empty())
    progress = Progress()
    schedule = ThesisDQNSchedule(progress, EpisodeFeed(trainer.fetch, 0, 2), trainer, config.target_sync)
    initial = [w.copy() for w in q.model.get_weights()]
    result = schedule.step()  # episodes 1 and 2: two training steps, no sync yet
    assert result.publish and result.trained == Trained(2 * 16 * 3, 2 * 3)
    assert progress.target_syncs == 0
    changed = [not np.array_equal(a, b) for a, b in zip(initial, q.model.get_weights())]
    assert any(changed)
    assert all(np.array_equal(a, b) for a, b in zip(initial, q.target.get_weights()))  # target untouched
    schedule.step()  # episodes 3, 4: the sync after the third
    assert (progress.episodes, progress.target_syncs, progress.synced_at) == (4, 1, 3)
    schedule.step()
    schedule.step()  # episodes 5..7: the sync after the sixth
    assert (progress.episodes, progress.target_syncs, progress.synced_at) == (7, 2, 6)
    assert not schedule.step().publish  # nothing new


def test_epsilon_follows_the_thesis_schedule() -> None:
    assert [epsilon(e) for e in (0, 2000, 3000, 3900, 10_000)] == [1.0, 1.0, 0.5, pytest.approx(0.05), 0.05]


# === Schedules ======================================================================

class CountingTrainer:
    samples_per_batch = 10

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def train_episodes(self, episodes):
        self.calls.append(("episodes", len(episodes)))
        return Trained(sum(e.moves for e in episodes), 1)

    def train_sampled(self, batches):
        self.calls.append(("sampled", batches))
        return Trained(batches * self.samples_per_batch, batches)

    def sync_target(self):
        self.calls.append(("sync",))


def test_the_thesis_schedule_trains_once_per_n_episodes() -> None:
    stored: list[Episode] = []
    fetch = lambda after, limit: [(i + 1, e) for i, e in enumerate(stored)][after:after + limit]  # noqa: E731
    trainer, progress = CountingTrainer(), Progress()
    schedule = ThesisSchedule(progress, EpisodeFeed(fetch, 0, 64), trainer, episodes_per_update=3)
    stored += [make_episode("s", i, moves=5) for i in range(2)]
    assert schedule.step().idle and trainer.calls == []
    stored += [make_episode("s", i, moves=5) for i in range(2, 7)]
    assert schedule.step().publish and schedule.step().publish and schedule.step().idle
    assert trainer.calls == [("episodes", 3), ("episodes", 3)]
    assert (progress.cursor, progress.episodes, progress.positions, progress.samples) == (6, 6, 30, 30)


def test_the_continuous_schedule_keeps_within_the_replay_ratio() -> None:
    stored = [make_episode("c", i, moves=10) for i in range(3)]  # 30 positions
    fetch = lambda after, limit: [(i + 1, e) for i, e in enumerate(stored)][after:after + limit]  # noqa: E731
    trainer, progress = CountingTrainer(), Progress()
    schedule = ContinuousSchedule(progress, EpisodeFeed(fetch, 0, 64), trainer, replay_ratio=2.0,
                                  publish_every=4, chunk=4)
    results = [schedule.step() for _ in range(4)]
    assert [r.trained.samples for r in results] == [40, 20, 0, 0]  # 2 x 30 = 60 samples, 10 per batch
    assert [r.publish for r in results] == [True, False, False, False]
    stored.append(make_episode("c", 9, moves=10))  # 20 more allowed
    assert schedule.step().trained.samples == 20 and progress.samples == 80
    assert progress.samples <= 2.0 * progress.positions


# === Checkpoints ====================================================================

def test_checkpoints_are_atomic_and_the_newest_readable_one_wins(tmp_path: Path) -> None:
    assert checkpoint.load_latest(tmp_path) is None
    for v in (1, 2, 3):
        checkpoint.save(tmp_path, Checkpoint({"v": v}, [np.full(3, v, np.float32)], [np.int64(v)], None))
    (tmp_path / ".tmp-ckpt-000000000009-1").mkdir()  # a crash mid-write
    assert sorted(p.name for p in tmp_path.iterdir())[-2:] == ["ckpt-000000000002", "ckpt-000000000003"]
    path, ckpt = checkpoint.load_latest(tmp_path)
    assert ckpt.meta["v"] == 3 and ckpt.model[0][0] == 3 and ckpt.target is None
    assert not any(p.name.startswith(".tmp") for p in tmp_path.iterdir())
    (path / "arrays.npz").write_bytes(b"torn")
    assert checkpoint.load_latest(tmp_path)[1].meta["v"] == 2


FULL_DISK = """
import json, resource, signal, sys
from pathlib import Path
import numpy as np
from tat.learner import checkpoint
from tat.learner.checkpoint import Checkpoint
root = Path(sys.argv[1])
checkpoint.save(root, Checkpoint({"v": 1}, [np.ones(10, np.float32)], [], None))
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG, as on a full disk
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
try:
    checkpoint.save(root, Checkpoint({"v": 2}, [np.ones(1_000_000, np.float32)], [], None))
    error = None
except OSError as exc:
    error = exc.strerror
print(json.dumps({"error": error, "left": sorted(p.name for p in root.iterdir()),
                  "newest": checkpoint.load_latest(root)[1].meta["v"]}))
"""


def test_a_checkpoint_that_cannot_be_written_leaves_the_previous_one_and_no_partial(tmp_path: Path) -> None:
    """The kernel refuses the write (a file-size limit, which fails a write as a full disk
    does, without needing a mount): save raises OSError and the folder is as it was."""
    out = subprocess.run([sys.executable, "-c", FULL_DISK, str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result == {"error": "File too large", "left": ["ckpt-000000000001"], "newest": 1}


def test_a_checkpoint_restores_weights_optimizer_target_and_counters(tmp_path: Path) -> None:
    from tat.learner.checkpoint import CheckpointError
    from tat.learner.service import LearnerService

    config = LearnerConfig(agent="dqn", network="tiny", checkpoint_dir=tmp_path, seed=4, batch_size=8)
    with zenoh.open(make_config([], [], "peer")) as session:
        first = LearnerService(config, session)
        t = FakeReplay([make_episode("d", 1, moves=6, agent="dqn")]).transitions(8)
        first.trainer.trainer.step(t, 3, LossTotals.empty())
        first.progress.version, first.progress.cursor, first.progress.synced_at = 7, 12, 10
        first._checkpoint()
        second = LearnerService(LearnerConfig(agent="dqn", network="tiny", checkpoint_dir=tmp_path, seed=5), session)
        assert second.progress == first.progress
        for a, b in [(first.model, second.model), (first.target, second.target)]:
            assert all(np.array_equal(x, y) for x, y in zip(a.get_weights(), b.get_weights()))
        mine = [np.asarray(v) for v in first.optimizer.variables]
        assert all(np.array_equal(x, np.asarray(y)) for x, y in zip(mine, second.optimizer.variables))
        assert int(np.asarray(second.optimizer.iterations)) == 3
        with pytest.raises(CheckpointError, match="same --agent/--network"):
            LearnerService(LearnerConfig(agent="expire", network="tiny", checkpoint_dir=tmp_path), session)


def test_a_restart_never_publishes_a_version_it_published_before(tmp_path: Path) -> None:
    """Checkpoints come every few minutes, versions every few seconds: a learner killed in
    between restarts from an older checkpoint, and numbers on from the highest it published."""
    from tat.learner.checkpoint import published_version, record_published
    from tat.learner.service import LearnerService

    config = LearnerConfig(network="tiny", checkpoint_dir=tmp_path, seed=4)
    with zenoh.open(make_config([], [], "peer")) as session:
        first = LearnerService(config, session)
        first.progress.version = 7
        first._checkpoint()
        record_published(tmp_path, 12)  # v8..v12 went out after the checkpoint, then a kill -9
        assert published_version(tmp_path) == 12
        second = LearnerService(config, session)
        assert second.progress.version == 13 and second.progress.steps == first.progress.steps
        (tmp_path / "published-version").write_text("")  # never v8 again in silence: receivers took v12
        with pytest.raises(CheckpointError, match="published-version"):
            LearnerService(config, session)
        (tmp_path / "published-version").write_text("20\n")  # what the message asks for: high enough
        third = LearnerService(config, session)
        assert third.progress.version == 21
        assert first.identity == second.identity == third.identity and (first.boot, third.boot) == (1, 4)
        other = LearnerService(replace(config, checkpoint_dir=tmp_path / "other"), session)
        assert other.identity != first.identity and other.boot == 1
        (tmp_path / "learner-identity").write_text("{garbage")
        with pytest.raises(CheckpointError, match="learner-identity"):  # never a new identity in silence
            LearnerService(config, session)


# === The learner as a process =======================================================

@dataclass
class Cluster:
    port: int
    session: zenoh.Session
    server: TatServer
    tmp: Path
    rng: np.random.Generator

    def episodes(self, actor: str, n: int, agent: str = "expi") -> list[Episode]:
        seq0 = int(self.rng.integers(1 << 30))
        return [play_uniform(self.server.address, actor, seq0 + i, 12, self.rng, agent) for i in range(n)]

    def learner_metrics(self, keys: Keys) -> tuple[list[Metrics], zenoh.Subscriber]:
        """Every Metrics the run's learner publishes from now on, and the subscriber to undeclare."""
        metrics: list[Metrics] = []
        sub = self.session.declare_subscriber(keys.metrics("learner", "0"),
                                              lambda s: metrics.append(decode(payload_of(s), Metrics)))
        return metrics, sub


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory, server_binary: Path) -> Iterator[Cluster]:
    tmp = tmp_path_factory.mktemp("learner")
    port = free_port()
    router = start_router(port, tmp / "router.log")
    replays = [start_replay(tmp / f"store-{run}", port, run, tmp / f"replay-{run}.log")
               for run in ("pv", "dqn", "cont", "boot")]
    try:
        with zenoh.open(make_config([endpoint(port)], [], "client")) as session, \
                TatServer(binary=server_binary, seed=5, max_time=20) as server:
            yield Cluster(port, session, server, tmp, np.random.default_rng(0))
    finally:
        for replay in replays:
            stop(replay)
        stop(router)


def _checkpointed_version(directory: Path) -> int | None:
    """Read only: load_latest would remove the running learner's half-written checkpoint."""
    newest = checkpoint.newest_path(directory)
    return None if newest is None else json.loads((newest / "meta.json").read_text())["progress"]["version"]


@pytest.mark.slow
def test_the_learner_publishes_trains_checkpoints_and_resumes(cluster: Cluster) -> None:
    keys, tmp, log = Keys("pv"), cluster.tmp, cluster.tmp / "learner-pv.log"
    ckpt, tb = tmp / "ckpt-pv", tmp / "tb-pv"
    metrics, sub = cluster.learner_metrics(keys)
    args = ("--schedule", "thesis", "--episodes-per-update", "2", "--checkpoint-dir", str(ckpt), "--log-dir", str(tb))
    proc = start_learner(cluster.port, "pv", log, *args)
    try:
        assert wait_version(cluster.session, keys, 0, proc, log).version == 0  # random weights at start
        publish_episodes(cluster.session, keys, cluster.episodes("pv", 2))
        w1 = wait_version(cluster.session, keys, 1, proc, log)
        assert (w1.version, w1.episodes) == (1, 2) and w1.train_time > 0
        assert w1.learner.startswith("0.") and w1.boot == 1
        wait_until(lambda: any(m.values["learner/version"] == 1 and "losses/total" in m.values for m in metrics),
                   10, "learner metrics with losses")
    finally:
        assert stop(proc) == 0, log.read_text()  # SIGTERM: a last checkpoint, then exit 0
    sub.undeclare()
    assert _checkpointed_version(ckpt) == 1
    scalars = read_scalars(tb)
    for tag in ("losses/value", "losses/policy", "losses/total", "learner/learning_rate", "learner/samples_per_s",
                "learner/replay_ratio", "learner/version"):
        assert tag in scalars, sorted(scalars)
    assert scalars["learner/replay_ratio"][-1][1] == pytest.approx(1.0)  # each position once

    # Restarted, it resumes at version 1; with --checkpoint-every 0 it checkpoints every update.
    proc = start_learner(cluster.port, "pv", log, *args, "--checkpoint-every", "0")
    try:
        w = wait_version(cluster.session, keys, 0, proc, log)
        assert (w.version, w.learner, w.boot) == (1, w1.learner, 2)  # the same identity, started twice
        publish_episodes(cluster.session, keys, cluster.episodes("pv", 2))
        assert wait_version(cluster.session, keys, 2, proc, log).episodes == 4
        wait_until(lambda: _checkpointed_version(ckpt) == 2, 10, "the checkpoint of version 2")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)

    # Killed -9 after that checkpoint, it resumes at version 2.
    proc = start_learner(cluster.port, "pv", log, *args)
    try:
        w = wait_version(cluster.session, keys, 0, proc, log)
        assert (w.version, w.episodes, w.learner, w.boot) == (2, 4, w1.learner, 3)
    finally:
        assert stop(proc) == 0, log.read_text()
    meta = json.loads(next(iter(sorted(ckpt.glob("ckpt-*"))[-1:])).joinpath("meta.json").read_text())
    assert meta["agent"] == "expire" and meta["network"] == "tiny" and meta["progress"]["steps"] >= 2


@pytest.mark.slow
def test_a_dqn_learner_trains_on_transitions_and_syncs_its_target(cluster: Cluster) -> None:
    keys, log = Keys("dqn"), cluster.tmp / "learner-dqn.log"
    metrics, sub = cluster.learner_metrics(keys)
    proc = start_learner(cluster.port, "dqn", log, "--agent", "dqn", "--schedule", "thesis", "--target-sync", "2",
                         "--dqn-epochs", "2")
    try:
        v0 = wait_version(cluster.session, keys, 0, proc, log)
        publish_episodes(cluster.session, keys, cluster.episodes("dqn", 3, agent="dqn"))
        wait_until(lambda: any(m.values.get("learner/episodes") == 3 for m in metrics), 20, "3 episodes counted")
        last = [m for m in metrics if m.values.get("learner/episodes") == 3][-1].values
        assert last["learner/target_syncs"] == 1 and last["learner/epsilon"] == 1.0
        assert last["learner/samples"] == 3 * 32 * 2 and "losses/q" in last
        w = wait_version(cluster.session, keys, 1, proc, log)
        assert w.episodes >= 1 and w.fingerprint == v0.fingerprint
        assert any(not np.array_equal(a, b) for a, b in zip(v0.arrays, w.arrays))
    finally:
        assert stop(proc) == 0, log.read_text()
        sub.undeclare()


@pytest.mark.slow
def test_a_continuous_learner_stays_within_its_replay_ratio(cluster: Cluster) -> None:
    keys, log = Keys("cont"), cluster.tmp / "learner-cont.log"
    metrics, sub = cluster.learner_metrics(keys)
    proc = start_learner(cluster.port, "cont", log, "--schedule", "continuous", "--replay-ratio", "2",
                         "--batch-size", "8", "--publish-every", "2")
    try:
        wait_version(cluster.session, keys, 0, proc, log)
        eps = cluster.episodes("cont", 2)
        positions = sum(e.moves for e in eps)
        publish_episodes(cluster.session, keys, eps)
        batches = 2 * positions // 8  # what the ratio allows
        w = wait_version(cluster.session, keys, batches // 2, proc, log)
        wait_until(lambda: any(m.values["learner/samples"] == batches * 8 for m in metrics), 10, "all samples")
        time.sleep(1.0)  # it must not train further without new data
        last = metrics[-1].values
        assert last["learner/samples"] == batches * 8 and last["learner/positions"] == positions
        assert last["learner/replay_ratio"] <= 2.0 and w.version == batches // 2
    finally:
        assert stop(proc) == 0, log.read_text()
        sub.undeclare()


@pytest.mark.slow
def test_a_learner_bootstraps_its_value_targets_from_the_replays_later_states(cluster: Cluster) -> None:
    keys, log = Keys("boot"), cluster.tmp / "learner-boot.log"
    metrics, sub = cluster.learner_metrics(keys)
    proc = start_learner(cluster.port, "boot", log, "--value-bootstrap", "4", "--replay-ratio", "2",
                         "--batch-size", "8", "--publish-every", "2")
    try:
        wait_version(cluster.session, keys, 0, proc, log)
        publish_episodes(cluster.session, keys, cluster.episodes("boot", 2))
        wait_version(cluster.session, keys, 2, proc, log)
        wait_until(lambda: any("learner/bootstrapped_fraction" in m.values for m in metrics), 10, "bootstrap metrics")
        last = [m.values for m in metrics if "learner/bootstrapped_fraction" in m.values][-1]
        # 12-move episodes stopped before the main building fell: cut ones, so every target
        # bootstraps (from s_12 near the end); which rows do is tests/test_value_bootstrap.py's
        assert last["learner/bootstrapped_fraction"] == 1.0
        assert np.isfinite(last["learner/bootstrap_shift_s"]) and "losses/value" in last
    finally:
        assert stop(proc) == 0, log.read_text()
        sub.undeclare()


@pytest.mark.slow
def test_bad_flags_fail_with_a_clear_message() -> None:
    for flags, message in ((["--batch-size", "0"], "batch_size must be > 0"),
                           (["--dashboard", "nowhere"], "is not host:port")):
        proc = subprocess.run([sys.executable, "-m", "tat.cli", "learner", *flags], capture_output=True, text=True,
                              timeout=30)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr
