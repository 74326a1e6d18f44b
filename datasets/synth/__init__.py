"""Synthetic ground-truth scenes rendered with Mitsuba 3."""

SYNTHESIZERS: list[type] = []
