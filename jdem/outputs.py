"""Safe outputs: every file a jdem command writes goes through this module.

Four guarantees, the same for every command (``run``, ``synth``, ``data import``,
``calibrate``, ``export``, ``plot``):

1. **Path check before any work** (:func:`check_output`): an existing output is refused unless
   the command was given ``--force`` (replace it) or ``--resume`` (continue it); an output that
   is the same file as an input of the command (through symlinks) is always refused;
   ``--resume`` on a missing file is refused.
2. **One writer at a time** (:func:`lock`): a lock on the sibling file ``.NAME.lock`` (filelock,
   ``flock``) is taken before the output is opened for writing and held for the whole command,
   across a whole read-modify-write. A second writer is refused without touching the file. The
   lock file stays beside the output (removing it would race with a waiting writer).
3. **Atomic creation** (:class:`H5File`): a new file is written as ``.STEM.part.SUFFIX`` in the
   same folder and renamed onto ``NAME`` at its first flush, when it is already a valid file;
   until then an existing file (``--force``) is untouched. From then on it is written in place
   and flushed after every chunk (run frames, fit iteration): the file on disk is valid up to
   its last flushed chunk, and its status attribute says "complete" only at the end.
   Whole-file outputs (measured data, exports) are written under the temporary name and
   renamed when complete (:func:`replace_atomically`).
4. **Disk full**: before each chunk the writer reserves the disk space the chunk needs
   (``posix_fallocate`` past the file's end, :meth:`H5File.reserve`), so that a full disk
   or quota fails *before* HDF5 writes anything and the file stays exactly as it was at its
   last flush (HDF5 updates its superblock in place; a write cut short by ENOSPC after that
   would leave a file that no longer opens). Any write error is raised as :class:`WriteFailed`
   (an OSError naming the file and the reason in one line); after it nothing more is written to
   the file, which stays resumable from its last flushed chunk.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
from pathlib import Path

import filelock
import h5py


class OutputError(ValueError):
    """An output cannot be written as asked: it exists, is an input, is locked, is missing."""


class WriteFailed(OSError):
    """Writing an output failed (disk full, quota, I/O error); the file keeps what was flushed
    before the failure. ``str()`` is one line: ``FILE: reason``."""

    def __str__(self):
        return f"{self.filename}: {self.strerror}"


def _real(path) -> Path:
    return Path(os.path.realpath(path))


def _same_file(a, b) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return _real(a) == _real(b)


def check_output(
    path,
    *,
    inputs: dict | None = None,
    force: bool = False,
    resume: bool = False,
    continue_with: str | None = "--resume to continue it",
) -> Path:
    """Check the output ``path`` of a command before it does any work; return it as a Path.

    Args:
      inputs: {what: path} of the command's inputs (e.g. {"scene file": "pile.toml"}); the
        output may be none of them (entries that are no existing file are skipped).
      force: the command may replace an existing file (``--force``).
      resume: the command continues an existing file (``--resume``).
      continue_with: how the command continues an existing file, for the message (None: it
        cannot; e.g. "--append to add a series").
    Raises: OutputError with a message that says what to do.
    """
    path = Path(path)
    if force and resume:
        raise OutputError(f"{path}: give --force (replace it) or --resume (continue it), not both")
    if path.is_dir():
        raise OutputError(f"-o {path}: is a directory; give a file name, e.g. {path}/run.h5")
    check_not_input(path, inputs)
    exists = path.exists() or path.is_symlink()
    if resume and not exists:
        raise OutputError(f"{path}: does not exist, nothing to resume; leave out --resume")
    if exists and not (force or resume):
        keep = f"{continue_with} or " if continue_with else ""
        raise OutputError(f"{path}: exists; give {keep}--force to replace it")
    return path


def check_not_input(path, inputs: dict | None):
    """Refuse an output that is the same file as one of ``inputs`` ({what: path}), through
    symlinks and hard links (OutputError)."""
    for what, source in (inputs or {}).items():
        if source and Path(source).is_file() and _same_file(path, source):
            raise OutputError(
                f"-o {path} is the {what} {source} of this command: an output never "
                f"replaces an input; choose another output file"
            )


def lock_path(path) -> Path:
    """The sibling lock file of an output: ``.NAME.lock`` beside the real file."""
    real = _real(path)
    return real.with_name(f".{real.name}.lock")


_LOCKS: dict[str, filelock.FileLock] = {}
"""One lock object per output in this process, so that nested :func:`lock` calls re-enter."""


@contextlib.contextmanager
def lock(path):
    """Hold the output's lock for the block (re-entrant in one process); the output's folder
    is made if missing.

    Raises OutputError at once if another process holds it.
    """
    where = lock_path(path)
    where.parent.mkdir(parents=True, exist_ok=True)
    held = _LOCKS.setdefault(str(where), filelock.FileLock(str(where), timeout=0))
    try:
        held.acquire()
    except filelock.Timeout:
        raise OutputError(
            f"{path}: another jdem process is writing it (lock {where} is held); wait for it "
            f"to end, or write to another file"
        ) from None
    try:
        yield Path(path)
    finally:
        held.release()


def reason(err: BaseException) -> str:
    """A readable one-line reason of an OS or HDF5 error (no raw HDF5 stack text)."""
    code = getattr(err, "errno", None)
    text = str(err)
    found = re.search(r"errno = (\d+)", text)
    if code is None and found:
        code = int(found.group(1))
    if code:
        return os.strerror(code)
    known = {
        "truncated file": "the file is truncated (cut off while being written or copied)",
        "file signature not found": "not an HDF5 file",
        "unable to lock file": "the file is open in another process",
        "No space left": os.strerror(errno.ENOSPC),
    }
    for key, said in known.items():
        if key in text:
            return said
    inner = re.findall(r"\(([^()]*)\)", text)
    return (inner[-1] if inner else text).strip() or type(err).__name__


def write_failed(path, err: BaseException) -> WriteFailed:
    """The WriteFailed of an error raised while writing ``path``."""
    code = getattr(err, "errno", None) or errno.EIO
    return WriteFailed(code, f"writing failed: {reason(err)}", str(path))


def _part(path: Path) -> Path:
    """The temporary name of a new output: ``.STEM.part.SUFFIX`` beside it (the suffix kept,
    for writers that choose the format by it)."""
    return path.with_name(f".{path.stem}.part{path.suffix}")


def replace_atomically(path, write) -> Path:
    """Call ``write(tmp)`` under the output's lock and rename the result onto ``path``.

    ``path`` is replaced only by a complete file; a failure leaves it as it was (and removes
    the temporary file). Write errors are raised as :class:`WriteFailed`.
    """
    path = Path(path)
    with lock(path):
        target = _real(path)
        tmp = _part(target)
        try:
            write(tmp)
            os.replace(tmp, target)
        except OSError as err:
            raise write_failed(path, err) from err
        finally:
            tmp.unlink(missing_ok=True)
    return path


RESERVE_SLACK = 2**20
"""Disk reserved past an HDF5 output's end beyond twice its last chunk [bytes]."""


