"""The error the public functions raise for bad input.

:class:`ParameterError` is a ``ValueError`` that also carries the name of the parameter it is
about, so that a command line can name the flag without reading the message.
"""

from __future__ import annotations

from typing import Any


class ParameterError(ValueError):
    """Bad value for one named parameter.

    Parameters
    ----------
    parameter : str
        The Python name of the parameter (``"penetration_time"``, ``"d"``, ``"learning_rate"``).
    message : str
        The whole message; by convention it starts with the parameter's name.
    """

    def __init__(self, parameter: str, message: str) -> None:
        super().__init__(message)
        self.parameter = parameter

    def __reduce__(self) -> tuple[Any, ...]:
        # BaseException pickles as ``cls(*self.args)``, and ``args`` holds only the message:
        # a worker's error would fail to unpickle (BrokenProcessPool, Ray's tracebacks)
        return type(self), (self.parameter, str(self)), self.__dict__


class CallOrderError(ParameterError, RuntimeError):
    """A call made in the wrong state, such as an env's ``step`` before ``reset`` or after its
    episode ended.

    A :class:`ParameterError` (so a ``ValueError``, like every bad input at a public boundary)
    naming the argument of the call; also a ``RuntimeError``, which these calls raised before.
    """
