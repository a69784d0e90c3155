"""Meta-World simulator factories with a start-up fault planted (for the pool's start-up tests): the
real factory, except that its worker never comes up (unpickling it in the spawned process sleeps),
or its build dies (``os._exit``) or takes longer than the test allows (sleeps first)."""
from __future__ import annotations

import dataclasses
import os
import time

from worldmodels.metaworld.sim import MetaWorldSims


@dataclasses.dataclass(frozen=True)
class SlowToComeUp(MetaWorldSims):
    """The worker process sleeps ``seconds`` while unpickling this factory, before any project code runs."""

    seconds: float = 60.0

    def __setstate__(self, state):
        time.sleep(state["seconds"])
        self.__dict__.update(state)


@dataclasses.dataclass(frozen=True)
class SlowToBuild(MetaWorldSims):
    """The build sleeps ``seconds`` before building the real simulator."""

    seconds: float = 60.0

    def build(self, seed: int):
        time.sleep(self.seconds)
        return super().build(seed)


@dataclasses.dataclass(frozen=True)
class DiesWhileBuilding(MetaWorldSims):
    """The worker process exits (code 3) in the middle of its build, no Python exception to report."""

    def build(self, seed: int):
        os._exit(3)
