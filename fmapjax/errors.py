"""Exceptions a user can cause. Each names the file or argument at fault."""


class FmapjaxError(Exception):
    """Base class for every error fmapjax raises on bad input."""


class MeshError(FmapjaxError):
    """A mesh file is missing, unreadable or geometrically invalid."""


class InputError(FmapjaxError):
    """An array or argument handed to the library has the wrong shape or values."""


class DataError(FmapjaxError):
    """A dataset file (ground truth, split, alignment) is missing or malformed."""
