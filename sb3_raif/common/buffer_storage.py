"""Where a sequence replay buffer keeps its arrays: RAM, or memory-mapped files on disk.

:class:`StorageMixin` gives :class:`~sb3_raif.common.buffers.SequenceReplayBuffer` its one allocation
point (``_allocate``: ``np.zeros`` or a sparse ``np.memmap`` file), the storage directory (a user
path, checked so that foreign files are never overwritten, or an owned temp dir removed with the
buffer), the memory report and warning, and pickling: a disk buffer pickles its contents streamed in
64 MiB pieces (protocol 5) and unpickles straight into files of a fresh temp dir. The ring logic
(rows, episodes, sampling) lives in :mod:`sb3_raif.common.buffers`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import mmap
import os
import pickle
import re
import shutil
import tempfile
import warnings
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

try:  # optional, used to compare the buffer's size with the available RAM (as SB3 does)
    import psutil
except ImportError:  # pragma: no cover - depends on the environment
    psutil = None

__all__ = ["STORAGE_MODES", "ReplayBufferMemoryWarning", "StorageMixin"]

logger = logging.getLogger("sb3_raif.buffers")

#: Valid values of ``SequenceReplayBuffer(storage=...)``.
STORAGE_MODES = ("memory", "disk")

# Written into every storage directory: lists the buffer's files, so that a later buffer may reuse
# the directory (overwriting only those files) while any other non-empty directory is refused.
_MARKER = "sb3_raif_replay.json"
_TEMP_PREFIX = "sb3_raif_replay_"
# Pickled disk arrays are streamed in pieces of this size, so loading never holds more in RAM.
_PICKLE_CHUNK_BYTES = 64 * 2**20
# Attributes holding the storage arrays (dicts of arrays for observations and extras).
_STORAGE_ATTRS = ("observations", "actions", "rewards", "is_first", "is_terminal", "is_last", "extras")


class ReplayBufferMemoryWarning(UserWarning):
    """The replay buffer will not fit in the available RAM (memory storage) or free disk (disk storage).

    A ``UserWarning`` rather than a ``ResourceWarning`` on purpose: Python's default warning filters
    hide ``ResourceWarning``, and this one must be seen before a long run is killed when the buffer
    fills up. Its own class lets it be filtered on its own.
    """


def _available_ram() -> int | None:
    """:return: bytes of RAM available to new allocations, or None when it cannot be determined."""
    if psutil is not None:
        return int(psutil.virtual_memory().available)
    try:  # Linux without psutil
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _gb(n_bytes: int | None) -> str:
    """Decimal units as SB3's warning had them; MB below 0.1 GB, where GB would read 0.0."""
    if n_bytes is None:
        return "unknown"
    return f"{n_bytes / 1e9:.1f} GB" if n_bytes >= 1e8 else f"{n_bytes / 1e6:.1f} MB"


class _OwnedDir:
    """A storage directory that a buffer created itself (a temp dir).

    The buffer holds the only reference, so the directory is removed when the buffer is garbage
    collected, or at interpreter exit (``weakref.finalize`` runs then too). On POSIX, memmaps that
    are still open keep working on the unlinked files until they are closed.
    """

    def __init__(self, path: Path):
        self.path = path
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(path), ignore_errors=True)

    def __reduce__(self) -> Any:
        # A buffer's __getstate__ replaces this by a _RestoreDir; pickling it alone would lose data.
        raise TypeError("_OwnedDir is not picklable; pickle the buffer that owns it")


def _new_owned_dir(parent: str | None = None) -> _OwnedDir:
    """Make a fresh temp dir, inside ``parent`` when that is a writable directory (else the system's)."""
    if parent is not None and os.path.isdir(parent):
        try:
            return _OwnedDir(Path(tempfile.mkdtemp(prefix=_TEMP_PREFIX, dir=parent)))
        except OSError:
            pass
    return _OwnedDir(Path(tempfile.mkdtemp(prefix=_TEMP_PREFIX)))


class _RestoreDir:
    """Stands in for a disk buffer's directory in its pickled state.

    Unpickling (or ``deepcopy``) turns it into a fresh :class:`_OwnedDir` before any array is read,
    so that the arrays can be written straight into files there. ``source`` is the original owned
    directory, used by shallow copies, which share the original files.
    """

    def __init__(self, parent: str | None, source: _OwnedDir | None):
        self.parent, self.source = parent, source

    def __reduce__(self) -> Any:
        return (_new_owned_dir, (self.parent,))


