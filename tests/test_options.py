"""tat.bus.options: a config dataclass is its command line, and a config turns back into one."""
from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from tat.actor import main as actor_main
from tat.actor.config import ActorConfig
from tat.bus.options import add_options, argv, first_sentence, option, values
from tat.cli import apply_environment, build_parser
from tat.evaluator import main as eval_main
from tat.evaluator.config import EvalConfig
from tat.learner import main as learner_main
from tat.learner.config import LearnerConfig
from tat.replay import main as replay_main
from tat.replay.config import ReplayConfig


@dataclass(frozen=True)
class Example:
    store: Path = option(metavar="DIR")
    """Where it goes. A second sentence that the help leaves out."""
    games: int = 16
    """K: games at once (§8.2.2)."""
    rate: float = option(0.5, metavar="R")
    """The rate, within `games` per second."""
    address: str | None = option("127.0.0.1:8080", none="off", metavar="HOST:PORT")
    """Where it listens, or off."""
    seed: int | None = None
    """Seeds it (default: fresh entropy)."""
    loud: bool = False
    """Say more."""
    kind: str = option("a", choices=("a", "b"), flag="--type")
    """Which one, e.g. a or b."""
    internal: float = 3.0
    """Not on the command line."""


NAMES = ("store", "games", "rate", "address", "seed", "loud", "kind")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="example")
    add_options(p, Example, NAMES)
    return p


def test_a_field_is_an_option_with_its_type_default_and_first_sentence_as_help() -> None:
    p = parser()
    args = p.parse_args(["--store", "here"])
    assert values(args, Example, NAMES) == dict(store=Path("here"), games=16, rate=0.5, address="127.0.0.1:8080",
                                       seed=None, loud=False, kind="a")
    text = " ".join(p.format_help().split())
    assert "--store DIR where it goes" in text and "second sentence" not in text
    assert "--games GAMES K: games at once (§8.2.2) (default 16)" in text
    assert "the rate, within --games per second (default 0.5)" in text  # a field's name becomes its flag
    assert "where it listens, or off (default 127.0.0.1:8080)" in text
    assert "seeds it (default: fresh entropy)" in text and "(default None)" not in text
    assert "--loud, --no-loud say more (default off)" in text
    assert "--type {a,b} which one, e.g. a or b (default a)" in text
    assert "--internal" not in text


def test_values_are_parsed_and_checked_by_argparse() -> None:
    args = parser().parse_args(["--store", "s", "--games", "3", "--rate", "0.25", "--address", "off", "--seed", "7",
                                "--loud", "--type", "b"])
    assert Example(**values(args, Example, NAMES)) == Example(Path("s"), 3, 0.25, None, 7, True, "b")
    for bad in (["--games", "many"], ["--type", "c"], []):  # not an int, not a choice, --store missing
        with pytest.raises(SystemExit):
            parser().parse_args(["--store", "s", *bad] if bad else [])


def test_argv_is_the_inverse_of_parsing() -> None:
    for config in (Example(Path("x")), Example(Path("/tmp/y z"), 1, 1e-3, None, 0, True, "b")):
        assert Example(**values(parser().parse_args(argv(config, NAMES)), Example, NAMES)) == config
    assert "--address" not in argv(Example(Path("x"), address=None), ("seed",))
    assert argv(Example(Path("x"), address=None), ("address",)) == ["--address", "off"]


def test_a_none_without_a_word_for_it_cannot_be_written_when_the_default_is_not_none() -> None:
    with pytest.raises(ValueError, match="no command-line form"):
        argv(replace(Example(Path("x")), kind=None), ("kind",))  # type: ignore[arg-type]


def test_first_sentence_keeps_abbreviations_and_parentheses() -> None:
    assert first_sentence("Decay, e.g. 0.99 per step. 0 means off.") == "Decay, e.g. 0.99 per step"
    assert first_sentence("Most samples (a DQN sample once). 1.0 uses each once.") == "Most samples (a DQN sample once)"
    assert first_sentence("Where, or off.\n    `tat x` defaults to y.") == "Where, or off"


