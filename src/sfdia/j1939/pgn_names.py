"""Names of common SAE J1939 parameter groups, for reports (``sfdia info LOG``).

Acronyms and names as SAE J1939-71 / -73 / -21 / -81 give them, for the groups a heavy-duty
vehicle commonly sends; a group that is not listed is reported by its number (and as
"proprietary" in the proprietary ranges). The parameters sfdia decodes are in its DBC
(:mod:`sfdia.j1939.codec`); this table only names groups.
"""

from __future__ import annotations

#: PGN -> (acronym, name)
PGN_NAMES: dict[int, tuple[str, str]] = {
    0: ("TSC1", "Torque/Speed Control 1"),
    256: ("TC1", "Transmission Control 1"),
    57344: ("CM1", "Cab Message 1"),
    59392: ("ACKM", "Acknowledgment"),
    59904: ("RQST", "Request"),
    60160: ("TP.DT", "Transport Protocol, Data Transfer"),
    60416: ("TP.CM", "Transport Protocol, Connection Management"),
    60928: ("AC", "Address Claimed"),
    61440: ("ERC1", "Electronic Retarder Controller 1"),
    61441: ("EBC1", "Electronic Brake Controller 1"),
    61442: ("ETC1", "Electronic Transmission Controller 1"),
    61443: ("EEC2", "Electronic Engine Controller 2"),
    61444: ("EEC1", "Electronic Engine Controller 1"),
    61445: ("ETC2", "Electronic Transmission Controller 2"),
    61450: ("EGF1", "Engine Gas Flow Rate"),
    61452: ("ETC8", "Electronic Transmission Controller 8"),
    61454: ("AT1IG1", "Aftertreatment 1 Intake Gas 1"),
    61455: ("AT1OG1", "Aftertreatment 1 Outlet Gas 1"),
    64892: ("DPFC1", "Diesel Particulate Filter Control 1"),
    64914: ("EOI", "Engine Operating Information"),
    64916: ("EEC7", "Electronic Engine Controller 7"),
    64917: ("TRF2", "Transmission Fluids 2"),
    64931: ("EEC6", "Electronic Engine Controller 6"),
    64946: ("AT1IMG", "Aftertreatment 1 Intermediate Gas"),
    64947: ("AT1OG2", "Aftertreatment 1 Outlet Gas 2"),
    64948: ("AT1IG2", "Aftertreatment 1 Intake Gas 2"),
    64965: ("ECUID", "ECU Identification Information"),
    65098: ("ETC7", "Electronic Transmission Controller 7"),
    65110: ("AT1T1I", "Aftertreatment 1 Diesel Exhaust Fluid Tank 1 Information"),
    65132: ("TCO1", "Tachograph"),
    65170: ("EI", "Engine Information"),
    65188: ("ET2", "Engine Temperature 2"),
    65198: ("AIR1", "Air Supply Pressure"),
    65203: ("LFI", "Fuel Information (Liquid)"),
    65213: ("FD", "Fan Drive"),
    65215: ("EBC2", "Wheel Speed Information"),
    65217: ("VDHR", "High Resolution Vehicle Distance"),
    65226: ("DM1", "Active Diagnostic Trouble Codes"),
    65227: ("DM2", "Previously Active Diagnostic Trouble Codes"),
    65228: ("DM3", "Diagnostic Data Clear/Reset of Previously Active DTCs"),
    65235: ("DM11", "Diagnostic Data Clear/Reset for Active DTCs"),
    65242: ("SOFT", "Software Identification"),
    65243: ("EFL/P2", "Engine Fluid Level/Pressure 2"),
    65244: ("IO", "Idle Operation"),
    65245: ("TC", "Turbocharger"),
    65247: ("EEC3", "Electronic Engine Controller 3"),
    65248: ("VD", "Vehicle Distance"),
    65249: ("RC", "Retarder Configuration"),
    65250: ("TCFG", "Transmission Configuration"),
    65251: ("EC1", "Engine Configuration 1"),
    65252: ("SHUTDN", "Shutdown"),
    65253: ("HOURS", "Engine Hours, Revolutions"),
    65254: ("TD", "Time/Date"),
    65255: ("VH", "Vehicle Hours"),
    65256: ("VDS", "Vehicle Direction/Speed"),
    65257: ("LFC", "Fuel Consumption (Liquid)"),
    65258: ("VW", "Vehicle Weight"),
    65259: ("CI", "Component Identification"),
    65260: ("VI", "Vehicle Identification"),
    65261: ("CCSS", "Cruise Control/Vehicle Speed Setup"),
    65262: ("ET1", "Engine Temperature 1"),
    65263: ("EFL/P1", "Engine Fluid Level/Pressure 1"),
    65264: ("PTO", "Power Takeoff Information"),
    65265: ("CCVS", "Cruise Control/Vehicle Speed"),
    65266: ("LFE", "Fuel Economy (Liquid)"),
    65267: ("VP", "Vehicle Position"),
    65268: ("TIRE", "Tire Condition"),
    65269: ("AMB", "Ambient Conditions"),
    65270: ("IC1", "Inlet/Exhaust Conditions 1"),
    65271: ("VEP1", "Vehicle Electrical Power 1"),
    65272: ("TRF1", "Transmission Fluids 1"),
    65273: ("AI", "Axle Information"),
    65274: ("B", "Brakes"),
    65275: ("RF", "Retarder Fluids"),
    65276: ("DD", "Dash Display"),
    65277: ("A1", "Alternate Fuel 1"),
    65278: ("AWPP", "Auxiliary Water Pump Pressure"),
    65279: ("WFI", "Water in Fuel Indicator"),
}

PROPRIETARY_A = 61184  # PDU1, destination-specific
PROPRIETARY_A2 = 126720
PROPRIETARY_B = range(65280, 65536)  # PDU2, group extension chosen by the manufacturer


def pgn_name(pgn: int) -> tuple[str, str]:
    """(acronym, name) of a PGN; ("", "proprietary A/B") in those ranges, ("", "") if unknown."""
    if pgn in PGN_NAMES:
        return PGN_NAMES[pgn]
    if pgn in (PROPRIETARY_A, PROPRIETARY_A2):
        return "PropA", "Proprietary A"
    if pgn in PROPRIETARY_B or pgn - 65536 in PROPRIETARY_B:
        return "PropB", "Proprietary B"
    return "", ""


#: J1939 preferred source addresses (SAE J1939 appendix B) -> controller
SA_NAMES: dict[int, str] = {
    0: "Engine #1",
    1: "Engine #2",
    2: "Turbocharger",
    3: "Transmission #1",
    4: "Transmission #2",
    5: "Shift Console - Primary",
    11: "Brakes - System Controller",
    15: "Retarder, Engine #1",
    16: "Retarder, Driveline",
    17: "Cruise Control",
    23: "Instrument Cluster #1",
    33: "Body Controller",
    41: "Retarder, Exhaust, Engine #1",
    49: "Cab Controller - Primary",
    61: "Exhaust Emission Controller",
    249: "Off-board Diagnostic-Service Tool #1",
    250: "Off-board Diagnostic-Service Tool #2",
    251: "On-Board Data Logger",
    254: "Null Address",
    255: "Global",
}
