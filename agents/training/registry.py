"""The trainers of ``train.py --algorithm``: one registry, one line per trainer.

A trainer is a :class:`~agents.training.base.BaseTrainer` registered under its name;
``train.py`` (:mod:`agents.training.patrol`) looks every run's trainer up here and dispatches
through it (its checks, its automatic settings, its plan, its training). The built-in ones
are registered by :mod:`agents.training.patrol` (one :func:`register` line each); a new
trainer is one module with a ``BaseTrainer`` subclass plus one line::

    register(MyTrainer())

Importing this module imports no trainer (nor torch).
"""

from __future__ import annotations

from agents.training.base import BaseTrainer
from analytic.errors import ParameterError

__all__ = ["register", "registered", "trainer_names", "trainer_of", "unregister"]

#: name -> trainer, in registration order (the order ``--help`` lists them)
_TRAINERS: dict[str, BaseTrainer] = {}


def register(trainer: BaseTrainer, *, replace: bool = False) -> BaseTrainer:
    """Register ``trainer`` under ``trainer.name`` and return it.

    Raises
    ------
    ValueError
        For a trainer that is not a :class:`BaseTrainer`, an empty name or ``auto`` (the
        command line's own choice), or a name already registered (unless ``replace``).
    """
    if not isinstance(trainer, BaseTrainer):
        raise ValueError(f"trainer must be a BaseTrainer, got {trainer!r}")
    name = trainer.name
    if not isinstance(name, str) or not name.strip() or name != name.strip() or name == "auto":
        raise ValueError(f"trainer name must be a non-empty word other than 'auto', got "
                         f"{name!r}")
    if name in _TRAINERS and not replace:
        raise ValueError(f"a trainer named {name!r} is registered already")
    _TRAINERS[name] = trainer
    return trainer


def unregister(name: str) -> None:
    """Remove the trainer registered as ``name`` (``KeyError`` if there is none)."""
    del _TRAINERS[name]


def trainer_names() -> tuple[str, ...]:
    """The registered trainers' names, in registration order."""
    return tuple(_TRAINERS)


def registered() -> tuple[BaseTrainer, ...]:
    """The registered trainers, in registration order."""
    return tuple(_TRAINERS.values())


def trainer_of(name: str) -> BaseTrainer:
    """The trainer registered as ``name``.

    Raises
    ------
    ParameterError
        ``algorithm``, naming the value and the registered names.
    """
    try:
        return _TRAINERS[name]
    except (KeyError, TypeError):
        raise ParameterError("algorithm", f"algorithm must be one of "
                                          f"{('auto', *_TRAINERS)}, got {name!r}") from None
