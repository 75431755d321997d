"""The exceptions mast_gym raises, one per way a setup or a call can fail.

Each also derives from the built-in exception a caller would expect
(`FileNotFoundError`, `TimeoutError`, `ValueError`, `RuntimeError`), so code
that does not know mast_gym still catches them sensibly.
"""

from __future__ import annotations

import gymnasium


class MastGymError(Exception):
    """Base class of every mast_gym error."""


class BinaryNotFoundError(MastGymError, FileNotFoundError):
    """A service binary (`mast`, `mast-sim`, `mast-mapper`) is not built
    where mast_gym looked for it."""


class SimNotAnsweringError(MastGymError, TimeoutError):
    """No router, sim or mapper answered within the timeout."""


class ServiceExitedError(MastGymError, RuntimeError):
    """A service this environment started exited; the message holds the
    end of its log."""


class InvalidActionError(MastGymError, gymnasium.error.InvalidAction, ValueError):
    """An action outside `Discrete(4)` (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT,
    3 TURN_RIGHT)."""
