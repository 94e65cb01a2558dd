"""Named per-joint signals: what a controller or the simulator publishes at every sample."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Signal:
    """A per-joint signal (n values per sample) a controller declares.

    ``name`` keys it in the record and the generated C header; ``label`` is its symbol in plot
    legends; ``topic`` names its run-log topic ``/fdo_pin/<controller>/<topic>`` and rerun entity.
    """

    name: str
    unit: str
    doc: str
    label: str
    topic: str

