"""The exceptions of torchparam: the core raises them, the app maps them to exit codes.

The app (``python -m torchparam.run``) turns each into one line on stderr and an exit code:
:class:`ConfigError` (and :class:`CheckpointError`) 2, :class:`NumericalError` 3,
:class:`OutputError` 4. They subclass the built-in exception a caller would expect
(``ValueError``, ``FloatingPointError``, ``OSError``), so plain ``except ValueError`` still works.
"""

from __future__ import annotations


class TorchparamError(Exception):
    """Base class of every error torchparam raises on purpose."""


class ConfigError(TorchparamError, ValueError):
    """A value that cannot work; the message names the key, what was expected and what came.

    >>> raise ConfigError("explorer.beta must be a finite number >= 0, got -1.0")
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.beta must be a finite number >= 0, got -1.0
    """


class CheckpointError(ConfigError):
    """A checkpoint or run directory that cannot be read or trusted; the message names the file."""


class NumericalError(TorchparamError, FloatingPointError):
    """A value of the learning state became NaN or infinite; the message names tensor, run and step."""


class OutputError(TorchparamError, OSError):
    """An artifact could not be written (a full disk, a read-only folder); the message names the file."""
