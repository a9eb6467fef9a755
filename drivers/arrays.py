"""Array type aliases shared by every crackwatch package.

One place for the numpy dtypes that the geometry passes between stages, so that a
signature reads `FloatArray` everywhere and means the same thing. Types only: no code.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]
