"""Where a run's durable state (checkpoints, population manifests) lives: a folder the
whole cluster reaches, named by an fsspec URI, or ``HARNESS_HOME`` by default.

``HARNESS_STATE_URI`` (or ``harness grid --state-uri``) names the root: a local or shared
folder (``/shared/harness``, ``file:///shared/harness``) or any fsspec URI
(``s3://bucket/harness``, ``gs://…``, ``memory://…`` in tests). Under it the layout is the
one of ``HARNESS_HOME``: ``<root>/checkpoints/<experiment>/<population>/…``, so
``HARNESS_STATE_URI=file://$HARNESS_HOME`` is the default exactly. Unset, nothing changes:
``$HARNESS_HOME/checkpoints``.

A local folder (no scheme, or ``file://``) is a :class:`pathlib.Path` and goes through
the same code as today (``contract.atomic_write``: temporary file, fsync, rename). Any
other scheme is a :class:`StatePath`, a small path-like over an fsspec file system whose
writes are atomic the store's way: the bytes go to a temporary object beside the target,
then one move onto it (a rename on a file system, a server-side copy on an object store:
a reader sees the old object or the new one, never half of one).
"""

from __future__ import annotations

import errno
import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any
from urllib.parse import unquote, urlparse

from harness.contract import atomic_write, check_experiment_name, experiment_dir, harness_home

STATE_URI_ENV = "HARNESS_STATE_URI"


def state_uri() -> str | None:
    """``$HARNESS_STATE_URI`` when set (and not empty), else None (``HARNESS_HOME``)."""
    return os.environ.get(STATE_URI_ENV) or None


def check_state_uri(uri: str) -> str:
    """``uri`` if fsspec knows its scheme (or it is a local folder), else ValueError
    (one line: the scheme and what to install or type)."""
    scheme = urlparse(uri).scheme
    if scheme in ("", "file") or len(scheme) == 1:  # a path, file://, or C:\ on Windows
        return uri
    import fsspec

    try:
        fsspec.get_filesystem_class(scheme)
    except (ValueError, ImportError) as exc:
        raise ValueError(f"state URI {uri!r}: {str(exc).splitlines()[0]}") from None
    return uri


def resolved_state_uri() -> str | None:
    """``$HARNESS_STATE_URI`` checked, a relative folder made absolute (the form handed
    to workers, whose working directory is not the driver's); None when unset."""
    uri = state_uri()
    if uri is None:
        return None
    check_state_uri(uri)
    scheme = urlparse(uri).scheme
    return str(Path(uri).resolve()) if scheme == "" or len(scheme) == 1 else uri


