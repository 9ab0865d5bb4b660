"""Atomic file writes: the whole new file appears under its name, or nothing changes.

Every helper writes to a fresh temporary file in the target's own folder (so that the final
``os.replace`` is a rename within one file system, atomic on POSIX and Windows) and renames it
over the target only once it is complete. On any exception, ``KeyboardInterrupt`` included,
the temporary file is removed and the exception propagates; an existing target is left as it
was. Temporary names are ``.<name>.<pid>.<random>.tmp<suffix>``: hidden, unique per process
and call, and never the target's own name.

The files get the usual permissions of the process's umask (the temporary file is created by
an ordinary exclusive ``open``, not by ``tempfile.mkstemp``, whose files are private, 0600).
No helper creates missing folders: that is the caller's choice.

Durability: before the rename the temporary file is flushed to disk (``fsync``), and after it
the folder is, so that a crash or power cut right after a write leaves either the old file or
the whole new one, never an empty file under the target's name. A process killed between
creating its temporary file and the rename leaves that file behind;
:func:`remove_stale_temporaries` removes such leftovers of processes that no longer run.
"""

from __future__ import annotations

import contextvars
import json
import os
import re
import stat
import uuid
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

__all__ = [
    "JOURNAL",
    "MAX_JSON_DEPTH",
    "MAX_PID",
    "MAX_SCAN_ENTRIES",
    "FileLimitError",
    "FolderUpdate",
    "atomic_path",
    "check_interrupted_update",
    "check_json_depth",
    "finish_interrupted_update",
    "folder_update",
    "fsync_folder",
    "links_in",
    "loads_json_bounded",
    "read_bytes_bounded",
    "remove_stale_temporaries",
    "save_figure_atomic",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]

#: what the helpers accept as a path
StrPath = str | os.PathLike[str]


class SupportsSavefig(Protocol):
    """A matplotlib ``Figure`` as far as :func:`save_figure_atomic` uses it."""

    def savefig(self, fname: Any, **kwargs: Any) -> Any: ...


