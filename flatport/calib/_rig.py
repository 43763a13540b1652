"""A calibrated stereo rig of two refractive cameras, and JSON (de)serialisation of cameras and rigs.

Extrinsics: x_right = R x_left + t (cv2.stereoCalibrate's convention), metres. `reconstruct.triangulate` takes
the rig (attributes left, right, R, t).
"""

import dataclasses
import json
import os
import tempfile
from pathlib import Path

import numpy as np

import flatport

SCHEMA = "flatport.stereo_rig/1"


def camera_to_dict(camera):
    """JSON-ready dict of a RefractiveCamera: K, dist, port (normal, distance, ratio, layers)."""
    port = camera.port
    return dict(
        K=np.asarray(camera.K).tolist(),
        dist=np.asarray(camera.dist).tolist(),
        port=dict(
            normal=np.asarray(port.normal).tolist(),
            distance=float(port.distance),
            ratio=float(port.ratio),
            layers=[[float(t), float(r)] for t, r in zip(port.thicknesses, port.layer_ratios, strict=True)],
        ),
    )


def camera_from_dict(d, name="camera"):
    """RefractiveCamera from `camera_to_dict`'s dict; ValueError naming the key for anything that cannot be
    right (missing keys, non-numbers, NaN, a zero normal, a distance or ratio <= 0). dist and port.layers may
    be left out (no distortion, no slabs)."""
    if not isinstance(d, dict):
        raise ValueError(f"{name}: expected an object with K, dist, port, got {type(d).__name__}")
    keys = "needs K, dist, port{normal, distance, ratio, layers}"
    try:
        p = d["port"]
        if not isinstance(p, dict):
            raise ValueError(f"port must be an object, got {type(p).__name__}")
        layers = p.get("layers", [])
        if not isinstance(layers, list | tuple) or not all(isinstance(x, list | tuple) for x in layers):
            raise ValueError(f"port.layers must be a list of [thickness, ratio] pairs, got {layers!r}")
        port = flatport.FlatPort(p["normal"], p["distance"], p["ratio"], layers=[tuple(x) for x in layers])
        return flatport.RefractiveCamera(d["K"], d.get("dist", []), port)
    except KeyError as err:
        raise ValueError(f"{name}: missing key {err} ({keys})") from None
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}: {err}") from None


@dataclasses.dataclass(frozen=True)
class StereoRig:
    """Two refractive cameras and right_from_left: x_right = R @ x_left + t."""

    left: flatport.RefractiveCamera
    right: flatport.RefractiveCamera
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R, t = flatport.checks.stereo_rig(self.left, self.right, self.R, self.t)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @property
    def baseline(self):
        """Distance between the camera centres [m]."""
        return float(np.linalg.norm(self.t))

    def to_dict(self):
        return dict(
            schema=SCHEMA,
            left=camera_to_dict(self.left),
            right=camera_to_dict(self.right),
            R=self.R.tolist(),
            t=self.t.tolist(),
        )

    @classmethod
    def from_dict(cls, d):
        """StereoRig from `to_dict`'s dict (or a calibrate-stereo result with the rig under "rig"); ValueError
        for anything that cannot be a rig."""
        if not isinstance(d, dict):
            raise ValueError(f"not a stereo rig: expected a JSON object, got {type(d).__name__}")
        if "schema" not in d and isinstance(d.get("rig"), dict):
            d = d["rig"]  # the result JSON of `flatport calibrate-stereo` carries the rig under "rig"
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a stereo rig file: schema {d.get('schema')!r}, expected {SCHEMA!r}")
        missing = [k for k in ("left", "right", "R", "t") if k not in d]
        if missing:
            raise ValueError(f"stereo rig: missing key(s) {', '.join(missing)} (needs left, right, R, t)")
        left, right = camera_from_dict(d["left"], "left"), camera_from_dict(d["right"], "right")
        try:
            return cls(left, right, d["R"], d["t"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"stereo rig: {err}") from None

    def save(self, path):
        """Write the rig as JSON (atomically: a temporary file renamed, so a failure leaves no half file)."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    @classmethod
    def load(cls, path):
        """StereoRig from a JSON file; ValueError (naming the file) if it cannot be a rig."""
        try:
            doc = json.loads(Path(path).read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
        except UnicodeDecodeError:
            raise ValueError(f"{path}: not a text (JSON) file") from None
        try:
            return cls.from_dict(doc)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None
