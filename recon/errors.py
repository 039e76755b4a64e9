"""The project's error hierarchy (docs/errors.md): every expected failure raises a FirerigError.

It lives in recon, the package every other one may import (recon imports none of the others), and is
re-exported by pipeline.errors. The command line turns FirerigError, and only it, into one line
``firerig: error: ...`` and exit status 2; anything else is a bug (exit 1 with the traceback).

Subclasses also derive from ValueError (bad input) or RuntimeError (a device or resource refused), so
code that caught those before keeps working.
"""

from __future__ import annotations


class FirerigError(Exception):
    """An expected failure: the message is one line naming the file, key or option and what is wrong."""


class InputError(FirerigError, ValueError):
    """An unusable input file or folder (take, density file, camera models, manifest)."""


class OptionError(FirerigError, ValueError):
    """A command-line or reconstruction option of the wrong type or out of range."""


class OutputError(FirerigError, ValueError):
    """An output path that would harm an input or overwrite a file of another kind."""


class ResourceError(FirerigError, RuntimeError):
    """A request the machine cannot serve (memory), refused before it is attempted."""