@contextmanager
def atomic_path(path: StrPath, *, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it over ``path``.

    The body must create the file at the yielded path (for writers that want a file name, such
    as Stable-Baselines3's ``model.save``). When the body returns, the file is moved over
    ``path`` with ``os.replace``; when it raises, the file (if any) is removed and the
    exception propagates. ``suffix`` ends the temporary name, for writers that pick a format
    from it (``".zip"``, ``".png"``).
    """
    target = Path(path)
    temporary = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp{suffix}")
    update = _active_update(target)
    try:
        yield temporary
        _fsync_file(temporary)
        if update is not None:  # staged: renamed into place when the update commits
            update.stage(temporary, target)
            return
        os.replace(temporary, target)
        fsync_folder(target.parent)
    except BaseException:
        if os.path.lexists(temporary):
            os.unlink(temporary)
        raise


#: the temporary names :func:`atomic_path` makes; group 1 is the writer's process id
_TEMPORARY = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{32}\.tmp[^/]*$")


def _fsync_file(path: Path) -> None:
    """Flush a written file's data to disk (the body may have written it by name)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_folder(folder: StrPath) -> None:
    """Flush a folder's entries (a rename or a new file in it) to disk, where the OS allows it.

    Windows cannot open a folder for ``fsync``; there the rename's durability is the file
    system's business, and this does nothing.
    """
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems do not support fsync on folders
    finally:
        os.close(fd)


#: the largest process id a system gives (Linux's ``pid_max`` is at most 2**22); a
#: temporary whose name holds another number was not written by this module
MAX_PID = 1 << 22


def _temporary_pid(name: str) -> int | None:
    """The writer's process id in a temporary name of :func:`atomic_path`, or ``None`` when
    ``name`` is not one (another pattern, or a number no process can have: 0, > MAX_PID)."""
    match = _TEMPORARY.match(name)
    if match is None or len(match.group(1)) > len(str(MAX_PID)):
        return None  # the length first: int() of a 10,000-digit name is slow
    pid = int(match.group(1))
    return pid if 1 <= pid <= MAX_PID else None


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    except OSError:
        return False
    return True


def remove_stale_temporaries(folder: StrPath) -> list[Path]:
    """Remove the temporary files :func:`atomic_path` left in ``folder`` when killed.

    Only files named like this module's temporaries whose writing process no longer runs are
    removed (a live writer's file is left alone); a name whose process id no system gives
    (0, or above :data:`MAX_PID`) is not this module's and is left alone too. Returns the
    removed paths.
    """
    removed: list[Path] = []
    base = Path(folder)
    if not base.is_dir() or os.path.lexists(base / JOURNAL):
        return removed  # a committed update's staged files: finish_interrupted_update's
    for entry in base.iterdir():
        pid = _temporary_pid(entry.name)
        if pid is not None and entry.is_file() and not _process_alive(pid):
            try:
                entry.unlink()
            except FileNotFoundError:
                continue
            removed.append(entry)
    return removed


def write_bytes_atomic(path: StrPath, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return ``path`` as a :class:`~pathlib.Path`."""
    with atomic_path(path) as temporary, open(temporary, "xb") as stream:
        stream.write(data)
    return Path(path)


def write_text_atomic(path: StrPath, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` (encoded with ``encoding``, no newline translation) atomically."""
    return write_bytes_atomic(path, text.encode(encoding))


def write_json_atomic(path: StrPath, obj: Any, *, indent: int | None = 2, allow_nan: bool = True,
                      default: Callable[[Any], Any] | None = None) -> Path:
    """Write ``json.dumps(obj, ...)`` and a final newline to ``path`` atomically.

    ``indent``, ``allow_nan`` and ``default`` go to :func:`json.dumps`; with
    ``allow_nan=False`` a NaN or infinity raises ``ValueError`` before anything is written.
    """
    text = json.dumps(obj, indent=indent, allow_nan=allow_nan, default=default)
    return write_text_atomic(path, text + "\n")


def save_figure_atomic(fig: SupportsSavefig, path: StrPath, **savefig_kwargs: Any) -> Path:
    """``fig.savefig`` to ``path`` atomically; ``savefig_kwargs`` go to ``savefig``.

    The format is taken from ``path``'s extension (``.png`` -> ``"png"``) unless
    ``savefig_kwargs`` name one, since the temporary file's name would not tell matplotlib.
    The figure is not closed.
    """
    target = Path(path)
    if target.suffix and "format" not in savefig_kwargs:
        savefig_kwargs["format"] = target.suffix[1:].lower()
    with atomic_path(target, suffix=target.suffix) as temporary:
        fig.savefig(temporary, **savefig_kwargs)
    return target


# ----------------------------------------------------------------------------- bounded reads
#: deepest JSON nesting read back (ours are a few levels deep); deeper is refused up front,
#: before ``json.loads`` could hit Python's recursion limit
MAX_JSON_DEPTH = 64


class FileLimitError(ValueError):
    """A file or JSON text over a size or nesting limit (refused before it is decoded)."""


def read_bytes_bounded(path: StrPath, max_bytes: int) -> bytes:
    """The bytes of the regular file ``path``, refused when it holds more than ``max_bytes``.

    The size is checked from the open file before reading (so a file that grows meanwhile is
    still read only up to the limit), and a symbolic link is not followed.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileLimitError(f"{path}: not a regular file")
        if info.st_size > max_bytes:
            raise FileLimitError(f"{path}: {info.st_size} bytes, more than the {max_bytes} "
                                 f"allowed")
        with os.fdopen(os.dup(fd), "rb") as stream:
            data = stream.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise FileLimitError(f"{path}: more than the {max_bytes} bytes allowed")
    return data


def check_json_depth(text: str | bytes, max_depth: int = MAX_JSON_DEPTH) -> None:
    """Raise :class:`FileLimitError` when ``text`` nests arrays/objects deeper than ``max_depth``.

    A linear scan of the brackets outside strings; it does not check that the text is JSON.
    """
    data = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
    # strings (with their escapes) cannot hold a structural bracket: blank them out first
    stripped = _JSON_STRING.sub(b'""', data)
    depth = 0
    deepest = 0
    for byte in stripped.translate(None, _NOT_BRACKETS):
        if byte in (0x5B, 0x7B):  # [ {
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > max_depth:
                    raise FileLimitError(f"nested more than {max_depth} levels deep")
        else:
            depth -= 1


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"', re.DOTALL)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number (strict JSON has no NaN or infinity)")


def loads_json_bounded(text: str | bytes, max_depth: int = MAX_JSON_DEPTH, *,
                       allow_nan: bool = False) -> Any:
    """``json.loads(text)`` after :func:`check_json_depth`; ``NaN``/``Infinity`` refused.

    Raises
    ------
    FileLimitError
        Nested deeper than ``max_depth``.
    ValueError
        Not JSON (``json.JSONDecodeError``), or a NaN / infinity constant without
        ``allow_nan``.
    """
    check_json_depth(text, max_depth)
    if allow_nan:
        return json.loads(text)
    return json.loads(text, parse_constant=_refuse_constant)


# ----------------------------------------------------------------------------- links
#: most entries :func:`links_in` looks at; a folder with more is refused, not half scanned
MAX_SCAN_ENTRIES = 100_000


def links_in(folder: StrPath, *, max_entries: int | None = None) -> list[Path]:
    """Symbolic links inside ``folder`` (at any depth, not following them); ``folder`` itself
    may be a link.

    Raises
    ------
    FileLimitError
        ``folder`` holds more than ``max_entries`` entries (default :data:`MAX_SCAN_ENTRIES`):
        the rest was not looked at, so an answer would not be known to be complete.
    """
    limit = MAX_SCAN_ENTRIES if max_entries is None else max_entries
    found: list[Path] = []
    seen = 0
    for root, dirs, names in os.walk(folder, followlinks=False):
        for name in (*dirs, *names):
            seen += 1
            if seen > limit:
                raise FileLimitError(f"{folder}: more than {limit} entries (files and "
                                     f"folders at any depth), too many to check for links")
            path = Path(root) / name
            if path.is_symlink():
                found.append(path)
    return found


# ----------------------------------------------------------------------------- folder updates
#: the journal of a folder update being committed (see :class:`FolderUpdate`)
JOURNAL = ".update-journal.json"
_JOURNAL_FORMAT = "fence-patrol-update/1"
_UPDATES: contextvars.ContextVar[tuple[FolderUpdate, ...]] = contextvars.ContextVar(
    "folder_updates", default=())


def _active_update(target: Path) -> FolderUpdate | None:
    for update in reversed(_UPDATES.get()):
        if update.owns(target):
            return update
    return None


class FolderUpdate:
    """Several files of one folder replaced (or removed) together: all of them, or none.

    Inside :func:`folder_update`, every atomic write of this module into the folder is staged
    (written completely to its temporary file and flushed, but not renamed), and
    :meth:`remove` stages a removal. :meth:`commit` then writes a journal listing every
    rename and removal (atomically), applies them and deletes the journal. A crash before the
    journal is written leaves the folder as it was (the staged temporaries are removed as
    stale later); a crash after it is finished by :func:`finish_interrupted_update`, which the
    next writer runs first. So a reader never sees a mix of old and new files once the folder
    has been recovered, and a failure before the commit changes nothing.
    """

    def __init__(self, folder: StrPath) -> None:
        self.folder = Path(folder)
        self._real = os.path.realpath(self.folder)
        self._renames: dict[str, str] = {}  # target name -> temporary name
        self._removals: list[str] = []
        self.done = False

    def owns(self, target: Path) -> bool:
        """Whether ``target`` is a file directly inside this update's folder."""
        return os.path.realpath(target.parent) == self._real

    def stage(self, temporary: Path, target: Path) -> None:
        """Record a complete temporary file to rename over ``target`` on commit."""
        if self.done:
            raise RuntimeError("this folder update is already committed")
        old = self._renames.get(target.name)
        if old is not None:  # written twice: the later file wins
            (self.folder / old).unlink(missing_ok=True)
        self._renames[target.name] = temporary.name
        if target.name in self._removals:
            self._removals.remove(target.name)

    def remove(self, name: str) -> None:
        """Remove the file ``name`` of the folder on commit (nothing if it does not exist)."""
        if self.done:
            raise RuntimeError("this folder update is already committed")
        if "/" in name or name in (".", ".."):
            raise ValueError(f"remove: {name!r} is not a file name of the folder")
        old = self._renames.pop(name, None)
        if old is not None:
            (self.folder / old).unlink(missing_ok=True)
        if name not in self._removals:
            self._removals.append(name)

    def abort(self) -> None:
        """Drop every staged file; the folder is left as it was."""
        for temporary in self._renames.values():
            (self.folder / temporary).unlink(missing_ok=True)
        self._renames.clear()
        self._removals.clear()
        self.done = True

    def commit(self) -> None:
        """Apply every staged rename and removal, as one step that survives a crash."""
        if self.done:
            raise RuntimeError("this folder update is already committed")
        if not self._renames and not self._removals:
            self.done = True
            return
        journal = {"format": _JOURNAL_FORMAT,
                   "renames": [[tmp, name] for name, tmp in self._renames.items()],
                   "removals": list(self._removals)}
        text = json.dumps(journal, allow_nan=False) + "\n"
        # the journal itself: the one atomic step that commits the update
        with atomic_path(self.folder / JOURNAL) as temporary, open(temporary, "x") as stream:
            stream.write(text)
        self.done = True
        _apply_journal(self.folder, journal)


def _apply_journal(folder: Path, journal: dict[str, Any]) -> None:
    for temporary, name in journal["renames"]:
        source = folder / temporary
        if os.path.lexists(source):
            os.replace(source, folder / name)
    for name in journal["removals"]:
        target = folder / name
        if target.is_symlink() or target.is_file():
            target.unlink()
    fsync_folder(folder)
    (folder / JOURNAL).unlink(missing_ok=True)
    fsync_folder(folder)


def _plain_name(value: object) -> bool:
    return (isinstance(value, str) and 0 < len(value) <= 255 and "/" not in value
            and "\x00" not in value and value not in (".", "..") and value != JOURNAL)


def check_interrupted_update(folder: StrPath, removable: Collection[str] = ()
                             ) -> dict[str, Any] | None:
    """The journal of an update of ``folder`` that a crash interrupted, checked; nothing is
    changed (``None`` when there is none).

    A journal is only replayed when it could have been written by :meth:`FolderUpdate.commit`
    of this project: every rename moves a temporary of :func:`atomic_path` made for its
    target (``.<name>.<pid>.<hex>.tmp``) onto that target, and every removal names such a
    temporary or one of ``removable`` (the files the folder's updates remove, such as an old
    report). Anything else, a hand-made journal naming ``checkpoint.safetensors`` for removal
    say, is refused.

    Raises
    ------
    ValueError
        Naming the journal and its first bad entry.
    """
    path = Path(folder) / JOURNAL
    if not os.path.lexists(path):
        return None
    try:
        journal = loads_json_bounded(read_bytes_bounded(path, 1 << 20), 4)
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a journal of an update ({err})") from None
    ok = (isinstance(journal, dict) and journal.get("format") == _JOURNAL_FORMAT
          and isinstance(journal.get("renames"), list) and isinstance(journal.get("removals"),
                                                                      list))
    if not ok:
        raise ValueError(f"{path}: not a journal of an update (bad entries)")
    fix = "nothing was changed; remove the journal if no update of this project wrote it"
    for pair in journal["renames"]:
        good = (isinstance(pair, list) and len(pair) == 2 and _plain_name(pair[0])
                and _plain_name(pair[1]) and _temporary_pid(pair[0]) is not None
                and pair[0].startswith(f".{pair[1]}."))
        if not good:
            raise ValueError(f"{path}: not a journal of an update (the rename {_short(pair)} "
                             f"is not of a temporary file onto its own target); {fix}")
    allowed = set(removable)
    for name in journal["removals"]:
        if not _plain_name(name) or (name not in allowed and _temporary_pid(name) is None):
            mine = "".join(f", {other}" for other in sorted(allowed))
            raise ValueError(f"{path}: names {_short(name)} for removal, but an update of this "
                             f"folder removes only its temporary files{mine}; {fix}")
    return journal


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def finish_interrupted_update(folder: StrPath, removable: Collection[str] = ()) -> bool:
    """Finish a :class:`FolderUpdate` of ``folder`` that a crash stopped after its commit.

    Returns whether there was one. The journal is checked first
    (:func:`check_interrupted_update`: renames of this module's temporaries onto their own
    targets, removals of temporaries or of ``removable`` names only); a journal that is not
    one raises :class:`ValueError` naming it, and nothing is changed.
    """
    journal = check_interrupted_update(folder, removable)
    if journal is None:
        return False
    _apply_journal(Path(folder), journal)
    return True


@contextmanager
def folder_update(folder: StrPath) -> Iterator[FolderUpdate]:
    """Stage every atomic write into ``folder`` made inside the block; commit them at its end.

    An exception inside the block (``KeyboardInterrupt`` included) drops the staged files and
    propagates; the folder is unchanged.
    """
    update = FolderUpdate(folder)
    if _active_update(Path(folder) / JOURNAL) is not None:
        raise RuntimeError(f"{folder}: an update of this folder is already open")
    token = _UPDATES.set((*_UPDATES.get(), update))
    try:
        yield update
    except BaseException:
        _UPDATES.reset(token)
        update.abort()
        raise
    _UPDATES.reset(token)
    try:
        update.commit()
    except BaseException:
        if not os.path.lexists(Path(folder) / JOURNAL):
            update.abort()
        raise
