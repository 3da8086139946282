"""One root exception for everything prioctl raises on bad input.

Each subclass builds its own one-line message: what was wrong, where it was
(file, HDF5 path, key, sample index) and what would have been valid.  The CLI
prints ``str(error)`` and exits non-zero; it never shows a traceback for these.
"""

from __future__ import annotations

from collections.abc import Iterable


def _names(valid: Iterable[object]) -> str:
    return ", ".join(repr(v) for v in valid)


class PrioctlError(Exception):
    """Root of every error prioctl raises for bad input or bad files."""


class InvalidParameterError(PrioctlError, ValueError):
    """A parameter is outside its valid range.

    Message form (as scikit-learn's): ``The 'name' parameter of Owner must be
    <valid>. Got <value> instead.``
    """

    def __init__(self, name: str, owner: str, valid: str, value: object) -> None:
        self.name = name
        self.owner = owner
        self.valid = valid
        self.value = value
        super().__init__(
            f"The {name!r} parameter of {owner} must be {valid}. Got {value!r} instead."
        )


class ShapeMismatchError(PrioctlError, ValueError):
    """Arrays that must agree in shape do not."""

    def __init__(self, what: str, expected: object, got: object) -> None:
        self.what = what
        self.expected = expected
        self.got = got
        super().__init__(f"{what} must have shape {expected}. Got {got} instead.")


class UnknownNameError(PrioctlError, KeyError):
    """A name (site, joint, primitive, task component, ...) that does not exist."""

    def __init__(self, kind: str, name: object, valid: Iterable[object], where: str = "") -> None:
        self.kind = kind
        self.bad_name = name
        self.valid = list(valid)
        loc = f" in {where}" if where else ""
        super().__init__(f"Unknown {kind} {name!r}{loc}. Valid: {_names(self.valid)}.")

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return str(self.args[0])


class ModelError(PrioctlError):
    """A robot or scene description (MJCF) that cannot be loaded or is inconsistent."""


class PresetError(PrioctlError):
    """A preset (TOML) that is missing, unparsable or inconsistent with its robot."""
