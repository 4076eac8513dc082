"""Calibration protocols as data: the shipped schedules and the loader for user-defined ones."""

from __future__ import annotations

from strapcal.protocols.model import Protocol, Step, StepKind

__all__ = ["Protocol", "Step", "StepKind"]