def test_the_environment_sets_options_built_from_a_config() -> None:
    p = parser()
    apply_environment(p, {"TAT_STORE": "env", "TAT_GAMES": "5", "TAT_LOUD": "yes", "TAT_ADDRESS": "off"})
    args = p.parse_args([])
    assert (args.store, args.games, args.loud, args.address) == (Path("env"), 5, True, None)


# --- every service's command line is its config ------------------------------------------

SERVICES = (
    ("actor", ActorConfig, actor_main.OPTIONS,
     ActorConfig(agent="expi", games=3, nodes=9, gumbel_q_floor=2.5, rollout_weight=0.25, rollout_policy=1,
                 actor_id="a", sim="h:1", spool_dir=Path("sp"), dt=0.5, max_time=60.0, seed=4, heartbeat_s=2.0,
                 tf_threads=0, weights_key=Path("k/weights.pub"))),
    ("learner", LearnerConfig, learner_main.OPTIONS,
     LearnerConfig(agent="dqn", schedule="thesis", network="tiny", checkpoint_dir=Path("c"), log_dir=Path("l"),
                   checkpoint_every=0.0, episodes_per_update=3, replay_ratio=2.5, batch_size=8, dqn_epochs=2,
                   target_sync=7, weights_average=0.99, learning_rate=3e-4, publish_every=11, id="l2", seed=5,
                   dashboard=None, signing_key=Path("k/weights.key"))),
    ("replay", ReplayConfig, replay_main.OPTIONS,
     ReplayConfig(store=Path("r"), id="r2", window=1010, transitions=20, dt=0.5, max_time=50.0, max_payload=4096,
                  metrics_interval=1.5, seed=6)),
    ("eval", EvalConfig, eval_main.OPTIONS,
     EvalConfig(store=Path("e"), id="e2", episodes=4, every=2, dt=0.5, max_time=60.0, seed=8, keep_every=3,
                weights_key=Path("k/weights.pub"))),
)


@pytest.mark.parametrize("command, cls, names, config", SERVICES, ids=[s[0] for s in SERVICES])
def test_each_service_parses_back_the_config_it_was_given(command: str, cls: type, names: tuple[str, ...],
                                                          config: object) -> None:
    extra = {"actor": ["--id", "a"], "eval": ["--store", "e"]}.get(command, [])
    args = build_parser({}).parse_args([command, *argv(config, names), *extra])
    rebuilt = cls(**values(args, cls, names), **{k: getattr(config, k) for k in ("actor_id", "store")
                                            if hasattr(config, k) and k not in names})
    assert rebuilt == config


@pytest.mark.parametrize("command, cls, names", [s[:3] for s in SERVICES], ids=[s[0] for s in SERVICES])
def test_each_service_defaults_to_its_config_defaults(command: str, cls: type, names: tuple[str, ...]) -> None:
    required = {"replay": ["--store", "r"]}.get(command, [])
    args = build_parser({}).parse_args([command, *required])
    defaults = {"store": Path("r")} if command == "replay" else {}
    built = cls(**values(args, cls, names), **({"actor_id": "a"} if cls is ActorConfig else {}))
    expected = cls(**defaults, **({"actor_id": "a"} if cls is ActorConfig else {}))
    if cls is LearnerConfig:  # `tat learner` serves its dashboard on loopback unless told otherwise
        expected = replace(expected, dashboard=learner_main.DEFAULT_DASHBOARD)
    if cls is EvalConfig:  # --store is `tat eval`'s own (several for --report)
        built = replace(built, store=expected.store)
    assert built == expected


def test_several_stores_by_repeating_the_option_or_listing_them_and_the_command_line_wins() -> None:
    """`tat eval --report --store A --store B C` reports three stores (argparse's plain nargs
    kept only the last --store); TAT_STORE is the default, which a --store replaces."""
    from tat.cli import build_parser

    parse = build_parser({}).parse_args
    assert parse(["eval", "--report", "--store", "a", "--store", "b", "c"]).store == [Path("a"), Path("b"), Path("c")]
    assert parse(["eval", "--report", "--store", "a", "b"]).store == [Path("a"), Path("b")]
    assert parse(["eval", "--report"]).store is None
    with_env = build_parser({"TAT_STORE": "x,y"}).parse_args
    assert with_env(["eval", "--report"]).store == [Path("x"), Path("y")]
    assert with_env(["eval", "--report", "--store", "a"]).store == [Path("a")]
