"""Measured data for calibration: the format of ``calibration/data/*.h5`` (docs/DATA.md).

- :mod:`jdem.data.format`: the model (:class:`Series`, :class:`MeasuredData`, the observables
  and units), every field checked on construction;
- :mod:`jdem.data.scales`: the formulas that scale a dimensionless series to SI units;
- :mod:`jdem.data.hdf5`: the file's reader and writer, and the lock of an update;
- :mod:`jdem.data.csv_import`: a series from CSV columns, or from repeat runs;
- :mod:`jdem.data.summary`: what ``jdem data show`` prints.
"""

from jdem.data.csv_import import import_csv, import_runs
from jdem.data.errors import DataError
from jdem.data.format import (
    COORDINATE_UNITS,
    FORMAT,
    FORMAT_VERSION,
    OBSERVABLES,
    UNITS,
    MeasuredData,
    Observable,
    Series,
)
from jdem.data.hdf5 import read_measured, updating, write_measured
from jdem.data.scales import MAX_SCALE_LENGTH, scale_factor, scale_symbols
from jdem.data.summary import summary

__all__ = [
    "COORDINATE_UNITS",
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_SCALE_LENGTH",
    "OBSERVABLES",
    "UNITS",
    "DataError",
    "MeasuredData",
    "Observable",
    "Series",
    "import_csv",
    "import_runs",
    "read_measured",
    "scale_factor",
    "scale_symbols",
    "summary",
    "updating",
    "write_measured",
]
