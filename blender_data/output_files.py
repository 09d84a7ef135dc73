# SPDX-License-Identifier: GPL-3.0-or-later
"""The files a run writes: checked before any solve, written under hidden names, then renamed.

A reader never sees half a file: each is written under a hidden temporary name in its final
folder (:func:`hidden_temporary_file`) and renamed into place. The files of one run (a .blend and
the point caches it plays) are renamed together by :func:`commit`: all of them or, on any
failure, none, the files they replace put back. SIGINT and SIGTERM wait while a temporary file
is made or the renames are done (:func:`signals_held`): a run stopped by either leaves the
folders as they were, or as a complete run leaves them, and never a hidden file.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import bpy

from .errors import CannotWriteError, Problem

HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def signals_held() -> Iterator[list[int]]:
    """SIGINT and SIGTERM wait until the block is done, then act as they would have.

    Yields the list of signals that arrived meanwhile (the block may look: :func:`commit`
    undoes its renames when one came before it was done). Only the main thread receives
    signals; elsewhere, and for a signal whose handler Python did not install (Blender's own),
    nothing is held.
    """
    caught: list[int] = []
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for number in HELD_SIGNALS:
            handler = signal.getsignal(number)
            if handler is not None:
                previous[number] = signal.signal(number, lambda n, _frame: caught.append(n))
    try:
        yield caught
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
        if caught:
            signal.raise_signal(caught[0])


# Every hidden temporary file made and not yet renamed into place or removed: whoever stops
# part way (an exception, a signal between two statements) leaves none behind by calling
# remove_temporaries() on the way out, whatever the code that made them had got to.
_temporaries: set[Path] = set()


def hidden_temporary_file(final_path: Path, suffix: str = ".partial") -> tuple[int, Path]:
    """A new hidden file beside ``final_path`` to write and then rename onto it.

    Returns an open OS-level handle and the path; call :func:`done_with` once it is renamed or
    removed. The file gets the permissions a plain ``open()`` would give it (``mkstemp`` makes
    it private to the user).
    """
    with signals_held():
        handle, name = tempfile.mkstemp(
            dir=final_path.parent, prefix=f".{final_path.name}.", suffix=suffix
        )
        _temporaries.add(Path(name))
    mask = os.umask(0o022)
    os.umask(mask)
    os.chmod(name, 0o666 & ~mask)
    return handle, Path(name)


def done_with(temporary: Path) -> None:
    """``temporary`` was renamed into place or removed."""
    _temporaries.discard(temporary)


def remove_temporaries() -> None:
    """Remove every hidden temporary file that is still there (see ``_temporaries``)."""
    with signals_held():
        while _temporaries:
            _temporaries.pop().unlink(missing_ok=True)


# What this module names its hidden files (``.<name>.<random><suffix>`` beside ``<name>``).
HIDDEN_SUFFIXES = (".partial", ".partial.blend", ".previous", ".probe")


@contextmanager
def claimed(paths: dict[str, Path]) -> Iterator[None]:
    """Hold every file this run writes (what each is, to its path) until the block ends.

    Another process holding one of them is refused with :class:`CannotWriteError`: two runs
    writing one output would both report success and leave whichever renamed last. Each
    claim is an OS lock on a hidden ``.<name>.lock`` beside the file, which the system
    releases whenever the process ends, even by SIGKILL. Once a file is held, hidden files
    beside it that an earlier, killed run left (partial or set-aside copies) are removed.
    """
    held: list[tuple[int, Path]] = []
    try:
        for what, path in paths.items():
            held.append(_lock(path, what))
            for pattern in (f".{glob.escape(path.name)}.*{suffix}" for suffix in HIDDEN_SUFFIXES):
                for stale in path.parent.glob(pattern):
                    if stale not in _temporaries:
                        stale.unlink(missing_ok=True)
        yield
    finally:
        for handle, lock in reversed(held):
            _unlock(handle, lock)


def _lock(path: Path, what: str) -> tuple[int, Path]:
    lock = path.with_name(f".{path.name}.lock")
    while True:
        try:
            handle = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as error:
            raise CannotWriteError(f"cannot lock the {what} '{path}': {error.strerror}") from None
        if not _try_lock(handle):
            os.close(handle)
            raise CannotWriteError(
                f"another run is writing the {what} '{path}' (it holds '{lock.name}'): "
                "wait for it, or give this run another file"
            )
        try:  # the holder before may have removed the file between our open and our lock
            if os.stat(lock).st_ino == os.fstat(handle).st_ino:
                return handle, lock
        except FileNotFoundError:
            pass
        os.close(handle)


def _try_lock(handle: int) -> bool:
    try:
        if os.name == "nt":
            import msvcrt

            msvcrt.locking(handle, msvcrt.LK_NBLCK, 1)
        else:
            import fcntl

            fcntl.lockf(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


def _unlock(handle: int, lock: Path) -> None:
    # Removed while still held (POSIX), so that no other process locks a file about to go.
    if os.name != "nt":
        lock.unlink(missing_ok=True)
    os.close(handle)
    if os.name == "nt":
        try:
            lock.unlink(missing_ok=True)
        except OSError:  # another process has it open: it removes it in turn
            pass


def make_folders(paths: dict[str, Path]) -> list[Path]:
    """Make every missing folder the files (what each is, to its path) go into; returns the
    folders made, outermost first. A path under an existing file is left to
    :func:`path_problem` to name."""
    made: list[Path] = []
    for path in paths.values():
        missing = [f for f in [path.parent, *path.parent.parents] if not f.exists()]
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:  # made meanwhile by another run
                continue
            except OSError:
                break
            made.append(folder)
    return made


def remove_empty_folders(folders: Sequence[Path]) -> None:
    """Remove those of ``folders`` (from :func:`make_folders`) that are still empty."""
    for folder in reversed(folders):
        try:
            folder.rmdir()
        except OSError:  # not empty (a report went in), or gone
            pass


def path_problem(path: Path, what: str) -> Problem | None:
    """Can a file be written at ``path`` (the ``what``: "output", "report"...)?

    Its folder must exist, the path must not be a folder, and a file must be creatable there:
    one is made and removed again, which also answers on read-only disks and network shares,
    where permission bits say nothing.
    """
    folder = path.parent
    if not folder.is_dir():
        return Problem(f"no folder '{folder}' for the {what} '{path.name}'", CannotWriteError)
    if path.is_dir():
        return Problem(f"the {what} '{path}' is a folder", CannotWriteError)
    try:
        with signals_held():
            handle, probe = hidden_temporary_file(path, ".probe")
            os.close(handle)
            probe.unlink()
            done_with(probe)
    except OSError as error:
        return Problem(
            f"cannot write the {what} into '{folder}': {error.strerror}", CannotWriteError
        )
    return None


def shared_path_problem(paths: dict[str, Path]) -> Problem | None:
    """Would two of the files (what each is, to its path) be one file?"""
    seen: dict[str, str] = {}
    for what, path in paths.items():
        key = os.path.normcase(os.path.abspath(path)).casefold()
        if key in seen:
            return Problem(
                f"the {what} '{path}' is also the {seen[key]}: give them files of their own",
                CannotWriteError,
            )
        seen[key] = what
    return None


def save_blend_copy(path: Path) -> Path:
    """Save the open file as a hidden temporary file beside ``path``, for :func:`commit`.

    The open file stays what it was (a copy is saved, paths remapped to the new folder), no
    ``.blend1`` is made beside the temporary file, and Blender's line naming the temporary file
    is not printed. On any failure the temporary file is removed.
    """
    with signals_held():
        handle, temporary = hidden_temporary_file(path, ".partial.blend")
        os.close(handle)
    filepaths = bpy.context.preferences.filepaths
    save_version = filepaths.save_version
    filepaths.save_version = 0
    try:
        with _standard_output_silenced():
            bpy.ops.wm.save_as_mainfile(
                filepath=str(temporary), check_existing=False, copy=True, relative_remap=True
            )
    except RuntimeError as error:
        _remove(temporary)
        lines = [line.strip() for line in str(error).splitlines() if line.strip()]
        reason = lines[0] if lines else "Blender could not save it"
        raise CannotWriteError(f"Cannot save '{path}': {reason}") from None
    except BaseException:
        _remove(temporary)
        raise
    finally:
        filepaths.save_version = save_version
    return temporary


@contextmanager
def _standard_output_silenced() -> Iterator[None]:
    """Blender prints to the process's standard output itself (not through ``sys.stdout``)."""
    sys.stdout.flush()
    try:
        kept = os.dup(1)
    except OSError:  # no standard output to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as nowhere:
            os.dup2(nowhere.fileno(), 1)
        yield
    finally:
        os.dup2(kept, 1)
        os.close(kept)


def commit(placements: Sequence[tuple[Path, Path]], backup: Path | None = None) -> None:
    """Rename every ``(temporary, final)`` pair into place: all of them, or none.

    Each new file replaces its final path in one rename, so that a final path always holds a
    whole file, the old one or the new one, even when the process is killed (SIGKILL, as a
    farm cancels) part way. The file it replaces keeps a second, hidden name (a hard link, or a
    copy where links are not supported) until every new file is in place; on any failure (or a
    SIGINT or SIGTERM meanwhile) the old files are put back under their names. ``backup`` (one
    of the final paths): its old file is kept as ``<name>1`` (``scene.blend1``, Blender's own
    backup, replaced if there is one). Caches come before the .blend that plays them.
    """
    finals = [final for _, final in placements]
    kept_as = {backup: backup.with_name(backup.name + "1")} if backup in finals else {}
    old: dict[Path, Path] = {}  # final path -> the hidden second name of the file it held
    placed: list[Path] = []  # final paths holding their new file, undone in reverse on failure
    with signals_held() as caught:
        try:
            for final in finals + list(kept_as.values()):
                if final.exists():
                    old[final] = _second_name(final)
            for original, copy in kept_as.items():
                if original in old:
                    second = _second_name(original)
                    os.replace(second, copy)
                    done_with(second)
                    placed.append(copy)
            for temporary, final in placements:
                os.replace(temporary, final)
                done_with(temporary)
                placed.append(final)
            if caught:
                raise InterruptedError("a signal came before every file was in place")
        except BaseException as error:
            for final in reversed(placed):
                if final in old:
                    second = old.pop(final)
                    os.replace(second, final)
                    done_with(second)
                else:
                    final.unlink(missing_ok=True)
            for temporary in list(old.values()) + [temporary for temporary, _ in placements]:
                _remove(temporary)
            if isinstance(error, InterruptedError):
                return  # nothing changed; the signal acts when the hold ends
            if isinstance(error, OSError):
                raise CannotWriteError(f"Cannot write the output: {error}") from None
            raise
        for second in old.values():
            _remove(second)


def _second_name(path: Path) -> Path:
    """A hidden second name for the file at ``path``, which stays where it is."""
    handle, second = hidden_temporary_file(path, ".previous")
    os.close(handle)
    try:
        os.unlink(second)
        os.link(path, second)
    except OSError:  # no hard links here (FAT, some network shares): a copy does
        shutil.copyfile(path, second)
    return second


def _remove(temporary: Path) -> None:
    temporary.unlink(missing_ok=True)
    done_with(temporary)


def write_json(path: Path, data) -> None:
    """Write ``data`` as JSON at ``path``, through a hidden temporary file and a rename."""
    with signals_held():
        handle, temporary = hidden_temporary_file(path)
        try:
            with os.fdopen(handle, "w", encoding="utf-8") as stream:
                json.dump(data, stream, indent=1)
                stream.write("\n")
            os.replace(temporary, path)
            done_with(temporary)
        except BaseException:
            _remove(temporary)
            raise
