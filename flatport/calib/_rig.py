"""A calibrated stereo rig of two refractive cameras, and JSON (de)serialisation of cameras and rigs.

Extrinsics: x_right = R x_left + t (cv2.stereoCalibrate's convention), metres. `reconstruct.triangulate` takes
the rig (attributes left, right, R, t).
"""

import dataclasses
import json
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
    try:
        p = d["port"]
        port = flatport.FlatPort(
            p["normal"], p["distance"], p["ratio"], layers=[tuple(x) for x in p["layers"]]
        )
        return flatport.RefractiveCamera(
            np.asarray(d["K"], np.float64), np.asarray(d["dist"], np.float64), port
        )
    except KeyError as err:
        raise ValueError(
            f"{name}: missing key {err} (needs K, dist, port{{normal, distance, ratio, layers}})"
        ) from err


@dataclasses.dataclass(frozen=True)
class StereoRig:
    """Two refractive cameras and right_from_left: x_right = R @ x_left + t."""

    left: flatport.RefractiveCamera
    right: flatport.RefractiveCamera
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = np.asarray(self.R, np.float64)
        t = np.asarray(self.t, np.float64).reshape(-1)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) <= 0:
            raise ValueError(f"R must be a (3, 3) rotation matrix, got {R!r}")
        if t.shape != (3,):
            raise ValueError(f"t must have shape (3,), got {t.shape}")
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
        if "schema" not in d and isinstance(d.get("rig"), dict):
            d = d["rig"]  # the result JSON of `flatport calibrate-stereo` carries the rig under "rig"
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a stereo rig file: schema {d.get('schema')!r}, expected {SCHEMA!r}")
        return cls(camera_from_dict(d["left"], "left"), camera_from_dict(d["right"], "right"), d["R"], d["t"])

    def save(self, path):
        """Write the rig as JSON (atomically: a temporary file renamed, so a failure leaves no half file)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2))
        tmp.replace(path)

    @classmethod
    def load(cls, path):
        return cls.from_dict(json.loads(Path(path).read_text()))
