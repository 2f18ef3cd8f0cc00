"""TAT in the terminal: the game and its drawing behind `tat play` (the command itself is
`tat.evaluator.play`, which can also hand the game to a trained agent).

For a human (thesis §6.4's human testing mode), every key that maps to an action is one step
of dt simulated seconds, exactly as for an agent — moving the target costs time too. With
`--realtime S` the game does not wait: after S seconds without a key it takes the idle
action. With a pilot (an agent), the pilot moves every S seconds; p pauses, space steps.

The game logic (`Game`) is separate from the curses drawing so that it reads, and can be
driven, without a terminal.
"""
from __future__ import annotations

import curses
from collections.abc import Callable
from dataclasses import dataclass, field

from tat.sim.address import parse_address
from tat.sim.board import BUILDING_CHARS, board_lines, buildings
from tat.sim.client import TatClient
from tat.sim.protocol import MAP_SIZE, Action, Observation

ACTION_NAMES = ("idle", "left", "right", "up", "down", "house", "turret", "tesla", "wall", "remove")
KEYS: dict[int, Action] = {
    curses.KEY_LEFT: Action.X_MINUS,
    curses.KEY_RIGHT: Action.X_PLUS,
    curses.KEY_UP: Action.Y_MINUS,
    curses.KEY_DOWN: Action.Y_PLUS,
    ord("h"): Action.HOUSE,
    ord("t"): Action.TURRET,
    ord("e"): Action.TESLA,
    ord("w"): Action.WALL,
    ord("r"): Action.REMOVE,
    ord("x"): Action.REMOVE,
    ord(" "): Action.IDLE,
    ord("."): Action.IDLE,
}
HELP = "arrows move target   h house  t turret  e tesla  w wall   r/x remove   space/. idle   q quit"
PILOT_HELP = "the agent plays   p pause/resume   space one move while paused   n new game   q quit"
PILOT_STEP_S = 0.3
"""Seconds between the agent's moves when no --realtime is given."""

Pilot = Callable[[Observation], int]
"""An agent: the action it takes in a state."""
BOARD_TOP = 3
BOARD_LEFT = 5


@dataclass(frozen=True)
class PlayConfig:
    """Options of `tat play`."""

    dt: float = 1.0
    """Simulated seconds per key press."""
    seed: int | None = None
    """Server seed (ignored with `sim`)."""
    realtime: float | None = None
    """Seconds to wait for a key before idling; None waits forever."""
    sim: str | None = None
    """host:port of a running tat-server instead of a private one."""


@dataclass
class Game:
    """One player's session: the connection, the current state and the running score."""

    client: TatClient
    obs: Observation
    survived: float = 0.0
    """Sum of rewards this episode = seconds the main building has stood."""
    message: str = ""
    episodes: list[float] = field(default_factory=list)

    @property
    def over(self) -> bool:
        """Main building destroyed or the time limit reached."""
        return self.obs.terminal or self.obs.truncated

    def act(self, action: int) -> None:
        """Take one action and update the score and the status message."""
        obs = self.client.step(action)
        if obs.rejected:
            self.message = f"{ACTION_NAMES[action]} is not valid here"
            return
        self.obs = obs
        self.survived += obs.reward
        self.message = ACTION_NAMES[action]
        if self.over:
            self.episodes.append(self.survived)

    def new_game(self) -> None:
        """Reset the world (the PRNG keeps running, so it is a new game)."""
        self.obs = self.client.reset()
        self.survived = 0.0
        self.message = "new game"


# === Drawing ===========================================================================


def _put(win: curses.window, y: int, x: int, text: str, attr: int = 0) -> None:
    """addstr that clips instead of raising when the terminal is too small."""
    height, width = win.getmaxyx()
    if 0 <= y < height and x < width:
        try:
            win.addstr(y, x, text[: max(0, width - x - 1)], attr)
        except curses.error:
            pass


