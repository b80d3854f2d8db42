"""Recorded flights: read PX4 ULog and CSV flight logs into quadfl's conventions, prove their frames.

:func:`read_flight` reads a log (:mod:`quadfl.flight.readers`) into a :class:`FlightLog`
(:mod:`quadfl.flight.log`: world z up, body FLU, the schema of a simulated log plus the flight's own
arrays); :func:`consistency_report` (:mod:`quadfl.flight.frames`) checks its frames from its own data;
:meth:`FlightLog.save` writes a quadfl log that ``load_log``, ``quadfl render`` and :func:`load_flight`
read.
"""

from quadfl.flight.frames import ConsistencyReport, consistency_report, px4_to_quadfl
from quadfl.flight.log import FLIGHT_ARRAYS, STATE_ARRAYS, FlightLog, FlightLogError, load_flight
from quadfl.flight.readers import BUILTIN_MAPS, ColumnMap, load_map, read_csv, read_flight, read_ulog

__all__ = [
    "FlightLog",
    "FlightLogError",
    "FLIGHT_ARRAYS",
    "STATE_ARRAYS",
    "load_flight",
    "read_flight",
    "read_ulog",
    "read_csv",
    "load_map",
    "ColumnMap",
    "BUILTIN_MAPS",
    "consistency_report",
    "ConsistencyReport",
    "px4_to_quadfl",
]