class StatePath:
    """A path on an fsspec file system (a remote store), with the few ``pathlib`` methods
    the checkpoints use; ``str()`` is its URI."""

    def __init__(self, fs: Any, path: str, protocol: str) -> None:
        self.fs, self.path, self.protocol = fs, path.rstrip("/"), protocol

    @classmethod
    def from_uri(cls, uri: str) -> StatePath:
        """The root named by ``uri`` (e.g. ``s3://bucket/harness``)."""
        import fsspec

        fs, path = fsspec.core.url_to_fs(uri)
        return cls(fs, path, urlparse(uri).scheme)

    def __truediv__(self, name: str) -> StatePath:
        return StatePath(self.fs, f"{self.path}/{name}", self.protocol)

    def __str__(self) -> str:
        return f"{self.protocol}://{self.path.removeprefix('/')}"

    def __repr__(self) -> str:
        return f"StatePath({str(self)!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, StatePath) and str(other) == str(self)

    def __hash__(self) -> int:
        return hash(str(self))

    @property
    def name(self) -> str:
        """The last part of the path."""
        return self.path.rsplit("/", 1)[-1]

    @property
    def parent(self) -> StatePath:
        """The folder holding this path."""
        return StatePath(self.fs, self.path.rsplit("/", 1)[0], self.protocol)

    def exists(self) -> bool:
        """Whether an object (or folder) is there."""
        return bool(self.fs.exists(self.path))

    def is_file(self) -> bool:
        """Whether an object is there (not a folder)."""
        return bool(self.fs.isfile(self.path))

    def read_text(self) -> str:
        """The object's bytes as UTF-8."""
        return bytes(self.fs.cat_file(self.path)).decode()

    @contextmanager
    def open_read(self) -> Iterator[IO[bytes]]:
        """A seekable binary reader (``torch.load`` needs one)."""
        with self.fs.open(self.path, "rb") as fh:
            yield fh

    def glob(self, pattern: str) -> list[StatePath]:
        """The paths below this one matching ``pattern`` (``*/members.txt``), sorted."""
        return [StatePath(self.fs, p if p.startswith("/") or not self.path.startswith("/")
                          else "/" + p, self.protocol)
                for p in sorted(self.fs.glob(f"{self.path}/{pattern}"))]

    def unlink(self, missing_ok: bool = False) -> None:
        """Delete the object (a missing one is an error unless ``missing_ok``)."""
        try:
            self.fs.rm_file(self.path)
        except FileNotFoundError:
            if not missing_ok:
                raise

    def rmdir(self) -> None:
        """Remove the folder if it is empty; OSError when it is not (as ``Path.rmdir``).

        Object stores have no folders: an empty prefix is already gone."""
        if self.fs.exists(self.path) and self.fs.ls(self.path, detail=False):
            raise OSError(f"{self} is not empty")
        try:
            self.fs.rmdir(self.path)
        except (FileNotFoundError, NotImplementedError):
            pass

    def write_atomic(self, write: Callable[[IO[bytes]], object]) -> None:
        """``write(fh)`` into a temporary object beside this one, then moved onto it."""
        tmp = f"{self.path}{uuid.uuid4().hex[:8]}.tmp"  # the name checkpoint.remove sweeps
        self.fs.makedirs(self.path.rsplit("/", 1)[0], exist_ok=True)
        try:
            with self.fs.open(tmp, "wb") as fh:
                write(fh)
            self.fs.mv(tmp, self.path)
        except BaseException:
            try:
                self.fs.rm_file(tmp)
            except (FileNotFoundError, OSError):
                pass
            raise


StateLocation = Path | StatePath


def state_root(sub: str) -> StateLocation:
    """``<state root>/<sub>``: under ``$HARNESS_STATE_URI`` when set, else under
    ``HARNESS_HOME`` (a local folder is always a :class:`~pathlib.Path`)."""
    uri = state_uri()
    if uri is None:
        return harness_home() / sub
    check_state_uri(uri)
    parsed = urlparse(uri)
    if parsed.scheme == "file":
        return Path(unquote(parsed.path)) / sub
    if parsed.scheme == "" or len(parsed.scheme) == 1:
        return Path(uri).resolve() / sub
    return StatePath.from_uri(uri) / sub


def experiment_folder(sub: str, experiment: str) -> StateLocation:
    """``<state root>/<sub>/<experiment>`` for a checked experiment name (never a path
    outside the root: the name is 1-64 characters of ``A-Z a-z 0-9 _ -``)."""
    root = state_root(sub)
    if isinstance(root, Path):
        return experiment_dir(root, experiment)
    return root / check_experiment_name(experiment)


#: The errors of a disk that refuses a write: raised again naming the file written.
_STORAGE_ERRNOS = (errno.ENOSPC, errno.EROFS, errno.EDQUOT)


def write_atomic(path: StateLocation, write: Callable[[IO[bytes]], object]) -> None:
    """Write ``path`` whole or not at all, locally (``contract.atomic_write``) or remotely.

    A full or read-only disk is an ``OSError`` that names ``path`` (the OS's own names
    no file): ``[Errno 28] No space left on device: '<path>'``.
    """
    try:
        if isinstance(path, Path):
            atomic_write(path, write)
        else:
            path.write_atomic(write)
    except OSError as exc:
        if exc.errno in _STORAGE_ERRNOS and not exc.filename:
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
