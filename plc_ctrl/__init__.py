"""plc-ctrl: control software for Programmable Locking Cell robots."""

__version__ = "0.1.0"
