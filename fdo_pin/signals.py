"""Named per-joint signals: what a controller or the simulator publishes at every sample."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Signal:
    """A per-joint signal (n values per sample): its name, unit and meaning."""

    name: str
    unit: str
    doc: str

