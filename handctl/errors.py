"""The one error type a user sees.

Anything raised as :class:`HandctlError` is a problem with the user's input or environment
(a bad profile, an unknown object, a size the hand cannot take). The CLI turns it into one
line on stderr and exit code 2; everything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class HandctlError(Exception):
    """A user-facing error: one line, naming the bad value and what is allowed."""

    exit_code = 2


class ProfileError(HandctlError):
    """A hand profile file is missing, malformed or inconsistent."""


class ObjectSpecError(HandctlError):
    """An object description is unknown, malformed or cannot be grasped by this hand."""


class CommandError(HandctlError):
    """A motor command names an unknown motor or lies outside the allowed range."""
