"""Calibration protocols as data: the shipped schedules and the loader for user-defined ones.

>>> from strapcal import protocols
>>> p = protocols.get("eighteen_position")
>>> len(p.steps)
18
>>> protocols.parse(protocols.dump(p), source="<roundtrip>") == p
True
"""

from __future__ import annotations

from strapcal.protocols.loader import STEP_KINDS, dump, get, names, parse, read
from strapcal.protocols.model import Protocol, Step, StepKind

__all__ = ["STEP_KINDS", "Protocol", "Step", "StepKind", "dump", "get", "names", "parse", "read"]
