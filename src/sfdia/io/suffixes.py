"""The file types sfdia reads and writes, by suffix: the one owner of every suffix list.

The table registry of :mod:`sfdia.io.formats` registers its readers and writers for exactly
these suffixes, the CAN-log readers (:mod:`sfdia.io.canlog`) theirs, and every command checks its
files against them; nothing else spells a suffix list. A light module (no table stack), so the
command line can use it at import.

* tables: :data:`TABLE_FORMATS` (suffix → format), written: :data:`WRITABLE_SUFFIXES`, the suffix
  a format's new file gets: :data:`FORMAT_SUFFIX`;
* CAN frame logs: :data:`CAN_LOG_SUFFIXES` (candump text ``.log``, python-can's ``.asc``, ``.blf``,
  ``.trc``); an ``.mf4`` (:data:`MDF4`) holds CAN frames (a bus logger's) or a table of channels,
  and is read as the one or the other by what it holds;
* the logs ``sfdia validate`` reads: :data:`LOG_SUFFIXES`; the status log of ``sfdia run``:
  :data:`STATUS_LOG_SUFFIXES` (its streaming writer's formats); the summary of ``sfdia validate``:
  :data:`SUMMARY_SUFFIXES`.
"""

from __future__ import annotations

#: a table's suffix -> its format (:func:`sfdia.io.formats.read_table`)
TABLE_FORMATS: dict[str, str] = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet",
                                 ".mf4": "mf4", ".mdf": "mdf"}
#: tables sfdia writes (:func:`sfdia.io.formats.write_table`); MDF 3 (``.mdf``) is read only
WRITABLE_SUFFIXES = (".parquet", ".pq", ".csv", ".mf4")
#: the suffix of a new file of each written format (``sfdia validate --format``)
FORMAT_SUFFIX: dict[str, str] = {"parquet": ".parquet", "csv": ".csv", "mf4": ".mf4"}
#: MDF4: a table of channels or a bus logger's CAN frames
MDF4 = ".mf4"
#: tables that can only be tables (everything but MDF4)
TABLE_ONLY_SUFFIXES = tuple(s for s in TABLE_FORMATS if s != MDF4)

#: candump's text log (the format is sniffed from the content; ``.log`` is its usual suffix)
CANDUMP_SUFFIX = ".log"
#: CAN logs python-can reads, suffix -> its reader's name (MDF4 included: a bus log)
PYTHON_CAN_LOGS: dict[str, str] = {".asc": "asc", ".blf": "blf", ".trc": "trc", MDF4: "mf4"}
#: CAN frame logs that are only that (MDF4 may be a table)
CAN_LOG_SUFFIXES = (CANDUMP_SUFFIX, *(s for s in PYTHON_CAN_LOGS if s != MDF4))

#: what ``sfdia validate`` reads: a table or a CAN log
LOG_SUFFIXES = (*TABLE_ONLY_SUFFIXES, MDF4, *CAN_LOG_SUFFIXES)
#: the status log of ``sfdia run`` (streamed in blocks by sfdia.realtime.statuslog)
STATUS_LOG_SUFFIXES = (".parquet", ".csv", MDF4)
#: the summary of ``sfdia validate``: the JSON document, a CSV of episodes, a Parquet of logs
SUMMARY_SUFFIXES = (".json", ".csv", ".parquet")


def table_suffixes(fmt: str) -> tuple[str, ...]:
    """The suffixes of table format ``fmt`` (``"parquet"`` -> ``(".parquet", ".pq")``)."""
    return tuple(s for s, f in TABLE_FORMATS.items() if f == fmt)


__all__ = ["CANDUMP_SUFFIX", "CAN_LOG_SUFFIXES", "FORMAT_SUFFIX", "LOG_SUFFIXES", "MDF4",
           "PYTHON_CAN_LOGS", "STATUS_LOG_SUFFIXES", "SUMMARY_SUFFIXES", "TABLE_FORMATS",
           "TABLE_ONLY_SUFFIXES", "WRITABLE_SUFFIXES", "table_suffixes"]
