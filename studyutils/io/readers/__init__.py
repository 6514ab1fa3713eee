"""Readers for real multibeam swath files (see :mod:`studyutils.io.readers.xtf`)."""

from studyutils.io.readers.xtf import *  # noqa: F401,F403
from studyutils.io.readers.xtf import Swath, _level, _resample  # noqa: F401
