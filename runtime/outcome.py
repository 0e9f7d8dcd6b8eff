"""What a sync's state means, and what an engine waits for: the enums both engines and the kernel share.

Kept apart from :mod:`.sync` (the compiled selection) because the scalar engine needs these names
on every program, and importing numba costs about 0.35 s of start-up that a pure BP program must
not pay (``bpc run`` on a looping hot/cold is measured against BPpy whole-process).
"""

from __future__ import annotations

from enum import Enum, IntEnum


class Outcome(IntEnum):
    """The outcome of one row's state before a selection (docs/architecture.md, "One synchronization", 2).

    An ``IntEnum`` so the compiled kernel (:func:`.sync.select`) writes the same codes the scalar
    engine compares with."""

    LIVE = 0
    """Something is enabled: the sync goes on to the candidate tiers."""
    TERMINAL = 1
    """Nothing is requested: the program ends (``terminal``)."""
    DEADLOCK = 2
    """Something is requested, every request blocked (``deadlock``, with who blocked what)."""
    STALL = 3
    """Nothing is requested while the environment waits for an output event (``stall``)."""

    @property
    def label(self) -> str:
        """The outcome's name in episodes.csv (``live`` is never written: the episode goes on)."""
        return self.name.lower()


def state_outcome(requested: bool, enabled: bool, env_waits_output: bool) -> Outcome:
    """The one rule: nothing requested ends the program (a stall when the environment waits for an
    output), something requested and nothing enabled is a deadlock, else the sync selects."""
    if not requested:
        return Outcome.STALL if env_waits_output else Outcome.TERMINAL
    if not enabled:
        return Outcome.DEADLOCK
    return Outcome.LIVE


STALL_MESSAGE = "the environment waits for an output event, but nothing is requested"


class Advance(Enum):
    """What :meth:`.executor.Executor.advance` stopped for: the outside world the driver must supply."""

    DNN = "dnn"
    """A DNN automaton entered its choosing state: run the models of ``pending_dnn``, then ``provide_dnn``."""
    ENV = "env"
    """The environment is due a step with ``pending_output``: call ``provide_env_step``."""
    DONE = "done"
    """The episode ended: its result is in ``res``."""
