"""What the readers and writers share: errors that name the file and the line or key, whitespace-token
readers that remember line numbers, full-precision numbers, the files a writer produces, and rotations."""

from pathlib import Path

import numpy as np

from flatport import rotations_from_rvecs
from flatport._atomic import write_text, writing


def bad(path, where, expected, got=None):
    """The ValueError of a malformed file: '<path>, <where>: expected <expected>[, got <got>]'."""
    tail = "" if got is None else f", got {got!r}"
    return ValueError(f"{path}, {where}: expected {expected}{tail}")


def read_text(path, what):
    """The text of file `path` (what: the format's name, for the message)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such file (expected {what})")
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (expected {what})") from None


class Tokens:
    """The whitespace-separated tokens of a text file, read in order (as C's fscanf reads them), each with
    its line number for the error message."""

    def __init__(self, path, what):
        self.path = Path(path)
        self.items = [
            (tok, k + 1) for k, line in enumerate(read_text(path, what).splitlines()) for tok in line.split()
        ]
        self.pos = 0

    def _next(self, name):
        if self.pos >= len(self.items):
            last = self.items[-1][1] if self.items else 1
            raise bad(self.path, f"line {last}", f"{name} (the file ends before it)")
        tok, line = self.items[self.pos]
        self.pos += 1
        return tok, line

    def number(self, name):
        tok, line = self._next(name)
        try:
            v = float(tok)
        except ValueError:
            raise bad(self.path, f"line {line}", f"{name} (a number)", tok) from None
        if not np.isfinite(v):
            raise bad(self.path, f"line {line}", f"{name} (a finite number)", tok)
        return v

    def integer(self, name):
        tok, line = self._next(name)
        try:
            return int(tok)
        except ValueError:
            raise bad(self.path, f"line {line}", f"{name} (an integer)", tok) from None

    def word(self, name):
        return self._next(name)[0]

    def line_of_next(self):
        return self.items[self.pos][1] if self.pos < len(self.items) else None


def num(x):
    """A float written so that it reads back to the same double (repr: shortest round-trip)."""
    return repr(float(x))


def save_files(files):
    """Write {Path: text | write(temporary_path)}: each file through a temporary file renamed into place (no
    half file). The CLI queues the same dict in its `Outputs`, which writes all files or none."""
    for path, content in files.items():
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            write_text(path, content)
            continue
        with writing(path) as tmp:
            content(str(tmp))


def rotation_from_quaternion_wxyz(q):
    """(3, 3) rotation of the Hamilton quaternion (w, x, y, z), normalised here."""
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_wxyz_from_rotation(R):
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method: the largest of the four
    squared components picks the stable formula)."""
    R = np.asarray(R, np.float64)
    tr = np.trace(R)
    d = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(d))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + tr)
        q = np.array([s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rotation_onto_z(m):
    """The smallest rotation Q (3, 3) with Q m = +e_z for a unit vector m (exactly the identity when m is
    +e_z; a half turn about x when m is -e_z)."""
    m = np.asarray(m, np.float64) / np.linalg.norm(m)
    axis = np.cross(m, [0.0, 0.0, 1.0])
    s = float(np.linalg.norm(axis))
    if s == 0.0:
        return np.eye(3) if m[2] > 0 else np.diag([1.0, -1.0, -1.0])
    angle = np.arctan2(s, m[2])
    return rotations_from_rvecs((axis * (angle / s))[None, :])[0]


def camera_centre(rig, c):
    """Camera c's centre in the rig's reference frame [m]: -R^T t."""
    return -rig.rotations[c].T @ rig.translations[c]


def port_in_reference(rig, c):
    """Camera c's first interface as the plane {m . X = D} of the reference frame: (m (3,), D [m]), m the unit
    normal from the camera into the water."""
    R, t = rig.rotations[c], rig.translations[c]
    port = rig.cameras[c].port
    n = np.asarray(port.normal, np.float64)
    return R.T @ n, float(port.distance) - float(n @ t)


def layers_of(port):
    """((thickness [m], ratio), ...) of a port's slabs, as floats."""
    return tuple((float(t), float(r)) for t, r in zip(port.thicknesses, port.layer_ratios, strict=True))
