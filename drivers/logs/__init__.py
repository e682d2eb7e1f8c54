"""Recorded logs: imutrack's own crash-safe CSV format and its Parquet twin, readers for public formats, open_log.

Every reader returns a Recording (imutrack units and frames; see recording.py);
``open_log(path)`` recognises the format from the content. Bad content raises
LogFormatError naming the file and line; a missing optional package (h5py, scipy, rosbags) raises
MissingDependencyError naming the extra to install.
"""

from imutrack.errors import LogFormatError, MissingDependencyError

from .capture import read_capture
from .csvlog import CsvLogWriter, read_imutrack_csv
from .detect import READERS, detect_format, open_log
from .parquetlog import read_parquet_log, write_parquet_log
from .recording import Recording

__all__ = [
    "CsvLogWriter",
    "LogFormatError",
    "MissingDependencyError",
    "READERS",
    "Recording",
    "detect_format",
    "open_log",
    "read_capture",
    "read_imutrack_csv",
    "read_parquet_log",
    "write_parquet_log",
]
