"""Disturbance observers: the FDO of the paper and the NDO it is compared with."""

from .base import Observer, ObserverInputs
from .fdo import FuzzyDisturbanceObserver
from .ndo import NonlinearDisturbanceObserver

__all__ = ["FuzzyDisturbanceObserver", "NonlinearDisturbanceObserver", "Observer", "ObserverInputs"]
