"""The seeded hostile datagrams of the fuzz phase: pure, no I/O, deterministic for a seed.

Without signing nothing the plant obeys by design is sent (``obeyed.py``); with signing the
"obey-me" frames of ``signing_attack.py`` are added and nothing is held back.
"""

from __future__ import annotations

from typing import Callable, Iterator, Sequence

import numpy as np

from sitl_plant import streams
from sitl_plant.fuzz.broken import broken_frame, random_bytes
from sitl_plant.fuzz.draws import Draws
from sitl_plant.fuzz.param_abuse import param_abuse
from sitl_plant.fuzz.signing_attack import SigningAttack, obey_me
from sitl_plant.fuzz.stream_abuse import stream_abuse
from sitl_plant.params import ParamSpec

KINDS = ("random-bytes", "broken-frame", "hostile-message", "hostile-command", "param-abuse",
         "stream-abuse")
OBEY_ME = "obey-me"
SIGNING_KINDS = KINDS + (OBEY_ME,)
LINKS = (streams.LINK_OFFBOARD, streams.LINK_GCS)
MAX_DATAGRAM = 65507
"""Largest UDP/IPv4 payload, bytes."""


class DatagramGenerator(Draws):
    """The datagram builders, one per kind; every random choice comes from ``rng``.

    signing: with it, the obey-me builder exists and nothing is filtered."""

    def __init__(self, rng: np.random.Generator, specs: Sequence[ParamSpec],
                 signing: SigningAttack | None) -> None:
        super().__init__(rng, specs, filter_obeyed=signing is None)
        self.signing = signing
        self._builders: dict[str, Callable[[], bytes]] = {
            "random-bytes": lambda: random_bytes(self),
            "broken-frame": lambda: broken_frame(self),
            "hostile-message": self.hostile_message_frame,
            "hostile-command": self.hostile_command,
            "param-abuse": lambda: param_abuse(self),
            "stream-abuse": lambda: stream_abuse(self),
            OBEY_ME: lambda: obey_me(self, self.signing),
        }

    def make(self, kind: str) -> bytes:
        """One datagram of ``kind`` (one of SIGNING_KINDS)."""
        return self._builders[kind]()


def hostile_datagrams(rng: np.random.Generator, n: int, *,
                      params: Sequence[ParamSpec] | None = None,
                      signing: SigningAttack | None = None) -> Iterator[tuple[str, str, bytes]]:
    """``n`` hostile datagrams as (kind, link, bytes), deterministic for ``rng``'s seed.

    params: the plant's parameter specs (default: the default plant's).
    signing: with it, "obey-me" frames are added and nothing is held back; without it, frames
    the plant would obey by design are never sent (``obeyed.py``).
    """
    gen = DatagramGenerator(rng, list(params) if params is not None else default_param_specs(),
                            signing)
    kinds = SIGNING_KINDS if signing is not None else KINDS
    for _ in range(n):
        kind = kinds[int(rng.integers(len(kinds)))]
        link = LINKS[int(rng.integers(2))]
        data = gen.make(kind)
        yield kind, link, data[:MAX_DATAGRAM]


def default_param_specs() -> list[ParamSpec]:
    """The default plant's parameter specs (built as the server builds its session)."""
    from sitl_plant.server import ServerOptions, build_session
    store = build_session(ServerOptions()).params
    return [store.spec(name) for name in store.names]