def _write_chunk(target: _OwnedDir, name: str, offset: int, data: bytearray | bytes) -> None:
    """Unpickling step: write one piece of an array's bytes into its file in ``target``."""
    path = target.path / name
    with open(path, "r+b" if path.exists() else "w+b") as f:
        f.seek(offset)
        f.write(data)
    if isinstance(data, bytearray):
        # The unpickler's memo keeps a reference to every object until the load ends; emptying the
        # piece frees its memory now, so a 37 GB buffer loads with one piece in RAM at a time.
        del data[:]


def _restore_memmap(
    target: _OwnedDir, name: str, dtype: np.dtype, shape: tuple[int, ...], _pieces: Any
) -> Any:
    """Unpickling step: open an array whose pieces (``_pieces``, unpickled first) are in its file."""
    path = target.path / name
    n_bytes = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    with open(path, "ab") as f:
        # All-zero pieces were not pickled: extending the file (sparsely) restores them as zeros.
        f.truncate(n_bytes)
    return np.memmap(path, dtype=dtype, mode="r+", shape=shape)


def _restore_memmap_from_array(target: _OwnedDir, name: str, array: np.ndarray) -> Any:
    """Unpickling step for pickle protocols < 5 (and ``deepcopy``): copy a whole array into a memmap."""
    path = target.path / name
    out = np.memmap(path, dtype=array.dtype, mode="w+", shape=array.shape)
    out[...] = array
    return out


def _skipped_chunk() -> None:
    """Unpickling step of an all-zero piece: nothing to write (the file is extended sparsely)."""


class _PickledChunk:
    """One piece of a pickled disk array (see :class:`_PickledMemmap`)."""

    def __init__(self, target: _RestoreDir, name: str, offset: int, view: np.ndarray):
        self.target, self.name, self.offset, self.view = target, name, offset, view

    def __reduce_ex__(self, protocol: Any) -> Any:
        if not self.view.any():  # unwritten ring rows: nothing to store
            return (_skipped_chunk, ())
        # PickleBuffer pickles the memmap's pages in-band without a copy (protocol 5); a writable
        # buffer unpickles as a bytearray, which _write_chunk can empty once written.
        chunk = pickle.PickleBuffer(self.view)  # type: ignore[arg-type]  # numpy arrays export buffers
        return (_write_chunk, (self.target, self.name, self.offset, chunk))


class _PickledMemmap:
    """Stands in for one memmap array in a pickled disk buffer.

    Protocol 5 (SB3's ``save_to_pkl`` uses ``pickle.HIGHEST_PROTOCOL``) streams the array as pieces
    of at most 64 MiB, each written into its new file as soon as it is unpickled, so neither saving
    nor loading needs RAM for the whole buffer; all-zero pieces are left out of the file. Older
    protocols pickle the whole array at once.
    """

    def __init__(self, array: np.memmap, target: _RestoreDir):
        self.array, self.target = array, target

    def __reduce_ex__(self, protocol: Any) -> Any:
        name = os.path.basename(str(self.array.filename))
        plain = np.asarray(self.array)  # a plain ndarray view of the same pages, no copy
        if not isinstance(protocol, int) or protocol < 5 or not plain.flags.c_contiguous:
            return (_restore_memmap_from_array, (self.target, name, plain))
        flat = plain.reshape(-1).view(np.uint8)
        pieces = tuple(
            _PickledChunk(self.target, name, off, flat[off : off + _PICKLE_CHUNK_BYTES])
            for off in range(0, flat.size, _PICKLE_CHUNK_BYTES)
        )
        return (_restore_memmap, (self.target, name, plain.dtype, plain.shape, pieces))


def _map_storage(state: dict[str, Any], fn: Callable[[Any], Any]) -> None:
    """Replace each storage array in a buffer's ``__dict__`` copy by ``fn(array)`` (new dicts, so the
    buffer's own dicts are left alone)."""
    for attr in _STORAGE_ATTRS:
        value = state.get(attr)
        if isinstance(value, dict):
            state[attr] = {k: fn(v) for k, v in value.items()}
        elif value is not None:
            state[attr] = fn(value)


