"""The errors of measured data: :class:`DataError`, and the field error readers relocate."""

from __future__ import annotations

import numpy as np

SHOWN = 80
"""The longest value a message quotes whole [characters of its repr]; longer ones are cut."""


def shown(value) -> str:
    """``repr(value)``, cut to its first :data:`SHOWN` characters and its length when longer."""
    text = repr(value)
    if len(text) <= SHOWN:
        return text
    size = len(value) if isinstance(value, str) else len(text)
    return f"{text[: SHOWN - 20]}... ({size} characters)"


class DataError(ValueError):
    """A measured-data file, CSV or value is invalid: the message names where, the value and why."""


class FieldError(DataError):
    """A bad field of a Series or MeasuredData; readers relocate it to the file, row or option."""

    def __init__(self, field, value, why, index=None):
        value = value.item() if isinstance(value, np.generic) else value
        self.field, self.value, self.why, self.index = field, value, why, index
        at = "" if index is None else f"[{index}]"
        super().__init__(f"{field}{at} = {shown(value)}: {why}")
