"""Files written whole or not at all: a temporary file beside the target, renamed onto it when complete.

Every writer of flatport (`calib.Rig.save`, the `flatport` command's outputs) goes through here, so that

- a reader never sees half a file: the rename is atomic within a folder;
- the result has the mode the umask implies (0644 under umask 022), like any file a program creates:
  the temporary file is created with 0666 & ~umask (tempfile.mkstemp's 0600 would survive the rename and
  hide the results from colleagues on a shared machine);
- a temporary file that a killed run left beside its target is removed by the next write there. Its name,
  `.{target name}.{pid}-{random}.tmp{suffix}`, records the process that made it; one whose process is gone
  is stale. A live process's files (another run writing the same folder now) are left alone.
"""

import contextlib
import os
import re
import secrets
from pathlib import Path

_MARK = ".tmp"


def _temporary_name(path, pid, token):
    return f".{path.name}.{pid}-{token}{_MARK}{path.suffix}"


def _process_alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True  # another user's process, or a pid this system cannot check: leave its files alone
    return True


def stale_temporaries(path):
    """Temporary files beside `path` that a run writing `path` left and whose process no longer exists."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    pattern = re.compile(
        re.escape(f".{path.name}.") + r"(\d+)-[0-9a-f]+" + re.escape(f"{_MARK}{path.suffix}") + r"\Z"
    )
    out = []
    with contextlib.suppress(OSError):
        for entry in folder.iterdir():
            m = pattern.match(entry.name)
            if m and entry.is_file() and not _process_alive(int(m.group(1))):
                out.append(entry)
    return sorted(out)


def remove_stale_temporaries(path):
    """Remove `stale_temporaries(path)`; returns the paths removed."""
    removed = []
    for stale in stale_temporaries(path):
        with contextlib.suppress(FileNotFoundError):
            stale.unlink()
            removed.append(stale)
    return removed


def temporary_beside(path):
    """Create an empty temporary file in `path`'s folder (mode 0666 & ~umask) and return its Path, after
    removing the stale temporary files of earlier runs. The name keeps `path`'s suffix (writers such as
    cv2.FileStorage and matplotlib choose the format by it)."""
    path = Path(path)
    remove_stale_temporaries(path)
    folder = path.parent if str(path.parent) else Path(".")
    while True:
        tmp = folder / _temporary_name(path, os.getpid(), secrets.token_hex(4))
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp


@contextlib.contextmanager
def writing(path):
    """`with writing(path) as tmp:` write the file at `tmp`; on leaving the block it is renamed onto `path`,
    or removed if the block raised (nothing at `path` changes then)."""
    tmp = temporary_beside(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path, text):
    """Write `text` to `path` whole or not at all (UTF-8, newlines as given)."""
    with writing(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
