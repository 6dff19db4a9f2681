"""Stable agent slots: ``Agents`` arrays keep an agent in one slot (the SUMO backend).

highway.py still assigns slots its own older way: a newcomer takes the free slot at its
position in the list, not the lowest one, because ``setdefault`` draws a free slot for every
agent. The BEV's position noise is drawn per slot, so moving highway-env onto this class would
change every collected dataset and the recipe's weights. Do that together with the next
retraining.
"""

from __future__ import annotations

import itertools
from collections.abc import Hashable, Sequence

import numpy as np


class AgentSlots:
    """Ids and slots for one episode's agents, keyed by whatever the simulator names them by.

    An agent's id (int) is given in order of first sight and kept for the episode, even if it
    drops out of view and comes back; its slot is kept while it is in view, and the lowest
    free slot goes to a newcomer.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._ids: dict[Hashable, int] = {}
        self._slots: dict[int, int] = {}  # agent id -> slot, for agents in view
        self._counter = itertools.count()

    def place(self, keys: Sequence[Hashable]) -> tuple[np.ndarray, np.ndarray]:
        """(ids, slots), each (N,) int, for the agents ``keys`` in view now (N ≤ capacity)."""
        if len(keys) > self.capacity:
            raise ValueError(f"{len(keys)} agents for {self.capacity} slots")
        uid = [self._ids[k] if k in self._ids else self._ids.setdefault(k, next(self._counter)) for k in keys]
        live = set(uid)
        for gone in [u for u in self._slots if u not in live]:
            del self._slots[gone]
        newcomers = [u for u in uid if u not in self._slots]
        if newcomers:  # most steps have none: the free slots are only listed when needed
            free = sorted(set(range(self.capacity)) - set(self._slots.values()))
            self._slots.update(zip(newcomers, free))
        return np.array(uid, dtype=np.int64), np.array([self._slots[u] for u in uid], dtype=int)

    def id_of(self, key: Hashable) -> int:
        """The id given to ``key``, or -1 for an agent never placed (never in view)."""
        return self._ids.get(key, -1)
