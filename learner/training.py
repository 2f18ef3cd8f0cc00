"""Losses and gradient steps of §8.1: AlphaZero's (EXPI/EXPIRE) and DQN's (§4.1.3).

Policy/value: MSE of the value head against value_target(return-to-go) plus the categorical
cross-entropy -sum_a p(a) log q(a) of the search's policy target p (the MCTS visit
distribution; with the Gumbel root, its completed-q policy) against the network's policy q,
softmaxed over the valid actions only; equally weighted (§8.1), Adam.

DQN: the candidate's Q(s, a) regresses by MSE on r + max_{a' valid in s'} Q_target(s', a'),
with the bootstrap 0 when s' is terminal (equation 4.5) and no discount (gamma = 1: the
thesis's return, equations 4.1 and 4.3, is the plain sum of rewards). Rewards are seconds,
so they are divided by value_scale like every value target. The targets of one training
step are computed once and the batch is fitted `epochs` times (§8.2.1's "10 epochs").

Every step is one tf.function with a None batch dimension, so batches of any size (the last,
short batch of a pass) reuse one graph. With `xla_batch` the steps on batches of that many
rows run through a second graph compiled by XLA (`Step`).

Mixed precision (`tat.learner.device`): the model computes in float16 and its heads in float32,
and the optimizer is `loss_scaled`: the loss is multiplied before the gradient, so that small
float16 gradients do not flush to zero, and divided back out (a step with an inf or a NaN is
skipped and the scale halved). `optimizer.scale_loss` is the identity for a plain optimizer,
so one step serves both.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import keras
import numpy as np
import tensorflow as tf

from tat.net.network import Inference, NetworkConfig
from tat.replay.messages import Positions, Transitions
from tat.sim.observation import encode_states

MASKED = -1e9
"""Logit of an invalid action: finite, so no inf - inf and no NaN gradient anywhere."""


# === Losses =========================================================================

def masked_log_softmax(logits: tf.Tensor, valid: tf.Tensor) -> tf.Tensor:
    """log q over the valid actions (invalid entries are about -1e9; mask them before use)."""
    return tf.nn.log_softmax(tf.where(valid, logits, tf.constant(MASKED, logits.dtype)), axis=-1)


def policy_loss(logits: tf.Tensor, valid: tf.Tensor, target: tf.Tensor) -> tf.Tensor:
    """Mean over the batch of -sum_{a valid} target(a) log q(a); invalid actions contribute 0
    whatever the target holds there (the schema tolerates 1e-6)."""
    terms = tf.where(valid, target * masked_log_softmax(logits, valid), tf.zeros_like(target))
    return -tf.reduce_mean(tf.reduce_sum(terms, axis=-1))


def value_loss(value: tf.Tensor, target: tf.Tensor) -> tf.Tensor:
    """Mean squared error, in value_scale units."""
    return tf.reduce_mean(tf.square(value - target))


def make_optimizer(learning_rate: float = 1e-3, beta_1: float = 0.9,
                   beta_2: float = 0.999) -> keras.optimizers.Optimizer:
    return keras.optimizers.Adam(learning_rate=learning_rate, beta_1=beta_1, beta_2=beta_2)


def loss_scaled(optimizer: keras.optimizers.Optimizer, mixed_precision: bool) -> keras.optimizers.Optimizer:
    """The optimizer a trainer steps with: `optimizer` wrapped in a dynamic loss scale under
    mixed precision, else `optimizer` itself. Checkpoints keep the inner optimizer's variables
    only (the same on every device); a restored learner's scale starts again at 2**15."""
    return keras.optimizers.LossScaleOptimizer(optimizer) if mixed_precision else optimizer


class Step:
    """A training step as tf.functions: the ordinary graph for batches of any size and, with
    `xla_batch`, one compiled by XLA (jit_compile) for batches of exactly that many rows. XLA
    compiles once per shape, seconds each time (20 s here on a busy CPU), so odd sizes (the
    thesis schedule's short last batch of every pass) take the ordinary graph instead."""

    def __init__(self, fn: Callable, signature: Callable[[int | None], list[tf.TensorSpec]],
                 xla_batch: int | None = None) -> None:
        self.xla_batch = xla_batch
        self.plain = tf.function(fn, input_signature=signature(None))
        self.compiled = None if xla_batch is None else tf.function(fn, input_signature=signature(xla_batch),
                                                                   jit_compile=True)

    def __call__(self, *tensors: tf.Tensor):
        rows = tensors[0].shape[0]
        return (self.compiled if self.compiled is not None and rows == self.xla_batch else self.plain)(*tensors)


# === Training data ==================================================================

