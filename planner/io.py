"""File input and output at the boundary: reading TOML and JSON with one-line errors, checking
numbers read from files, and atomic writes (a reader never sees a half-written file, and a failure
leaves none), one file at a time or a command's whole batch of files at once."""

import contextlib
import fcntl
import json
import math
import os
import shutil
import signal
import tempfile
import tomllib
import uuid
from dataclasses import dataclass
from pathlib import Path

from planner.errors import InputError
from planner.limits import MAX_INPUT_FILE_BYTES

LOCK_NAME = ".sting-sim.lock"


def as_path(value, what: str) -> Path:
    """`value` (a str or os.PathLike) as a Path; InputError for None, a number or anything else."""
    if not isinstance(value, (str, os.PathLike)):
        raise InputError(f"{what} must be a file path (str or Path), got {type(value).__name__}")
    return Path(value)


def check_input_file(path, what: str) -> Path:
    """`path` as a Path; InputError '<what> not found: PATH', '... is a folder, not a file' or
    '... is not a regular file' (a device, a pipe)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder, not a file")
    if not path.exists():
        raise InputError(f"{what} not found: {path}")
    if not path.is_file():
        raise InputError(f"{what} {path} is not a regular file")
    return path


def read_input_bytes(path, what: str) -> bytes:
    """The bytes of an input file; InputError as check_input_file, or '... is larger than the
    limit' (checked before reading), or the OS's reason it cannot be read."""
    path = check_input_file(path, what)
    try:
        size = path.stat().st_size
        if size > MAX_INPUT_FILE_BYTES:
            raise InputError(f"{path}: {size} bytes is larger than the limit of {MAX_INPUT_FILE_BYTES} bytes "
                             f"for an input file")
        return path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def read_text(path, what: str) -> str:
    """The text of a UTF-8 input file; InputError as read_input_bytes, or '... not a UTF-8 text file'."""
    try:
        return read_input_bytes(path, what).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None


def read_toml(path, what: str) -> dict:
    """The parsed TOML file; InputError '<what> not found: PATH' or 'PATH: malformed TOML: ...'."""
    text = read_text(path, what)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: malformed TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{path}: malformed TOML: nested too deeply") from None
    _check_numbers(data, path, "TOML")
    return data


def read_json(path, what: str):
    """The parsed JSON file; InputError '<what> not found: PATH' or 'PATH: malformed JSON: ...'
    (also for nesting too deep to parse and integers too long or too large for a float)."""
    text = read_text(path, what)
    try:
        data = json.loads(text)
    except RecursionError:
        raise InputError(f"{path}: malformed JSON: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, and Python's limit on the digits of an int
        raise InputError(f"{path}: malformed JSON: {exc}") from None
    _check_numbers(data, path, "JSON")
    return data


def _check_numbers(data, path, kind: str) -> None:
    """InputError if any integer in the parsed document is beyond the range of a float (every
    number is used as one). Iterative, so it cannot overflow the stack."""
    stack = [data]
    while stack:
        v = stack.pop()
        if isinstance(v, dict):
            stack.extend(v.values())
        elif isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > _MAX_EXACT and not _fits_float(v):
            raise InputError(f"{path}: malformed {kind}: an integer of {len(str(abs(v)))} digits is beyond "
                             f"the range of a float")


_MAX_EXACT = 2**53  # ints up to this are floats without question; beyond, try the conversion


def _fits_float(v: int) -> bool:
    try:
        float(v)
    except OverflowError:
        return False
    return True


def finite_float(value, where: str) -> float:
    """`value` (an int or float read from a file, not a bool) as a finite float, or InputError
    '<where> must be a (finite) number'."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where} must be a number, got {value!r}")
    try:
        out = float(value)
    except OverflowError:
        out = math.inf
    if not math.isfinite(out):
        raise InputError(f"{where} must be a finite number, got {short_repr(value)}")
    return out


