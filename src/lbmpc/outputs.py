"""Output folders that can be trusted: atomic files, a manifest, provenance.

Every file a command writes goes through :func:`atomic_write` (a temporary file in the
same folder, then :func:`os.replace`), so a reader never sees half a file: Ctrl-C, a
killed process or a full disk leave either the old file or none. Each output folder
holds ``manifest.json`` (:class:`OutputFolder`): the command and its options (as given),
the values it ran with (``used``: those a configuration file, a scenario or a default
supplied), the configuration, the package version, the git commit if the package runs from a
checkout, the date, ``status`` (``"running"``, ``"complete"``, ``"incomplete"``,
``"interrupted"`` or ``"failed"``) and, per file, its size, row count and SHA-256 (and
for a trajectory file the unit of each column).
Loaders (:func:`check_file`) refuse a file the manifest does not vouch for.

Examples
--------
>>> import tempfile, pathlib
>>> root = pathlib.Path(tempfile.mkdtemp())
>>> folder = OutputFolder.create(root / "run", command="lbmpc example", options={"seed": 0})
>>> _ = folder.write_text("hello.txt", "hello\\n", rows=1)
>>> folder.finish("complete")
>>> check_file(root / "run" / "hello.txt").status
'complete'
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import secrets
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

__all__ = [
    "ASIDE_PREFIX",
    "MANIFEST_NAME",
    "STATUSES",
    "IncompleteOutputError",
    "Manifest",
    "OutputFolder",
    "atomic_open",
    "atomic_write",
    "check_file",
    "check_output_dir",
    "find_manifest",
    "json_text",
    "provenance",
    "read_manifest",
]

#: File name of the manifest in every output folder.
MANIFEST_NAME = "manifest.json"
#: What ``manifest["status"]`` may say.
STATUSES = ("running", "complete", "incomplete", "interrupted", "failed")


class IncompleteOutputError(ValueError):
    """A file or folder the manifest does not vouch for (truncated, stale or unfinished).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> folder = OutputFolder.create(pathlib.Path(tmp.name) / "run", command="lbmpc example")
    >>> _ = folder.write_text("a.txt", "a\\n")  # the run has not finished
    >>> try:
    ...     check_file(folder.path / "a.txt")
    ... except IncompleteOutputError as exc:
    ...     print(type(exc).__name__, "-", str(exc).split(": ", 1)[1])
    IncompleteOutputError - its folder is running; the files in it may be missing, stale or truncated
    >>> tmp.cleanup()
    """


# ----------------------------------------------------------------------------- provenance


def _git_commit(start: Path) -> str | None:
    """The commit of the checkout holding ``start`` (``+dirty`` if it has changes), or None."""
    try:
        top = subprocess.run(["git", "-C", str(start), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=False)
        if top.returncode != 0:
            return None
        commit = top.stdout.strip()
        dirty = subprocess.run(["git", "-C", str(start), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5, check=False)
        return commit + ("+dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(command: str | None = None) -> dict[str, Any]:
    """Who made an output: version, git commit, Python, date (UTC, ISO 8601), command.

    Parameters
    ----------
    command : str, optional
        The command line (default: ``sys.argv`` joined, as typed).

    Returns
    -------
    dict
        ``lbmpc_version``, ``git_commit`` (None outside a checkout), ``python``, ``date``,
        ``command``.

    Examples
    --------
    >>> p = provenance("lbmpc demo")
    >>> sorted(p), p["command"]
    (['command', 'date', 'git_commit', 'lbmpc_version', 'python'], 'lbmpc demo')
    """
    from lbmpc import __version__

    return {
        "lbmpc_version": __version__,
        "git_commit": _git_commit(Path(__file__).resolve().parent),
        "python": sys.version.split()[0],
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": command if command is not None else " ".join(
            [Path(sys.argv[0]).name, *sys.argv[1:]]),
    }


# ----------------------------------------------------------------------------- atomic files


@contextlib.contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it replaces ``path`` at once.

    On an exception (Ctrl-C included) the temporary file is removed and ``path`` is
    left as it was.

    Parameters
    ----------
    path : path
        The file to write.
    mode : {"w", "wb"}
        Text or binary.
    **kwargs
        Passed to :func:`open` (``newline``, ``encoding``).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> path = pathlib.Path(tmp.name) / "data.txt"
    >>> with atomic_open(path) as fh:
    ...     _ = fh.write("old\\n")
    >>> try:
    ...     with atomic_open(path) as fh:
    ...         _ = fh.write("half a fil")
    ...         raise KeyboardInterrupt  # Ctrl-C while writing
    ... except KeyboardInterrupt:
    ...     pass
    >>> path.read_text(), sorted(p.name for p in path.parent.iterdir())  # the old file, alone
    ('old\\n', ['data.txt'])
    >>> tmp.cleanup()
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _new_temporary(p)
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _new_temporary(p: Path) -> tuple[int, Path]:
    """A new, empty hidden file beside ``p`` (its descriptor and path), created with the
    permissions a plain ``open`` gives (0o666 less the umask): ``tempfile.mkstemp``
    creates 0o600 files, which ``os.replace`` would hand on to the output."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = p.parent / f".{p.name}.{secrets.token_hex(6)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text or bytes) to ``path`` atomically; return the path.

    The folders on the way are created.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> atomic_write(pathlib.Path(tmp.name) / "sub" / "a.bin", b"\\x00\\x01").read_bytes()
    b'\\x00\\x01'
    >>> tmp.cleanup()
    """
    p = Path(path)
    if isinstance(data, bytes):
        with atomic_open(p, "wb") as fh:
            fh.write(data)
    else:
        with atomic_open(p, "w", encoding="utf-8") as fh:
            fh.write(data)
    return p


def json_text(data: Any) -> str:
    """Indented JSON with NaN and infinities written as null (JSON has neither).

    NumPy scalars and arrays are written as numbers and lists; other objects as their
    ``str``.

    Examples
    --------
    >>> import numpy as np
    >>> print(json_text({"x": np.array([1.0, np.nan]), "n": np.int64(3), "inf": float("inf")}))
    {
      "x": [
        1.0,
        null
      ],
      "n": 3,
      "inf": null
    }
    <BLANKLINE>
    """

    def clean(v: Any) -> Any:
        if isinstance(v, float) and (v != v or v in (float("inf"), float("-inf"))):
            return None
        if isinstance(v, Mapping):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        if hasattr(v, "tolist") and not isinstance(v, str):  # numpy scalars and arrays
            return clean(v.tolist())
        return v

    return json.dumps(clean(data), indent=2, default=str) + "\n"


def _column_units(path: Path) -> dict[str, Any]:
    """``{"units": {column: unit}}`` of a trajectory file (from the ``.meta.json`` beside a
    CSV, or the ``meta_json`` entry of an NPZ, as :class:`lbmpc.simulation.closed_loop.Trajectory`
    writes them); empty for other files."""
    try:
        if path.suffix == ".csv":
            side = path.with_suffix(".meta.json")
            meta = json.loads(side.read_text()) if side.is_file() else {}
        else:
            import numpy as np

            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta_json"])) if "meta_json" in data.files else {}
    except (OSError, ValueError, KeyError):
        return {}
    columns = meta.get("columns") if isinstance(meta, dict) else None
    if not isinstance(columns, dict):
        return {}
    return {"units": {k: v.get("unit", "") for k, v in columns.items() if isinstance(v, dict)}}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ----------------------------------------------------------------------------- manifest


@dataclass(frozen=True)
class Manifest:
    """What ``manifest.json`` says of a folder.

    Attributes
    ----------
    path : Path
        The manifest file.
    data : dict
        Its content: ``status``, ``command``, ``options``, ``config``, ``provenance``,
        ``files`` (name → ``{"bytes", "rows", "sha256", ...}``), ``reason``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> with OutputFolder.create(pathlib.Path(tmp.name) / "run", command="lbmpc example") as out:
    ...     _ = out.write_text("a.csv", "t\\n0\\n", rows=1)
    >>> man = read_manifest(out.path)
    >>> man.status, man.data["command"], man.files["a.csv"]["rows"]
    ('complete', 'lbmpc example', 1)
    >>> tmp.cleanup()
    """

    path: Path
    data: dict[str, Any]

    @property
    def status(self) -> str:
        """``running``, ``complete``, ``incomplete``, ``interrupted`` or ``failed``."""
        return str(self.data.get("status"))

    @property
    def files(self) -> dict[str, dict[str, Any]]:
        """The files the folder holds, by name relative to the folder."""
        return dict(self.data.get("files", {}))


def read_manifest(folder: str | Path) -> Manifest | None:
    """The manifest of ``folder``, or None if it has none.

    Raises
    ------
    IncompleteOutputError
        If the manifest exists but is not valid JSON.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> read_manifest(tmp.name) is None  # not an output folder
    True
    >>> OutputFolder.create(pathlib.Path(tmp.name) / "run", command="lbmpc example").finish("failed", "why")
    >>> man = read_manifest(pathlib.Path(tmp.name) / "run")
    >>> man.status, man.data["reason"]
    ('failed', 'why')
    >>> tmp.cleanup()
    """
    p = Path(folder) / MANIFEST_NAME
    if not p.is_file():
        return None
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise IncompleteOutputError(f"{p} is not a valid manifest: {exc}") from None
    if not isinstance(data, dict):
        raise IncompleteOutputError(f"{p} is not a valid manifest: not a JSON object")
    return Manifest(p, data)


def find_manifest(path: str | Path) -> tuple[Manifest, Path] | None:
    """The manifest of the run that holds the file ``path`` and the run's folder: the
    nearest ``manifest.json`` in its folder or above (a run may have sub-folders).

    Returns
    -------
    (Manifest, Path) or None
        None when no folder above ``path`` has a manifest.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> with OutputFolder.create(pathlib.Path(tmp.name) / "run", command="lbmpc example") as out:
    ...     _ = out.write_text("figures/a.svg", "<svg/>")
    >>> man, root = find_manifest(out.path / "figures" / "a.svg")
    >>> root == out.path.resolve(), sorted(man.files)
    (True, ['figures/a.svg'])
    >>> tmp.cleanup()
    """
    p = Path(path).resolve()
    for folder in p.parents:
        man = read_manifest(folder)
        if man is not None:
            return man, folder
    return None


def check_file(path: str | Path, *, rows: int | None = None) -> Manifest:
    """Check that the folder's manifest vouches for ``path``; return the manifest.

    A file is vouched for when the manifest's status is ``complete`` and it lists the
    file with its current size and SHA-256 (and ``rows``, if given and recorded).

    Raises
    ------
    IncompleteOutputError
        If there is no manifest, the folder is not complete, the file is not listed, or
        its size, checksum or row count differ (a truncated or replaced file).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> with OutputFolder.create(pathlib.Path(tmp.name) / "run", command="lbmpc example") as out:
    ...     path = out.write_text("a.csv", "t\\n0\\n1\\n", rows=2)
    >>> check_file(path, rows=2).status
    'complete'
    >>> _ = path.write_text("t\\n0\\n")  # truncated after the run
    >>> check_file(path)
    Traceback (most recent call last):
    ...
    lbmpc.outputs.IncompleteOutputError: ...: 4 bytes, the manifest recorded 6 with another checksum; ...
    >>> tmp.cleanup()
    """
    p = Path(path)
    found = find_manifest(p)
    if found is None:
        raise IncompleteOutputError(
            f"{p}: no {MANIFEST_NAME} beside it; pass check=False to read a file that "
            "lbmpc did not write")
    man, root = found
    if man.status != "complete":
        why = man.data.get("reason")
        raise IncompleteOutputError(
            f"{p}: its folder is {man.status}" + (f" ({why})" if why else "")
            + "; the files in it may be missing, stale or truncated")
    entry = man.files.get(p.resolve().relative_to(root).as_posix())
    if entry is None:
        raise IncompleteOutputError(f"{p}: not listed in {man.path}; it is not part of this run")
    size = p.stat().st_size
    if size != entry.get("bytes") or _sha256(p) != entry.get("sha256"):
        raise IncompleteOutputError(
            f"{p}: {size} bytes, the manifest recorded {entry.get('bytes')} with another "
            "checksum; the file was truncated or changed after the run")
    if rows is not None and entry.get("rows") is not None and rows != entry["rows"]:
        raise IncompleteOutputError(f"{p}: {rows} rows, the manifest recorded {entry['rows']}")
    return man


def check_output_dir(path: str | Path, *, overwrite: bool = False, option: str = "--out",
                     clear: bool = True, markers: tuple[str, ...] = ()) -> Path:
    """Validate an output folder before anything is flown or written; return it.

    The folder may not exist yet (its nearest existing ancestor must be a writable
    folder), or exist and be empty. A folder that already holds files is refused unless
    ``overwrite``; with ``overwrite`` it must hold an lbmpc manifest (or one of the files
    named in ``markers``, e.g. a campaign store: so that a typo cannot clear an unrelated
    folder) and is cleared, unless ``clear`` is false: then it is only checked and left as
    it is (:meth:`OutputFolder.create` sets its content aside instead, and puts it back
    if the new run writes nothing).

    Raises
    ------
    NotADirectoryError
        If ``path`` or one of its ancestors is a file.
    PermissionError
        If the folder cannot be written.
    FileExistsError
        If it holds files and ``overwrite`` is false, or holds files but no manifest.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> tmp = tempfile.TemporaryDirectory()
    >>> check_output_dir(pathlib.Path(tmp.name) / "new").name  # need not exist yet
    'new'
    >>> _ = (pathlib.Path(tmp.name) / "notes.txt").write_text("mine")
    >>> check_output_dir(tmp.name, overwrite=True)  # not an lbmpc folder: not cleared
    Traceback (most recent call last):
    ...
    FileExistsError: --out ... holds files but no manifest.json: it is not an lbmpc results folder, ...
    >>> tmp.cleanup()
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(f"{option} {p} is a file, not a folder")
    ancestor = p
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise NotADirectoryError(f"{option} {p}: {ancestor} is a file, not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise PermissionError(f"{option} {p}: {ancestor} is not writable")
    if p.is_dir() and [c.name for c in p.iterdir()] == [MANIFEST_NAME] and (
            (man := read_manifest(p)) is not None and not man.files):
        return p  # a run that wrote nothing (stopped, failed): nothing to lose
    if p.is_dir() and any(p.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{option} {p} already holds results; pass --overwrite to "
                                  "replace them, or choose another folder")
        if not any((p / name).is_file() for name in (MANIFEST_NAME, *markers)):
            raise FileExistsError(f"{option} {p} holds files but no {MANIFEST_NAME}: it is not "
                                  "an lbmpc results folder, so --overwrite will not clear it")
        if not clear:
            return p
        for child in p.iterdir():
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    return p


#: Name prefix of the hidden folder in which ``OutputFolder.create(overwrite=True)`` keeps
#: the results it replaces until the run finishes (never part of a run's files).
ASIDE_PREFIX = ".lbmpc-replaced-"


def _ignored(name: str) -> bool:
    """Whether a path (relative to a run's folder) lies in a folder of replaced results."""
    return name.split("/", 1)[0].startswith(ASIDE_PREFIX)


def _set_aside(p: Path, option: str) -> Path | None:
    """Move everything ``p`` holds into a new hidden folder inside it; return that folder
    (None if ``p`` was empty). All or nothing: a move that fails puts the others back."""
    children = sorted(p.iterdir())
    if not children:
        return None
    aside = p / f"{ASIDE_PREFIX}{secrets.token_hex(6)}"
    try:
        aside.mkdir()
    except OSError as exc:
        raise PermissionError(f"{option} {p}: cannot replace its results ({exc.strerror})") from None
    moved: list[Path] = []
    try:
        for child in children:
            os.rename(child, aside / child.name)
            moved.append(child)
    except BaseException:
        for child in moved:
            os.rename(aside / child.name, child)
        aside.rmdir()
        raise
    return aside


def _file_stats(root: Path) -> dict[str, tuple[int, int, int]]:
    """Every file under ``root`` but the manifest: name -> (size, mtime in ns, inode)."""
    out: dict[str, tuple[int, int, int]] = {}
    for p in root.rglob("*"):
        name = p.relative_to(root).as_posix()
        if name == MANIFEST_NAME or _ignored(name) or not p.is_file():
            continue
        st = p.stat()
        out[name] = (st.st_size, st.st_mtime_ns, st.st_ino)
    return out


class OutputFolder:
    """A results folder being written: files go in atomically and into the manifest.

    Create it with :meth:`create` (which validates the folder like
    :func:`check_output_dir` and writes the manifest with status ``running``), write
    with :meth:`write_text` / :meth:`write_bytes` / :meth:`add` (a file written by other
    code, e.g. a figure saved by matplotlib through :meth:`path_for`), then
    :meth:`finish`. Used as a context manager, it finishes ``complete`` on success,
    ``interrupted`` on Ctrl-C and ``failed`` on any other exception, except that an
    exception before the run wrote anything (a set-up error: a controller that cannot
    be built, an option the library refuses) leaves nothing: the folder is taken back
    (:meth:`discard`), since there is no result its manifest could describe.

    With ``overwrite``, the results a folder already holds are not removed when the run
    starts: :meth:`create` moves them aside (into a hidden folder inside it, so the new
    run never sits beside stale files), :meth:`finish` removes them, and a run that
    writes nothing (a set-up error, or Ctrl-C before the first file) puts them back as
    they were, byte for byte (:meth:`discard`).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> root = pathlib.Path(tempfile.mkdtemp())
    >>> with OutputFolder.create(root / "out", command="lbmpc example") as out:
    ...     _ = out.write_text("a.csv", "t\\n0\\n", rows=1)
    >>> read_manifest(root / "out").status
    'complete'
    """

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self._data = data
        self._finished = False
        # The folders create() made (deepest first), which discard() removes again; None
        # for a folder that held results before (reopen), which discard() leaves alone.
        self._created: list[Path] | None = None
        # What the folder held before create(overwrite=True), moved aside until finish().
        self._aside: Path | None = None
        # reopen(): the manifest as it was (None: the folder had none), and the files as
        # they were (name -> (size, mtime, inode)); the manifest on disk is left as it was
        # until finish(), and put back with a note of the failed update on an exception.
        self._reopened = False
        self._previous: dict[str, Any] | None = None
        self._before: dict[str, tuple[int, int, int]] = {}

    @classmethod
    def create(cls, path: str | Path, *, command: str | None = None,
               options: Mapping[str, Any] | None = None, config: Any = None,
               overwrite: bool = False, option: str = "--out",
               used: Mapping[str, Any] | None = None,
               markers: tuple[str, ...] = ()) -> OutputFolder:
        """Validate ``path`` (:func:`check_output_dir`), create it, write the manifest.

        Parameters
        ----------
        path : path
        command : str, optional
            The command line (default: this process's).
        options : mapping, optional
            The options as given (JSON-able values; a command line's parsed flags, where
            None is "not given").
        config : any, optional
            The configuration (e.g. the TOML file's content as a dict).
        overwrite : bool
            Replace a folder that holds results: they are moved aside now, removed by
            :meth:`finish`, and put back if the run writes nothing (:meth:`discard`).
        option : str
            The flag named in error messages.
        used : mapping, optional
            The values the command actually ran with, where ``options`` leaves them to a
            configuration file, a scenario or a default (the manifest's ``"used"``; None
            when the options are the values).
        markers : tuple of str
            Files besides the manifest that mark a folder lbmpc wrote (``overwrite`` may
            replace it), e.g. a campaign's store.
        """
        p = check_output_dir(path, overwrite=overwrite, option=option, clear=False,
                             markers=markers)
        created: list[Path] = []
        missing = p
        while not missing.exists():
            created.append(missing)
            missing = missing.parent
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PermissionError(f"{option} {p}: cannot create the folder ({exc.strerror})") from None
        aside = _set_aside(p, option)
        prov = provenance(command)
        data: dict[str, Any] = {
            "status": "running",
            "reason": None,
            "command": prov.pop("command"),
            "options": dict(options or {}),
            "used": None if used is None else dict(used),
            "config": config,
            "provenance": prov,
            "files": {},
        }
        folder = cls(p, data)
        folder._created = created
        folder._aside = aside
        try:
            folder._save()
        except BaseException:
            folder.discard()
            raise
        return folder

    @classmethod
    def reopen(cls, path: str | Path, *, command: str | None = None,
               options: Mapping[str, Any] | None = None, option: str = "--out") -> OutputFolder:
        """Add files to an existing folder (e.g. a report of results already there).

        The folder's manifest, if it has one, is kept (its files stay recorded); a folder
        without one gets a new one. Nothing is written to the manifest until
        :meth:`finish`: until then it says what it said, and vouches for the earlier
        files only (a file the update replaces no longer matches its checksum, so it is
        refused until :meth:`finish` records it). :meth:`finish` records the files and
        appends the command that added them to ``"updates"`` (with its status).

        An update that fails or is interrupted (an exception in the ``with`` block) does
        not take the earlier results with it: the manifest stays as it was (status,
        files, every field), with the failed update appended to ``"updates"`` (status
        ``failed`` or ``interrupted``, why, and ``changed_files``: the files it replaced,
        created or removed, which the manifest does not vouch for). A folder that had no
        manifest is left without one, unless the update changed a file (then it is
        marked ``failed`` or ``interrupted``, as a new run would be).

        Raises
        ------
        NotADirectoryError
            If ``path`` is not a folder.
        """
        p = Path(path)
        if not p.is_dir():
            raise NotADirectoryError(f"{option} {p} is not a folder")
        man = read_manifest(p)
        prov = provenance(command)
        if man is None:
            data: dict[str, Any] = {"status": "running", "reason": None,
                                    "command": prov.pop("command"), "options": dict(options or {}),
                                    "config": None, "provenance": prov, "files": {}}
        else:
            data = json.loads(json.dumps(man.data))  # a deep copy (the manifest is JSON)
            data.setdefault("files", {})
            data.setdefault("updates", []).append(
                {"command": prov.pop("command"), "options": dict(options or {}), "provenance": prov,
                 "previous_status": man.status})
            data["status"] = "running"
        folder = cls(p, data)
        folder._reopened = True
        folder._previous = None if man is None else json.loads(json.dumps(man.data))
        folder._before = _file_stats(p)
        return folder

    @property
    def replacing(self) -> bool:
        """Whether :meth:`create` set results aside (``overwrite``) that :meth:`finish`
        will remove, or :meth:`discard` put back."""
        return self._aside is not None and not self._finished

    # -- writing -------------------------------------------------------------------------
    def path_for(self, name: str) -> Path:
        """Where a file called ``name`` (relative) goes; its parent folder exists."""
        p = self.path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def write_text(self, name: str, text: str, *, rows: int | None = None,
                   **info: Any) -> Path:
        """Write a text file atomically and record it; ``info`` goes into its entry."""
        atomic_write(self.path_for(name), text)
        return self.add(name, rows=rows, **info)

    def write_bytes(self, name: str, data: bytes, *, rows: int | None = None,
                    **info: Any) -> Path:
        """Write a binary file atomically and record it."""
        atomic_write(self.path_for(name), data)
        return self.add(name, rows=rows, **info)

    def write_json(self, name: str, data: Any, **info: Any) -> Path:
        """Write ``data`` as JSON (:func:`json_text`) atomically and record it."""
        return self.write_text(name, json_text(data), **info)

    def add(self, name: str, *, rows: int | None = None, **info: Any) -> Path:
        """Record a file already written in the folder (size, checksum, ``rows``, ``info``)."""
        p = self.path / name
        if not p.is_file():
            raise FileNotFoundError(f"{p} was not written")
        entry: dict[str, Any] = {"bytes": p.stat().st_size, "sha256": _sha256(p)}
        if rows is not None:
            entry["rows"] = int(rows)
        entry.update(info)
        self._data["files"][name] = entry
        self._save()
        return p

    def update(self, **fields: Any) -> None:
        """Add or replace top-level manifest fields (e.g. a ``summary`` or ``health``)."""
        reserved = {"status", "files", "provenance"} & set(fields)
        if reserved:
            raise ValueError(f"manifest fields {sorted(reserved)} are managed by OutputFolder")
        self._data.update(fields)
        self._save()

    def record_all(self) -> None:
        """Record every file in the folder as it is now: size, checksum, rows of a CSV.

        What :meth:`add` recorded beyond that is kept while the file is unchanged; files
        that are gone are dropped.
        """
        old = self._data.get("files", {})
        files: dict[str, dict[str, Any]] = {}
        for p in sorted(self.path.rglob("*")):
            name = p.relative_to(self.path).as_posix()
            if (not p.is_file() or name == MANIFEST_NAME or _ignored(name)
                    or (p.name.startswith(".") and p.name.endswith(".tmp"))):
                continue
            entry: dict[str, Any] = {"bytes": p.stat().st_size, "sha256": _sha256(p)}
            prev = old.get(name, {})
            if prev.get("sha256") == entry["sha256"]:
                entry = {**prev, **entry}
            if p.suffix == ".csv" and "rows" not in entry:
                with p.open("rb") as fh:
                    entry["rows"] = max(sum(1 for _ in fh) - 1, 0)
            if p.suffix in (".csv", ".npz") and "units" not in entry:
                entry.update(_column_units(p))
            files[name] = entry
        self._data["files"] = files
        self._save()

    def finish(self, status: str, reason: str | None = None) -> None:
        """Record the files written (:meth:`record_all`) and set the final status (and
        why, if it is not ``complete``)."""
        if status not in STATUSES or status == "running":
            raise ValueError(f"status must be one of {STATUSES[1:]}, got {status!r}")
        self._drop_aside()  # the results this run replaces
        self._reopened = False  # from now on the manifest is this update's
        self.record_all()
        now = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        if self._previous is not None and self._data.get("updates"):
            self._data["updates"][-1].update(status=status, reason=reason, finished=now)
        self._data["status"] = status
        self._data["reason"] = reason
        self._data["finished"] = now
        self._finished = True
        self._save()

    def discard(self) -> bool:
        """Take back a folder the run wrote nothing to: no partial output is left.

        If the folder holds only its manifest (no file was written, none is half
        written), the manifest is removed, and the folders :meth:`create` made for the
        run too (an existing folder stays, empty); what ``overwrite`` set aside is put
        back as it was. Otherwise (files written, or a folder from :meth:`reopen`)
        nothing is removed and False is returned. Afterwards the folder counts as
        finished.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> OutputFolder.create(root / "run" / "a", command="lbmpc example").discard()
        True
        >>> (root / "run").exists()
        False
        """
        if self._created is None or self._finished:
            return False
        try:
            names = [c.name for c in self.path.iterdir()
                     if self._aside is None or c.name != self._aside.name]
        except OSError:
            return False
        if names not in ([], [MANIFEST_NAME]):
            return False
        (self.path / MANIFEST_NAME).unlink(missing_ok=True)
        if self._aside is not None:  # the old results, back where they were
            for child in list(self._aside.iterdir()):
                os.rename(child, self.path / child.name)
            self._aside.rmdir()
            self._aside = None
        else:
            for folder in self._created:  # deepest first; an rmdir refuses a non-empty one
                try:
                    folder.rmdir()
                except OSError:
                    break
        self._finished = True
        return True

    def _drop_aside(self) -> None:
        """Remove what ``overwrite`` set aside (the results the run replaces)."""
        if self._aside is not None:
            shutil.rmtree(self._aside, ignore_errors=True)
            self._aside = None

    def _abandon_update(self, status: str, reason: str) -> None:
        """An update of a reopened folder failed: keep the earlier manifest (its status,
        files and fields) and note the attempt in ``"updates"`` (see :meth:`reopen`)."""
        changed = sorted(name for name, st in {**self._before, **_file_stats(self.path)}.items()
                         if self._before.get(name) != st
                         or not (self.path / name).is_file())
        self._reopened = False
        if self._previous is None:
            if changed:  # a folder without a manifest, now with files nobody vouches for
                self.finish(status, reason)
            self._finished = True
            return
        data = self._previous
        entry = dict(self._data.get("updates", [{}])[-1])
        entry.update(status=status, reason=reason, changed_files=changed,
                     finished=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
        data.setdefault("updates", []).append(entry)
        self._data = data
        self._finished = True
        self._save()

    @property
    def manifest(self) -> dict[str, Any]:
        """A copy of the manifest as it stands."""
        return json.loads(json_text(self._data))

    def _save(self) -> None:
        if self._reopened:  # an update: the manifest on disk changes at finish() only
            return
        atomic_write(self.path / MANIFEST_NAME, json_text(self._data))

    # -- context manager -----------------------------------------------------------------
    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if self._finished:
            return
        if exc_type is None:
            self.finish("complete")
            return
        interrupted = issubclass(exc_type, KeyboardInterrupt)
        status = "interrupted" if interrupted else "failed"
        reason = "stopped by Ctrl-C" if interrupted else f"{exc_type.__name__}: {exc}"
        if self._reopened:  # a failed update: the earlier results stay as they were
            self._abandon_update(status, reason)
        elif interrupted and not self.replacing:
            self.finish(status, reason)  # a new folder says it was interrupted
        elif not self.discard():  # nothing written: the folder as it was before the run
            self.finish(status, reason)
