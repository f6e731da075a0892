"""lzbench: a benchmark suite for LiDAR landing-zone detection for VTOL aircraft."""

__version__ = "0.1.0"

from lzbench.errors import DataError, LzbenchError, UnknownNameError  # noqa: E402
from lzbench.types import LZ, NON_LZ, UNLABELED, Crop, Frame, PointCloud  # noqa: E402

__all__ = [
    "LZ",
    "NON_LZ",
    "UNLABELED",
    "Crop",
    "DataError",
    "Frame",
    "LzbenchError",
    "PointCloud",
    "UnknownNameError",
    "__version__",
]
