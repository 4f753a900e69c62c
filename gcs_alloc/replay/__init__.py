"""Replay: every logged decision re-derived from its logged input, compared, and explained.

``compare`` is pure (one input and its decision -> what differs, and the what-if under another
policy); ``log`` reads a whole MCAP log (finished or cut short) and pairs the records. The CLI
(``gcs-alloc replay``, in ``gcs_alloc.cli.replay``) renders the :class:`ReplayReport`.

The names below load their module on first use (PEP 562 ``__getattr__``): ``gcs-alloc``'s
parser reads :data:`DEFAULT_TOLERANCE` for every command, and loading the log reader and the
daemon's engine behind it would cost every ``gcs-alloc solve`` half a second.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, Final

#: Default tolerance: far above the last-bit noise a different BLAS could bring, far below any
#: cost difference that matters.
DEFAULT_TOLERANCE: Final = 1e-9

if TYPE_CHECKING:
    from gcs_alloc.replay.compare import (
        DecisionReplay,
        Difference,
        PlanPart,
        Status,
        WhatIf,
        replay_decision,
        what_if,
    )
    from gcs_alloc.replay.log import LogVersionError, ReplayReport, replay_log

#: Where each lazily loaded name lives.
_HOME: Final = {
    "DecisionReplay": "compare",
    "Difference": "compare",
    "PlanPart": "compare",
    "Status": "compare",
    "WhatIf": "compare",
    "replay_decision": "compare",
    "what_if": "compare",
    "LogVersionError": "log",
    "ReplayReport": "log",
    "replay_log": "log",
}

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


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value