def draw(win: curses.window, game: Game, config: PlayConfig, agent: str = "", paused: bool = False) -> None:
    """The whole screen: title, board with the target in reverse video, status, help."""
    win.erase()
    o = game.obs
    mode = f"realtime {config.realtime:g} s" if config.realtime else "turn-based"
    if agent:
        mode = f"agent {agent}" + ("   PAUSED" if paused else "")
    _put(win, 0, 0, f"TAT - They Are Trillions   dt {config.dt:g} s   {mode}", curses.A_BOLD)
    _put(win, BOARD_TOP - 1, BOARD_LEFT, "".join(str(x % 10) for x in range(MAP_SIZE)), curses.A_DIM)
    tx, ty = o.target
    for y, row in enumerate(board_lines(o)):
        _put(win, BOARD_TOP + y, 0, f"{y:>3}  {row}")
        if y == ty:
            _put(win, BOARD_TOP + y, BOARD_LEFT + tx, row[tx], curses.A_REVERSE)
    line = BOARD_TOP + MAP_SIZE + 1
    _put(win, line, 0, f"time {game.client.time:8.1f} s   gold {o.gold:8.1f}   survived {game.survived:8.1f} s")
    _put(win, line + 1, 0, f"target [{tx}, {ty}]   field '{board_lines(o)[ty][tx]}'   last: {game.message}")
    valid = " ".join(ACTION_NAMES[a] for a in o.valid_actions) or "none"
    _put(win, line + 2, 0, f"valid: {valid}")
    health = "  ".join(f"{BUILDING_CHARS[k]}[{x},{y}] {n}/16" for k, x, y, n in buildings(o))
    _put(win, line + 3, 0, f"buildings: {health}")
    _put(win, line + 5, 0, PILOT_HELP if agent else HELP, curses.A_DIM)
    if game.over:
        why = "GAME OVER - the main building fell" if o.terminal else "TIME LIMIT reached"
        _put(win, line + 7, 0, f"{why}. Survived {game.survived:.1f} s.   n new game   q quit", curses.A_BOLD)
    win.refresh()


# === Main loop =========================================================================


def _loop(win: curses.window, game: Game, config: PlayConfig) -> None:
    """Read keys until q; in realtime mode a timeout means idle."""
    curses.curs_set(0)
    win.keypad(True)
    while True:
        draw(win, game, config)
        if game.over:
            win.timeout(-1)
            key = win.getch()
            if key in (ord("q"), ord("Q")):
                return
            if key in (ord("n"), ord("N")):
                game.new_game()
            continue
        win.timeout(int(config.realtime * 1000) if config.realtime else -1)
        key = win.getch()
        if key in (ord("q"), ord("Q")):
            return
        if key == -1:
            game.act(Action.IDLE)
        elif key in KEYS:
            game.act(KEYS[key])


def _pilot_loop(win: curses.window, game: Game, config: PlayConfig, pilot: Pilot, agent: str) -> None:
    """The pilot moves every step interval; p pauses, space steps while paused, n, q."""
    curses.curs_set(0)
    win.keypad(True)
    paused = False
    while True:
        draw(win, game, config, agent, paused)
        wait = -1 if game.over or paused else int(1000 * (config.realtime or PILOT_STEP_S))
        win.timeout(wait)
        key = win.getch()
        if key in (ord("q"), ord("Q")):
            return
        if key in (ord("n"), ord("N")):
            game.new_game()
        elif key in (ord("p"), ord("P")):
            paused = not paused
        elif not game.over and (key == -1 or (paused and key == ord(" "))):
            game.act(pilot(game.obs))


def play(config: PlayConfig, pilot: Pilot | None = None, agent: str = "") -> list[float]:
    """Run the curses game (a human's, or `pilot`'s, named `agent` on screen); returns the
    survival times of the finished episodes."""
    if config.sim:
        client = TatClient(*parse_address(config.sim), dt=config.dt)
    else:
        client = TatClient(dt=config.dt, seed=config.seed)
    with client:
        game = Game(client, client.reset())
        try:
            if pilot is None:
                curses.wrapper(_loop, game, config)
            else:
                curses.wrapper(_pilot_loop, game, config, pilot, agent)
        except KeyboardInterrupt:
            pass
    return game.episodes