def _read_marker(path: Path) -> list[str] | None:
    """:return: the files listed in a storage directory's marker, or None when it has none."""
    try:
        files = json.loads((path / _MARKER).read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    return files


def _prepare_storage_dir(path: Path) -> None:
    """Create a user-given storage directory, or clear our own files from an earlier buffer in it.

    Any other content makes it a ValueError: ``storage="disk"`` must never overwrite user data.
    """
    if path.exists() and not path.is_dir():
        raise ValueError(f"storage_path {str(path)!r} exists and is not a directory")
    path.mkdir(parents=True, exist_ok=True)
    entries = sorted(p.name for p in path.iterdir())
    if not entries:
        return
    owned = _read_marker(path)

    def ours(name: str) -> bool:
        # Subdirectories with their own marker belong to nested buffers (the dual buffer's positive/).
        return name == _MARKER or name in owned or (path / name / _MARKER).is_file()  # type: ignore[operator]

    foreign = entries if owned is None else [name for name in entries if not ours(name)]
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise ValueError(
            f"storage_path {str(path)!r} is not empty and holds files not written by a replay buffer "
            f"({shown}); refusing to overwrite them. Pass a new or empty directory, one used by an "
            "earlier replay buffer, or storage_path=None for a temporary directory."
        )
    for name in owned or ():
        if name == os.path.basename(name) and name != _MARKER:
            # Unlink rather than truncate: a buffer still using these files keeps its (unlinked)
            # data instead of crashing with SIGBUS when its mapping shrinks under it.
            (path / name).unlink(missing_ok=True)


#: arrays from this size on get pages of their own (:func:`lazy_zeros`); smaller ones come from malloc
_LAZY_MIN_BYTES = 1 << 20


def lazy_zeros(shape: tuple[int, ...], dtype: Any) -> np.ndarray:
    """A zero-filled array whose memory the OS provides page by page, as rows are written.

    Large arrays live in an anonymous ``mmap`` of their own. ``np.zeros`` is lazy only while
    ``malloc`` maps large blocks itself: with ``RAIF(tune_cpu=True)``'s allocator setting
    (``M_MMAP_MAX = 0``, docs/speed.md) they come from the heap, and ``calloc`` clears a block that
    an earlier buffer freed there, which commits all of it: a second 1e6-row image buffer in one
    process would take its whole capacity of RAM at once.

    :param shape: array shape
    :param dtype: numpy dtype
    :return: a writable C-contiguous array of zeros
    """
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if nbytes < _LAZY_MIN_BYTES:
        return np.zeros(shape, dtype=dtype)
    # Private (copy-on-write in a forked process, as malloc's memory); the default is shared.
    private = {"flags": mmap.MAP_PRIVATE} if hasattr(mmap, "MAP_PRIVATE") else {}
    pages = mmap.mmap(-1, nbytes, **private)  # unmapped when the last array viewing it is freed
    if hasattr(mmap, "MADV_HUGEPAGE"):  # as numpy asks for its own large arrays on Linux
        pages.madvise(mmap.MADV_HUGEPAGE)
    return np.frombuffer(pages, dtype=dtype).reshape(shape)


def _file_suffix(dtype: Any) -> str:
    dt = np.dtype(dtype)
    return "bool" if dt.kind == "b" else f"{dt.kind}{dt.itemsize * 8}"


class StorageMixin:
    """The storage half of :class:`~sb3_raif.common.buffers.SequenceReplayBuffer` (module docstring).

    The buffer provides ``_obs_arrays()`` and ``_storage_arrays()`` (its arrays) and calls
    :meth:`_setup_storage` before its first :meth:`_allocate`.
    """

    storage: str
    storage_path: str | None
    _owned_dir: Any
    _restore_parent: str | None
    _storage_files: list[str]

    def _obs_arrays(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _storage_arrays(self) -> list[np.ndarray]:
        raise NotImplementedError

    def _setup_storage(self, storage: str, storage_path: str | os.PathLike | None) -> None:
        """Choose (and for ``"disk"`` prepare) where :meth:`_allocate` puts the arrays."""
        self.storage = storage
        #: Directory of the files (disk storage), else None.
        self.storage_path: str | None = None
        # Set when the buffer made the directory itself: it then goes away with the buffer.
        self._owned_dir: _OwnedDir | None = None
        # Where an unpickled copy makes its new temp dir (the dual buffer points M+ to M's).
        self._restore_parent: str | None = None
        self._storage_files: list[str] = []
        if storage != "disk":
            return
        if storage_path is None:
            self._owned_dir = _new_owned_dir()
            path = self._owned_dir.path
        else:
            path = Path(os.fspath(storage_path)).expanduser().absolute()
            _prepare_storage_dir(path)
        self.storage_path = str(path)
        self._restore_parent = str(path.parent)
        self._write_marker()

    def _write_marker(self) -> None:
        assert self.storage_path is not None
        marker = {"format": 1, "files": self._storage_files}
        (Path(self.storage_path) / _MARKER).write_text(json.dumps(marker, indent=1))

    def _allocate(self, shape: tuple[int, ...], dtype: Any, name: str = "array") -> np.ndarray:
        """Allocate one storage array, the single allocation point of both storages.

        :param shape: array shape, leading ``(capacity_per_env, n_envs)``
        :param dtype: numpy dtype
        :param name: readable name of the array (``obs_<key>``, ``actions``, ``extra_<key>``), used for
            its file with disk storage (``<name>.<dtype>``, e.g. ``obs_cam0.u8``, ``rewards.f32``)
        :return: a zero-filled array (``np.memmap`` with disk storage)
        """
        if self.storage != "disk" or int(np.prod(shape, dtype=np.int64)) == 0:
            return lazy_zeros(shape, dtype)  # (an empty array cannot be memory-mapped to a file)
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).lstrip(".") or "array"
        suffix = _file_suffix(dtype)
        filename, i = f"{stem}.{suffix}", 1
        while filename in self._storage_files or filename == _MARKER:  # keys that sanitise alike
            filename, i = f"{stem}_{i}.{suffix}", i + 1
        # Listed in the marker before the file exists, so a crash leaves nothing unaccounted for.
        self._storage_files.append(filename)
        self._write_marker()
        path = Path(self.storage_path) / filename  # type: ignore[arg-type]
        path.unlink(missing_ok=True)  # never truncate a file another buffer may still map
        # Mode w+ makes a sparse zero file: no RAM and (on most file systems) no disk until written.
        return np.memmap(path, dtype=dtype, mode="w+", shape=shape)

    def _storage_buffers(self) -> list[Any]:
        """:return: the buffers whose storage this one accounts for (the dual buffer adds M+)."""
        return [self]

    def memory_report(self) -> dict[str, Any]:
        """Sizes of the storage, and the RAM or disk space it has to fit in.

        :return: dict with ``bytes_total`` (as :meth:`memory_bytes`, once every row is written),
            ``bytes_images`` (the uint8 observation arrays), ``bytes_other``, ``storage``, ``path``
            (the storage directory or None), ``available_ram`` (bytes, None when unknown: psutil and
            ``/proc/meminfo`` both missing), ``free_disk`` (bytes free at ``path``, None with memory
            storage) and ``bytes_on_disk`` (what the files already occupy, 0 with memory storage)
        """
        images = other = on_disk = 0
        for buf in self._storage_buffers():
            image_arrays = [a for a in buf._obs_arrays().values() if a.dtype == np.uint8]
            image_ids = {id(a) for a in image_arrays}
            images += sum(a.nbytes for a in image_arrays)
            other += sum(a.nbytes for a in buf._storage_arrays() if id(a) not in image_ids)
            for arr in buf._storage_arrays():
                if isinstance(arr, np.memmap) and arr.filename is not None:
                    with contextlib.suppress(OSError):  # st_blocks: allocated, not nominal, size
                        on_disk += getattr(os.stat(arr.filename), "st_blocks", 0) * 512
        free_disk = None
        if self.storage_path is not None:
            free_disk = int(shutil.disk_usage(self.storage_path).free)
        return {
            "bytes_total": int(images + other),
            "bytes_images": int(images),
            "bytes_other": int(other),
            "storage": self.storage,
            "path": self.storage_path,
            "available_ram": _available_ram(),
            "free_disk": free_disk,
            "bytes_on_disk": int(on_disk),
        }

    def _report_memory(self) -> None:
        """Log the size of the buffer and warn when it will not fit (called at the end of setup)."""
        r = self.memory_report()
        where = (
            "storage=memory"
            if r["path"] is None
            else f"storage=disk at {r['path']} (free {_gb(r['free_disk'])})"
        )
        logger.info(
            "replay buffer: %s (images %s uint8, other %s), %s, available RAM %s",
            _gb(r["bytes_total"]),
            _gb(r["bytes_images"]),
            _gb(r["bytes_other"]),
            where,
            _gb(r["available_ram"]),
        )
        # stacklevel 3: the warning points at the code that built the buffer.
        if r["storage"] == "memory":
            if r["available_ram"] is not None and r["bytes_total"] > r["available_ram"]:
                warnings.warn(
                    f"The replay buffer needs {_gb(r['bytes_total'])} of RAM once full (images "
                    f"{_gb(r['bytes_images'])}) but only {_gb(r['available_ram'])} is available; the "
                    "process will be killed or swap as it fills up. Keep it in files on a large disk "
                    "instead: replay_buffer_kwargs=dict(storage='disk', storage_path='/big/disk/replay').",
                    ReplayBufferMemoryWarning,
                    stacklevel=3,
                )
        else:
            still_needed = r["bytes_total"] - r["bytes_on_disk"]
            if r["free_disk"] is not None and still_needed > r["free_disk"]:
                warnings.warn(
                    f"The replay buffer files at {r['path']} need {_gb(still_needed)} more disk space "
                    f"once full but only {_gb(r['free_disk'])} is free there; writing to a full disk "
                    "through a memmap kills the process (SIGBUS). Pass a storage_path on a larger disk.",
                    ReplayBufferMemoryWarning,
                    stacklevel=3,
                )

    def __getstate__(self) -> dict[str, Any]:
        """Pickle state: memory storage as before; disk storage with its data, not its file names.

        A disk buffer's temp dir disappears with the buffer, so its files cannot be what a pickle
        (``save_replay_buffer``) refers to. Each memmap is replaced by a :class:`_PickledMemmap`
        that pickles the array's contents, and the directory by a :class:`_RestoreDir` that makes
        a fresh temp dir when unpickled; :meth:`__setstate__` then adopts that directory.
        """
        state = self.__dict__.copy()
        if state.get("storage") != "disk":
            return self._trimmed_state(state)
        target = _RestoreDir(self._restore_parent, self._owned_dir)
        state["_owned_dir"] = target
        _map_storage(state, lambda a: _PickledMemmap(a, target) if isinstance(a, np.memmap) else a)
        return state

    def _trimmed_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """Memory storage before the ring wraps: only the rows written so far are pickled.

        The arrays are allocated at full capacity (:func:`lazy_zeros`: unwritten pages cost no RAM),
        but pickling them whole would write every unwritten row too: a 5e5-row buffer of 64x64
        images is a 6 GB file after 5,000 env steps. :meth:`__setstate__` pads them back.
        """
        rows_written = getattr(self, "_rows_written", None)
        capacity = int(getattr(self, "buffer_size", 0))
        if rows_written is None or not capacity:
            return state
        used = int(min(int(np.max(rows_written, initial=0)), capacity))
        if used == capacity:
            return state
        _map_storage(state, lambda a: a[:used] if isinstance(a, np.ndarray) else a)
        state["_pickled_capacity"] = capacity
        return state

    @staticmethod
    def _padded(state: dict[str, Any]) -> None:
        """Undo :meth:`_trimmed_state`: the arrays at full capacity again, zeros after the rows."""
        capacity = state.pop("_pickled_capacity", None)
        if capacity is None:
            return

        def pad(array: Any) -> Any:
            if not isinstance(array, np.ndarray):
                return array
            full = lazy_zeros((capacity, *array.shape[1:]), dtype=array.dtype)
            full[: len(array)] = array
            return full

        _map_storage(state, pad)

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        self._padded(state)
        # Pickles from before disk storage existed are memory buffers.
        state.setdefault("storage", "memory")
        state.setdefault("storage_path", None)
        state.setdefault("_owned_dir", None)
        state.setdefault("_restore_parent", None)
        state.setdefault("_storage_files", [])
        owned = state["_owned_dir"]
        if isinstance(owned, _RestoreDir):
            # copy.copy hands the state over without pickling it: share the original files.
            state["_owned_dir"] = owned.source
            _map_storage(state, lambda a: a.array if isinstance(a, _PickledMemmap) else a)
            self.__dict__.update(state)
            return
        self.__dict__.update(state)
        if self.storage == "disk" and isinstance(owned, _OwnedDir):
            # Unpickled (or deep-copied): the arrays were written into this fresh temp dir.
            self.storage_path = str(owned.path)
            self._write_marker()
