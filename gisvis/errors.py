"""Exceptions and warnings of gisvis.

One root, :class:`GisvisError`; every leaf also subclasses the built-in exception
it resembles (as rasterio does), so ``except ValueError`` keeps working for
callers that do not know gisvis.
"""

__all__ = [
    "GisvisError",
    "InputFormatError",
    "EmptyInputError",
    "InputNotFoundError",
    "CRSError",
    "CoverageError",
    "NodataError",
    "ParameterError",
    "DegenerateGeometryError",
    "OutputExistsError",
    "OutputWriteError",
    "CheckpointError",
    "EphemerisError",
    "InsufficientSatellitesError",
    "MeasurementsFilteredError",
    "NonFiniteResultError",
    "GisvisWarning",
    "MeasurementsDroppedWarning",
    "ClippedWarning",
    "NodataWarning",
]


class GisvisError(Exception):
    """Root of every error gisvis raises on purpose."""


class InputFormatError(GisvisError, ValueError):
    """An input file is corrupt, truncated, or not in the expected format."""


class EmptyInputError(InputFormatError):
    """An input holds no usable data (no points, no rows)."""


class InputNotFoundError(InputFormatError, FileNotFoundError):
    """An input file does not exist (or is not a regular file)."""


class CRSError(GisvisError, ValueError):
    """A coordinate reference system is missing, invalid, or inconsistent."""


class CoverageError(GisvisError, ValueError):
    """A location lies outside the data (e.g. an observer outside the DSM)."""


class NodataError(CoverageError):
    """A computation needs a value where the raster holds nodata."""


class ParameterError(GisvisError, ValueError):
    """A parameter is out of its allowed range (``res <= 0``, bad step...)."""


class DegenerateGeometryError(GisvisError, ValueError):
    """Geometry that cannot be processed: collinear points, zero area."""


class OutputExistsError(GisvisError, FileExistsError):
    """An output exists and ``overwrite`` was not requested."""


class OutputWriteError(GisvisError, OSError):
    """An output cannot be written (unwritable folder, disk full...)."""


class CheckpointError(GisvisError, ValueError):
    """A resume checkpoint does not match the current parameters or inputs."""


class EphemerisError(GisvisError, ValueError):
    """An epoch/satellite has no valid ephemeris (orbit or clock)."""


class InsufficientSatellitesError(GisvisError, ValueError):
    """Too few usable satellites for a position solution."""


class MeasurementsFilteredError(EmptyInputError):
    """The measurement filters removed every epoch of a log (the message names the filter and its flag)."""


class NonFiniteResultError(GisvisError, ValueError):
    """A result holds NaN or infinity where a number must be written (the message names the field)."""


class GisvisWarning(UserWarning):
    """Base class of gisvis warnings, for ``warnings.filterwarnings``."""


class MeasurementsDroppedWarning(GisvisWarning):
    """The measurement filters removed > 20 % of a log's epochs or every row of a constellation."""


class ClippedWarning(GisvisWarning):
    """A request was clipped to the data extent."""


class NodataWarning(GisvisWarning):
    """Nodata cells were met and handled by the documented policy."""
