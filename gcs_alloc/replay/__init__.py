"""Replay: every logged decision re-derived from its logged input, compared, and explained.

``compare`` is pure (one input and its decision -> what differs, and the what-if under another
policy); ``log`` reads a whole MCAP log (finished or cut short) and pairs the records. The CLI
(``gcs-alloc replay``, in ``gcs_alloc.cli.replay``) renders the :class:`ReplayReport`.
"""

from gcs_alloc.replay.compare import (
    DEFAULT_TOLERANCE,
    DecisionReplay,
    Difference,
    PlanPart,
    Status,
    WhatIf,
    replay_decision,
    what_if,
)
from gcs_alloc.replay.log import LogVersionError, ReplayReport, replay_log

__all__ = [
    "DEFAULT_TOLERANCE",
    "DecisionReplay",
    "Difference",
    "LogVersionError",
    "PlanPart",
    "ReplayReport",
    "Status",
    "WhatIf",
    "replay_decision",
    "replay_log",
    "what_if",
]
