"""Every error geoal raises on purpose, under one base (BoTorch's ``exceptions/errors.py`` habit).

A `GeoalError` is the user's to fix: its message is one line naming the cause and the fix, and
the command line prints it without a traceback (exit status 2). Anything else is a bug.
Each class also derives from the builtin it refines, so ``except ValueError`` keeps working.
"""

from __future__ import annotations


class GeoalError(Exception):
    """Base of the errors a user can act on; the message says what to do."""


class ConfigError(GeoalError, ValueError):
    """A config that cannot be used; the message is one line naming the field and the rule."""


class DataError(GeoalError, ValueError):
    """Data that cannot be used; the message names the file or array and what to do."""


class CheckpointError(GeoalError, ValueError):
    """A model or round file that cannot be read back; the message names it and the fix."""


class CalibrationError(GeoalError, RuntimeError):
    """No α on the scanned grid satisfies eq. upal; the message gives the peak and the fix."""


class GeodesicError(GeoalError, RuntimeError):
    """A geodesic that cannot be computed (e.g. end points in disconnected graph components)."""


class DiskError(GeoalError, OSError):
    """A run file that cannot be written (disk full, quota, read-only); the message names the
    file and the fix. What was written before it is complete (`geoal.store.atomic_write`)."""


class RunError(GeoalError, ValueError):
    """A run folder that cannot be continued; the message names it and what to do."""


class TrackingError(GeoalError, ValueError):
    """An MLflow store that cannot be used; the message names it and what to do."""


class ServerError(GeoalError, ValueError):
    """A server the run needs (a Prefect API, a Dask scheduler) is missing or stopped
    answering; the message says how to start it and continue."""
