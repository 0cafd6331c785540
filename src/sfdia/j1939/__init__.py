"""sfdia's SAE J1939 protocol library: identifiers, the parameter database, fault codes, logs.

=====================  =================================================================
module                 block
=====================  =================================================================
``ids``                29-bit identifiers, PGNs (match by PGN from any source address)
``codec``              parameters of our own DBC (``sfdia_j1939.dbc``): decode with the
                       error / not-available rules, per frame and vectorised over logs;
                       encode and rewrite in place
``channels``           sensor configuration <-> J1939 parameters, units (gauge boost)
``fmi``                failure mode identifier from the nature of a failure
``dm1`` / ``transport``  DM1 (and DM2 / DM3 / DM11) fault codes, BAM transport, the
                       periodic DM1 publisher
``address``            J1939-81 address claiming: the NAME, claim / contest / Cannot Claim
``pgn_names``          names of the parameter groups and source addresses of J1939-71 / -81
``published``          the DBC of what sfdia itself sends (``sfdia dbc``)
``logtable``           a CAN log decoded and resampled into a table of sensor channels
``loginfo``            what a CAN log carries (``sfdia info LOG``)
``logconfig``          a sensor configuration built from a CAN log (``sfdia config --from-log``)
=====================  =================================================================

Nothing here opens a bus or starts a thread: everything works on plain ``(can_id, data)`` tuples,
frame arrays and bus-clock times, so the live loop (:mod:`sfdia.realtime`), the offline
validation (:mod:`sfdia.evaluation.apply`), the simulated engine ECU
(:mod:`sfdia.plant.engine_bus`) and the log tools share one implementation. The CAN-log readers
(candump, .asc, .blf, .trc, .mf4) are below, in :mod:`sfdia.io.canlog`; see
``docs/architecture.md`` for the layers.
"""
