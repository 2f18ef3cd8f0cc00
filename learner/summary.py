"""What the learner reports to TensorBoard (its dashboard's feed is `tat.dashboard.summary`).

Tags are slash-namespaced and the same everywhere (TensorBoard, the Metrics on the bus, a
dashboard): losses/value, losses/policy, losses/total (DQN: losses/q, losses/total),
learner/learning_rate, learner/samples_per_s, learner/replay_ratio, learner/version, ...

`ScalarWriter` writes TensorBoard's scalar format through TensorFlow's own summary op
(`tf.summary.write` with the "scalars" plugin tag, which is what `tf.summary.scalar` does),
because `tf.summary.scalar` itself lives in the tensorboard package, which is not a
dependency. `tensorboard --logdir DIR` reads the files like any others.
"""
from __future__ import annotations

from pathlib import Path


class ScalarWriter:
    """TensorBoard scalars under `log_dir` (one event file per learner start)."""

    def __init__(self, log_dir: Path) -> None:
        import tensorflow as tf
        from tensorflow.core.framework import summary_pb2

        self._tf = tf
        self._writer = tf.summary.create_file_writer(str(log_dir))
        plugin = summary_pb2.SummaryMetadata.PluginData(plugin_name="scalars")
        self._metadata = summary_pb2.SummaryMetadata(plugin_data=plugin).SerializeToString()

    def write(self, values: dict[str, float], step: int) -> None:
        tf = self._tf
        with self._writer.as_default():
            for tag, value in values.items():
                tf.summary.write(tag, tf.constant(float(value), tf.float32), step=int(step), metadata=self._metadata)
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


def read_scalars(log_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] of every event file under `log_dir` (for tests and tools)."""
    import tensorflow as tf
    from tensorflow.core.util import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(Path(log_dir).rglob("events.out.tfevents.*")):
        for record in tf.data.TFRecordDataset(str(path)):
            event = event_pb2.Event.FromString(record.numpy())
            for v in event.summary.value:
                value = float(tf.make_ndarray(v.tensor)) if v.HasField("tensor") else float(v.simple_value)
                out.setdefault(v.tag, []).append((int(event.step), value))
    return out
