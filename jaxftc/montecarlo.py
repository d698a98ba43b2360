"""Monte Carlo studies: the old import path of :mod:`jaxftc.studies`.

Every public name of :mod:`jaxftc.studies` and the private helpers of its modules that used to
live here (``_fingerprint``, ``_chunk_dataset``, ...) stay importable from
``jaxftc.montecarlo``.
"""

from __future__ import annotations

from jaxftc.studies import *  # noqa: F403
from jaxftc.studies import __all__  # noqa: F401
from jaxftc.studies.engine import (  # noqa: F401
    _chunk_dataset,
    _existing_chunk,
    _fingerprint,
    _mismatch,
    _read,
    _write_atomic,
)
from jaxftc.studies.report import _timing_line  # noqa: F401
from jaxftc.studies.report import save_figure as _save  # noqa: F401
from jaxftc.studies.setup import (  # noqa: F401
    _cast_floating,
    _channel_class,
    _check_settings,
    _check_study,
    _jsonable,
    _spec_of,
)
from jaxftc.studies.stats import _min_size, _quantile, _rel  # noqa: F401
