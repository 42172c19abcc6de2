"""The warning categories of flexform-drake, so that a user can filter its messages::

    import warnings
    import flexform_drake as ff

    warnings.simplefilter("ignore", ff.TwinFallbackWarning)   # run interpreted without a word
    warnings.simplefilter("error", ff.FlexformWarning)        # or make every library warning an error
"""

from __future__ import annotations

__all__ = ["FlexformWarning", "TwinCacheWarning", "TwinFallbackWarning"]


class FlexformWarning(UserWarning):
    """Base class of every warning flexform-drake issues."""


class TwinFallbackWarning(FlexformWarning):
    """No compiled twin could be made (no C compiler, a failed compilation, a system the twin cannot
    read): the interpreted diagram runs instead, with the same results, more slowly. The message
    says why."""


class TwinCacheWarning(FlexformWarning):
    """The twin's library cache needed repair: a cached library that would not load was rebuilt,
    or the cache directory is unusable and the library was compiled into a temporary directory."""
