"""The imperative shell's I/O: CAN bus port, event log, journal."""
