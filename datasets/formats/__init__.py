"""Capture formats: adapters that read them into scenes and exporters that write them."""

ADAPTERS: list[type] = []
EXPORTERS: list[type] = []
