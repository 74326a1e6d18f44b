"""Synthetic ground-truth scenes rendered with Mitsuba 3 (``mvframe synth NAME``)."""

from __future__ import annotations

from .outdoor import OutdoorParams, OutdoorSynthesizer

SYNTHESIZERS: list[type] = [OutdoorSynthesizer]

__all__ = ["SYNTHESIZERS", "OutdoorParams", "OutdoorSynthesizer"]
