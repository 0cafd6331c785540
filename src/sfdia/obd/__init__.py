"""sfdia on a car's OBD-II diagnostic port, live: ask, decode, validate (monitor only).

=====================  =================================================================
module                 block
=====================  =================================================================
``pids``               SAE J1979 service 01: PID formulas, sensor names, requests,
                       responses (multi-PID, negative), supported-PID bitmaps
``link``               asking a car: ISO 15765-4 over CAN through ``can-isotp``
                       (functional 0x7DF, answers 0x7E8…0x7EF), or an ELM327 adapter
                       through the ``obd`` package
``ecu``                a simulated engine ECU answering service 01 from a logged trip
``live``               ``sfdia run --obd``: the polling loop feeding the scheme, its
                       latencies, timeouts and status log
=====================  =================================================================

Only listen-and-ask: sfdia never rewrites anything on a car's diagnostic port (no gateway).
Background: ``../shared/docs/obd-live.md``; use: ``docs/obd-live.md``.
"""
