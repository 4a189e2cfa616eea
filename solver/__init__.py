"""tabletscreen's physics: the dDPC constitutive model and die-compaction simulators.

Free of file formats, campaigns and Dask; everything here takes and returns NumPy
arrays or xarray Datasets.
"""

from .dpc import DPCTable, describe_status, update
from .errors import ParameterError

__all__ = ["DPCTable", "ParameterError", "describe_status", "update"]