def check_weights(weights, what: str = "weights") -> None:
    """InputError unless eq. 10's weights (alpha, beta, gamma) are >= 0 and sum to 1 (to 1e-9)."""
    if any(w < 0 for w in weights) or abs(sum(weights) - 1) > 1e-9:
        raise InputError(f"{what} must be >= 0 and sum to 1, got {tuple(weights)}")


def short_repr(value) -> str:
    """repr(value), cut to ~40 characters for a one-line message."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def atomic_write_bytes(path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and a rename;
    InputError 'cannot write PATH: reason' when the OS refuses (disk full, permissions), or when
    `path` is a device, a pipe or a socket (the rename would put a file in its place)."""
    path = Path(path)
    _refuse_special(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_json(path, obj) -> None:
    """Write `obj` as indented JSON, atomically; standard JSON only (ValueError for a NaN or an
    infinity, which JSON has not: writers give None for a number that is not finite)."""
    atomic_write_bytes(path, (json.dumps(obj, indent=1, allow_nan=False) + "\n").encode())


def check_output_dir(path, what: str = "--out") -> None:
    """InputError unless `path` is, or can be created as, a writable folder: it must not be a
    file, nor lie under one, and a temporary file must be creatable in it (or in its nearest
    existing parent). Creates nothing that stays."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {path} is a file, not a folder")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{what} {path}: {existing} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing, prefix=".sting-sim-probe-"):
            pass
    except OSError as exc:
        raise InputError(f"{what} {path}: cannot write in {existing}: {exc.strerror or exc}") from None


def check_output_file(path, what: str = "--out") -> None:
    """InputError unless a file can be written at `path` (not a folder, nor a device, a pipe or a
    socket, its folder writable)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{what} {path} is a folder, not a file")
    _refuse_special(path, what)
    check_output_dir(path.parent, what=f"{what} {path}: folder")


def _refuse_special(path: Path, what: str = "cannot write") -> None:
    """InputError when `path` exists and is neither a regular file nor a folder (/dev/null, a
    FIFO): a file written there by a rename would replace it."""
    if path.exists() and not (path.is_file() or path.is_dir()):
        raise InputError(f"{what} {path}: not a regular file (a device, a pipe or a socket), which writing "
                         f"would replace")


@dataclass(frozen=True)
class Batch:
    """A command's outputs in the making: write them into `dir`; `run_id` names this batch (it may
    be recorded in the files, to tell which command wrote them)."""

    dir: Path
    run_id: str


@contextlib.contextmanager
def output_batch(out_dir):
    """Yield a Batch whose folder lies inside `out_dir`; on success move every file written there
    into `out_dir` together, under an exclusive lock on out_dir/.sting-sim.lock and with Ctrl-C
    held back, so two commands writing one folder never mix their files. On failure nothing is
    moved and folders created here are removed again."""
    out_dir = Path(out_dir)
    created = _missing_parents(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=out_dir, prefix=".sting-sim-batch-"))
    except OSError as exc:
        raise InputError(f"cannot write {out_dir}: {exc.strerror or exc}") from None
    try:
        yield Batch(tmp, uuid.uuid4().hex)
        _commit(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:  # the folder is ours: its lock file too
            (out_dir / LOCK_NAME).unlink(missing_ok=True)
        for folder in created:  # deepest first; only if still empty
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def _missing_parents(path: Path) -> list[Path]:
    """`path` and those of its parents that do not exist yet, deepest first."""
    missing = []
    while not path.exists():
        missing.append(path)
        path = path.parent
    return missing


def _commit(tmp: Path, out_dir: Path) -> None:
    files = sorted(tmp.iterdir())
    for f in files:  # before any is moved: all or none
        _refuse_special(out_dir / f.name)
    signal_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        with open(out_dir / LOCK_NAME, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            for f in files:
                os.replace(f, out_dir / f.name)
    except OSError as exc:
        raise InputError(f"cannot write {out_dir}: {exc.strerror or exc}") from None
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, signal_mask)
