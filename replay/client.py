"""The learner's side of the replay: four queries, validated replies.

    client = ReplayClient(session, Keys(run))
    batch = client.sample(256)              # Positions, or None while the replay is empty
    batch = client.transitions(32)          # Transitions (DQN), or None
    page = client.episodes(after=cursor)    # EpisodeBatch; next cursor = page.items[-1][0]
    rows = client.returns(since=0)          # Returns: self-play returns per weights version
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from tat.bus.schemas import Message, decode, encode
from tat.bus.session import QUERY_TIMEOUT, BusError, Keys, query
from tat.bus.wire import MAX_PAYLOAD
from tat.replay.messages import (
    EpisodeBatch,
    EpisodesRequest,
    Positions,
    Returns,
    ReturnsRequest,
    SampleRequest,
    Transitions,
    TransitionsRequest,
)

if TYPE_CHECKING:
    import zenoh

REPLY_MARGIN = 1 << 20
"""Replies may exceed the replay's payload limit by their envelope."""


class ReplayError(BusError):
    """The replay answered with an error (bad request) or not at all."""


class ReplayClient:
    """Queries the replay service of one run."""

    def __init__(self, session: zenoh.Session, keys: Keys, timeout: float = QUERY_TIMEOUT,
                 max_reply: int = MAX_PAYLOAD + REPLY_MARGIN) -> None:
        self.session = session
        self.keys = keys
        self.timeout = timeout
        self.max_reply = max_reply

    def _ask(self, key: str, request: Message) -> bytes | None:
        try:
            return query(self.session, key, encode(request), self.timeout)
        except BusError as exc:
            if str(exc).startswith("empty:"):
                return None
            raise ReplayError(str(exc)) from None

    def sample(self, n: int, bootstrap: int = 0) -> Positions | None:
        """n positions uniform over the replay's window (None: no episode stored yet), with
        each one's state `bootstrap` moves later if > 0 (Positions.bootstrap)."""
        reply = self._ask(self.keys.replay_sample, SampleRequest(n, bootstrap))
        return None if reply is None else decode(reply, Positions, self.max_reply)

    def transitions(self, n: int) -> Transitions | None:
        """n DQN transitions uniform over the replay's transition buffer (None: empty)."""
        reply = self._ask(self.keys.replay_transitions, TransitionsRequest(n))
        return None if reply is None else decode(reply, Transitions, self.max_reply)

    def episodes(self, after: int = 0, limit: int = 50) -> EpisodeBatch:
        """Up to `limit` episodes with sequence number > `after`, oldest first."""
        reply = self._ask(self.keys.replay_episodes, EpisodesRequest(after, limit))
        if reply is None:
            raise ReplayError("empty reply to an episodes request")
        return decode(reply, EpisodeBatch, self.max_reply)

    def returns(self, since: int = 0) -> Returns:
        """The self-play returns of every weights version >= `since` (empty before any episode)."""
        reply = self._ask(self.keys.replay_returns, ReturnsRequest(since))
        if reply is None:
            raise ReplayError("empty reply to a returns request")
        return decode(reply, Returns, self.max_reply)
