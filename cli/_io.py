"""The CLI's failure path: output paths checked before the work, all outputs of a command written together.

`check_output(path, option)` runs when a command starts, so a bad `--yaml bad/r.yaml` fails in the first second
and not after the calibration. `Outputs` collects what a command writes: every file goes to a temporary file in
its target folder, and only when all are written are they renamed into place. If anything fails, the temporary
files are removed and nothing that was there before changes.

`CommandError` is an expected failure with a one-line message (main prints it, exit status 1).
"""

import contextlib
import json
import os
from pathlib import Path


class CommandError(ValueError):
    """An expected failure of a command: bad input, a path that cannot be written, a solver that failed."""


def check_output(path, option, suffixes=None):
    """The output file `path` of `option` as a Path, after checking that it can be written: not a folder, its
    folder exists and is writable, its name ends in one of `suffixes` (if given)."""
    path = Path(path)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise CommandError(f"{option} {path}: the file name must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise CommandError(f"{option} {path}: is a folder; give a file name")
    _check_folder(path.parent, option, path)
    return path


def check_output_folder(path, option):
    """An output folder (created when the outputs are written): not a file, its parent writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CommandError(f"{option} {path}: exists and is not a folder")
    if path.is_dir():
        _check_folder(path, option, path)
    else:
        _check_folder(path.parent, option, path)
    return path


def _check_folder(folder, option, path):
    folder = folder if str(folder) else Path(".")
    if folder.exists() and not folder.is_dir():
        raise CommandError(f"{option} {path}: {folder} is a file, not a folder")
    if not folder.is_dir():
        raise CommandError(f"{option} {path}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise CommandError(f"{option} {path}: folder {folder} is not writable")


def check_input(path, option):
    """An input file that must exist and be a file."""
    path = Path(path)
    if not path.exists():
        raise CommandError(f"{option} {path}: no such file")
    if not path.is_file():
        raise CommandError(f"{option} {path}: not a file")
    return path


class Outputs:
    """All outputs of a command, written together (see the module docstring).

    add_text(path, text) and add_file(path, write) (write(temporary_path) creates the file, e.g. cv2's
    FileStorage or matplotlib; the temporary name keeps the suffix, since such writers choose the format by it)
    queue a file; commit() writes and renames them all.
    """

    def __init__(self):
        self._queue = []

    def add_text(self, path, text):
        def write(tmp):
            with open(tmp, "w", newline="") as f:
                f.write(text)

        self._queue.append((Path(path), write, False))

    def add_json(self, path, doc):
        """A JSON document: numpy and jax arrays as lists, and every value that is not finite (NaN, inf) as
        null, which JSON has (it has no NaN): readers take null as "not determined"."""
        from flatport.calib import jsonable

        self.add_text(path, json.dumps(jsonable(doc), indent=2, allow_nan=False))

    def add_stream(self, path, write_to):
        """write_to(file object) writes the file's text (large outputs, written row by row)."""

        def write(tmp):
            with open(tmp, "w", newline="") as f:
                write_to(f)

        self._queue.append((Path(path), write, False))

    def add_file(self, path, write):
        self._queue.append((Path(path), write, True))

    def paths(self):
        return [p for p, _, _ in self._queue]

    def commit(self):
        """Write every queued file to a temporary file next to its target, then rename all of them; on any
        failure remove the temporary files (and folders this call created) and re-raise."""
        from flatport import atomic

        temps, made = [], []
        try:
            for path, write, external in self._queue:
                made += _make_folder(path.parent)
                # the umask's mode, a name that says which process made it (a killed run's is removed here)
                tmp = atomic.temporary_beside(path)
                temps.append((tmp, path))
                write(tmp)
                # cv2's FileStorage reports some failures only by not writing
                if external and (not Path(tmp).is_file() or Path(tmp).stat().st_size == 0):
                    raise CommandError(f"{path}: could not be written")
            for tmp, path in temps:
                os.replace(tmp, path)
            temps = []
        finally:
            for tmp, _ in temps:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
            if temps:
                for folder in reversed(made):
                    with contextlib.suppress(OSError):
                        folder.rmdir()
        self._queue = []


def write_all(writers):
    """{path: write(temporary_path)}: `Outputs.add_file` for each, then commit."""
    outputs = Outputs()
    for path, write in writers.items():
        outputs.add_file(path, write)
    outputs.commit()


def _make_folder(folder):
    """Create `folder` (and missing parents); return the folders created, outermost first."""
    missing = []
    f = Path(folder)
    while not f.exists():
        missing.append(f)
        f = f.parent
    for m in reversed(missing):
        m.mkdir()
    return list(reversed(missing))