@dataclass
class LossTotals:
    """Sums of per-batch losses (weighted by batch size) since the last `pop`."""

    sums: dict[str, float]
    samples: int = 0

    @staticmethod
    def empty() -> LossTotals:
        return LossTotals({})

    def add(self, losses: dict[str, float], n: int) -> None:
        for k, v in losses.items():
            self.sums[k] = self.sums.get(k, 0.0) + v * n
        self.samples += n

    def reset(self) -> None:
        self.sums.clear()
        self.samples = 0

    def means(self) -> dict[str, float]:
        return {k: v / self.samples for k, v in self.sums.items()} if self.samples else {}


# === Policy/value ===================================================================

class PolicyValueTrainer:
    """Adam steps on the AlphaZero loss of a policy_value model."""

    def __init__(self, model: keras.Model, config: NetworkConfig, optimizer: keras.optimizers.Optimizer,
                 value_mix: float = 0.0, xla_batch: int | None = None) -> None:
        self.value_mix = value_mix
        """LearnerConfig.value_mix: the share of the search's root value in the value target."""
        if config.head != "policy_value":
            raise ValueError("PolicyValueTrainer needs a policy_value network")
        self.model, self.config, self.optimizer = model, config, optimizer
        optimizer.build(model.trainable_variables)  # its variables exist before a restore
        a = config.actions

        def spec(n: int | None) -> list[tf.TensorSpec]:
            return [tf.TensorSpec((n, *config.input_shape), tf.float32), tf.TensorSpec((n, a), tf.bool),
                    tf.TensorSpec((n, a), tf.float32), tf.TensorSpec((n,), tf.float32)]

        self._train = Step(self._train_step, spec, xla_batch)
        self._eval = tf.function(self._losses, input_signature=spec(None))

    def _losses(self, obs, valid, policy, value, training: bool = False) -> dict[str, tf.Tensor]:
        out = self.model(obs, training=training)
        v = value_loss(out["value"], value)
        p = policy_loss(out["policy_logits"], valid, policy)
        return {"losses/value": v, "losses/policy": p, "losses/total": v + p}

    def _train_step(self, obs, valid, policy, value) -> dict[str, tf.Tensor]:
        with tf.GradientTape() as tape:
            losses = self._losses(obs, valid, policy, value, training=True)
            scaled = self.optimizer.scale_loss(losses["losses/total"])
        variables = self.model.trainable_variables
        self.optimizer.apply_gradients(zip(tape.gradient(scaled, variables), variables))
        return losses

    def _tensors(self, batch: Positions) -> list[tf.Tensor]:
        return [tf.constant(batch.features()), tf.constant(batch.valid, tf.bool),
                tf.constant(batch.policies, tf.float32),
                tf.constant(batch.value_targets(self.value_mix) / np.float32(self.config.value_scale), tf.float32)]

    def train_batch(self, batch: Positions) -> dict[str, float]:
        """One gradient step on `batch`; its losses (before the step)."""
        return {k: float(v) for k, v in self._train(*self._tensors(batch)).items()}

    def losses(self, batch: Positions) -> dict[str, float]:
        """The losses on `batch` in inference mode, without a step."""
        return {k: float(v) for k, v in self._eval(*self._tensors(batch)).items()}

    def train_pass(self, data: Positions, batch_size: int, rng: np.random.Generator,
                   totals: LossTotals) -> int:
        """One pass over `data` in shuffled batches (the last one shorter); gradient steps."""
        order = rng.permutation(len(data))
        steps = 0
        for start in range(0, len(order), batch_size):
            rows = order[start:start + batch_size]
            totals.add(self.train_batch(data.take(rows)), len(rows))
            steps += 1
        return steps


# === n-step value targets ===========================================================

class ValueBootstrap:
    """n-step value targets from the newest published weights (LearnerConfig.value_bootstrap).

    A copy of the network holds what was last published (the moving average when that is
    on, as MuZero's target network is the weights the actors play) and values the states k
    moves after the sampled ones, so that a stored episode's targets keep up with the
    network instead of staying the return of the version that played it. One forward pass
    per sample query, not per batch; values below 0 are clipped (a return never is)."""

    def __init__(self, model: keras.Model, config: NetworkConfig) -> None:
        self.inference = Inference(model, config)
        self.reset()

    def reset(self) -> None:
        """Zero the counts (at every report, as the losses are)."""
        self.rows = 0
        """Positions given targets since the last reset."""
        self.bootstrapped = 0
        """Of them, those whose target was bootstrapped (the others' episodes end within k)."""
        self.shift = 0.0
        """Sum over the bootstrapped of (n-step target - return), seconds: where the network
        stands against the games it is trained on."""

    def load(self, arrays: list[np.ndarray] | tuple[np.ndarray, ...]) -> None:
        """Value with these weights from now on (every publication)."""
        self.inference.model.set_weights(list(arrays))

    def targets(self, p: Positions) -> Positions:
        """`p` with values = the n-step targets where the episode goes on k moves (the return
        elsewhere) and no bootstrap states left; `p` as it is if it came without them (a
        sample not asked for them: a replay asked always sends them or refuses the request)."""
        b = p.bootstrap
        if b is None:
            return p
        values = p.values.copy()
        known = b.known
        if known.any():
            rows = b.take(np.flatnonzero(known))
            _, later = self.inference(rows.features(),
                                      np.ones((len(rows.rewards), self.inference.config.actions), bool))
            values[known] = rows.rewards + np.maximum(later, 0.0)
            self.shift += float(np.sum(values[known].astype(np.float64) - p.values[known]))
        self.rows += len(values)
        self.bootstrapped += int(known.sum())
        return replace(p, values=values, bootstrap=None)


