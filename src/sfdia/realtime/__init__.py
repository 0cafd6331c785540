"""sfdia live on an SAE J1939 CAN bus: the monitor and the inline gateway.

=====================  =================================================================
module                 block
=====================  =================================================================
``sampler``            latest value per sensor held between messages, timeouts (FMI 9)
``encoder``            validated values back into the same parameter groups
``monitor``            the validation core: frames in -> scheme at its rate -> validated
                       frames and DM1 out (no bus, no threads)
``gateway``            in-place rewrite of accommodated parameters, failing open
``stats``              latency / deadline statistics (p50, p99, max, overruns)
``statuslog``          the status log streamed to disk in blocks, renamed at the end
``bus``                python-can buses (the one module that opens one)
``run``                the ``sfdia run`` loop: buses, pacing, threads, clean shutdown
=====================  =================================================================

The protocol (identifiers, codec, channels, FMI, DM1, transport, address claiming) is
:mod:`sfdia.j1939`; the simulated engine on a bus is :mod:`sfdia.plant.engine_bus`; the live
terminal view is :mod:`sfdia.cli.status`. Everything but ``bus`` and ``run`` works on plain
``(can_id, data)`` tuples and bus-clock times, so it is tested without a bus.
"""
