"""Errors that rkbcal turns into one clear line and exit code 2."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: a case file, a CSV, a dump, a missing engine, out-of-range physics.

    The message names the file, the field, the value and what is allowed, so the
    CLI can print it as one line.
    """

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None):
        self.message = message  # without the file and field prefix
        self.file = file
        self.field = field
        prefix = ""
        if file:
            prefix += f"{file}: "
        if field:
            prefix += f"{field}: "
        super().__init__(prefix + message)