# === Averaged weights ===============================================================

class WeightAverage:
    """An exponential moving average of a model's variables (Polyak averaging), batch-norm
    statistics included: what is published when it is on, while Adam keeps training the
    raw weights. One gradient step moves the average by (1 - decay); `update(model, n)`
    after n steps applies decay**n at once (the steps of one schedule call are not seen
    one by one, so the newest of them weighs a little more than an exact average would)."""

    def __init__(self, model: keras.Model, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.arrays = [np.array(w, dtype=np.float32, copy=True) for w in model.get_weights()]

    def update(self, model: keras.Model, steps: int = 1) -> None:
        if steps <= 0:
            return
        keep = np.float32(self.decay ** steps)
        for average, now in zip(self.arrays, model.get_weights()):
            average *= keep
            average += (np.float32(1.0) - keep) * now


# === DQN ============================================================================

class QTrainer:
    """Candidate and target Q networks; Adam steps on the candidate, copies into the target."""

    def __init__(self, candidate: keras.Model, target: keras.Model, config: NetworkConfig,
                 optimizer: keras.optimizers.Optimizer, xla_batch: int | None = None) -> None:
        if config.head != "q":
            raise ValueError("QTrainer needs a q network")
        self.model, self.target, self.config, self.optimizer = candidate, target, config, optimizer
        optimizer.build(candidate.trainable_variables)
        obs = tf.TensorSpec((None, *config.input_shape), tf.float32)
        rows = tf.TensorSpec((None,), tf.float32)
        self._targets = tf.function(self._target_values, input_signature=[
            rows, obs, tf.TensorSpec((None, config.actions), tf.bool), tf.TensorSpec((None,), tf.bool)])

        def step_spec(n: int | None) -> list[tf.TensorSpec]:
            return [tf.TensorSpec((n, *config.input_shape), tf.float32), tf.TensorSpec((n,), tf.int32),
                    tf.TensorSpec((n,), tf.float32)]

        self._train = Step(self._train_step, step_spec, xla_batch)
        self.sync_target()  # §4.1.3: both start from the same random initialisation

    def sync_target(self) -> None:
        self.target.set_weights(self.model.get_weights())

    def _target_values(self, rewards, next_obs, next_valid, done) -> tf.Tensor:
        q = self.target(next_obs, training=False)["q"]
        best = tf.reduce_max(tf.where(next_valid, q, tf.constant(-np.inf, q.dtype)), axis=-1)
        # No valid action in s' (possible in a cut episode's last state): nothing to add.
        best = tf.where(tf.reduce_any(next_valid, axis=-1), best, tf.zeros_like(best))
        return rewards / self.config.value_scale + tf.where(done, tf.zeros_like(best), best)

    def _q_loss(self, obs, actions, targets, training: bool) -> tf.Tensor:
        q = self.model(obs, training=training)["q"]
        return value_loss(tf.gather(q, actions, axis=1, batch_dims=1), targets)

    def _train_step(self, obs, actions, targets) -> tf.Tensor:
        with tf.GradientTape() as tape:
            loss = self._q_loss(obs, actions, targets, training=True)
            scaled = self.optimizer.scale_loss(loss)
        variables = self.model.trainable_variables
        self.optimizer.apply_gradients(zip(tape.gradient(scaled, variables), variables))
        return loss

    def targets(self, t: Transitions) -> np.ndarray:
        """float32[n]: (r + max_a' Q_target(s', a')) / value_scale, bootstrap 0 when done."""
        next_obs = encode_states(t.next_maps, t.next_gold, t.next_target)
        return self._targets(tf.constant(t.rewards, tf.float32), tf.constant(next_obs),
                             tf.constant(t.next_valid, tf.bool), tf.constant(t.done, tf.bool)).numpy()

    def step(self, t: Transitions, epochs: int, totals: LossTotals) -> int:
        """One DQN training step: targets once, then `epochs` gradient steps on the batch."""
        obs = tf.constant(encode_states(t.maps, t.gold, t.target))
        actions = tf.constant(t.actions.astype(np.int32))
        targets = tf.constant(self.targets(t))
        for _ in range(epochs):
            loss = float(self._train(obs, actions, targets))
            totals.add({"losses/q": loss, "losses/total": loss}, len(t.actions))
        return epochs
