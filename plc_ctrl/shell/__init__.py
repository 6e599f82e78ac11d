"""plcd's shell: the real-time daemon's two processes and what joins them.

The control process (``control.py``: the tick, the bus, the journal's durability, the reserved
``controlsock.py``) and the service process (``service.py``: the API, dry runs in
``dryrun_worker.py``, the event log, the recording, telemetry), joined by ``channel.py``; the
pacer and the loop's figures (``pacing.py``), its GC (``gc_policy.py``), one daemon a robot
(``lock.py``), the simulated robot in a process of its own (``simproc.py``).
"""