class H5File(h5py.File):
    """An HDF5 output under its lock: created atomically, flushed per chunk (module doc).

    An ``h5py.File`` opened read-write. A new file (``resume=False``) is written under a
    temporary name until its first :meth:`flush`; ``resume=True`` opens the existing file.
    After every flush the disk for the next chunk is reserved (twice the last chunk, at least
    :data:`RESERVE_SLACK`); :meth:`reserve` reserves more before a larger write. After a
    :class:`WriteFailed` nothing more is written (:attr:`failed`).
    """

    def __init__(self, path, resume: bool = False):
        self.output = Path(path)
        self._held = lock(self.output)
        self._held.__enter__()
        self.failed = False
        target = _real(self.output)
        self._part = None if resume else _part(target)
        self._target = target
        try:
            super().__init__(target if resume else self._part, "r+" if resume else "w")
        except (OSError, ValueError) as err:
            self._held.__exit__(None, None, None)
            if resume:
                raise OutputError(
                    f"{self.output}: cannot be opened to continue it ({reason(err)})"
                ) from err
            raise write_failed(self.output, err) from err
        self._flushed_end = int(self.id.get_filesize())
        if resume:
            _announce(self.output)
        self.reserve(RESERVE_SLACK)

    @contextlib.contextmanager
    def writing(self):
        """Run the block's HDF5 writes; an OS or HDF5 error becomes :class:`WriteFailed`."""
        if self.failed:
            raise WriteFailed(errno.EIO, "an earlier write failed; not written", str(self.output))
        try:
            yield self
        except WriteFailed:
            self.failed = True
            raise
        except (OSError, RuntimeError) as err:
            self.failed = True
            raise write_failed(self.output, err) from err

    def reserve(self, nbytes: int):
        """Reserve ``nbytes`` of disk past the file's end, so that a full disk fails here,
        before HDF5 has written any of the next chunk."""
        with self.writing():
            end = int(self.id.get_filesize())
            try:
                os.posix_fallocate(self.id.get_vfd_handle(), 0, end + int(nbytes))
            except OSError as err:
                if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                # a file system without preallocation: a full disk fails in the write itself

    def flush(self):
        """Flush to disk (the first flush of a new file renames it into place), then reserve
        the disk for the next chunk. After a failed write it does nothing: the error is
        already on its way, and the status a caller records on the way out is not forced to
        a full disk."""
        from jdem import interrupts

        if self.failed:
            return
        interrupts.event("write")
        with self.writing():
            super().flush()
            if self._part is not None:
                os.replace(self._part, self._target)
                self._part = None
                _announce(self.output)
        end = int(self.id.get_filesize())
        self.reserve(max(2 * (end - self._flushed_end), RESERVE_SLACK))
        self._flushed_end = end

    def close(self):
        """Close the file (a new file never flushed is removed) and release the lock."""
        if not self.id.valid:
            return
        try:
            with contextlib.suppress(OSError, RuntimeError, ValueError):
                super().close()
            if self._part is not None:
                self._part.unlink(missing_ok=True)
        finally:
            self._held.__exit__(None, None, None)


def _announce(path):
    """Tell the interrupt policy that a resumable file now exists at ``path``."""
    from jdem import interrupts

    interrupts.note_output(path)
