"""A rig of refractive cameras: `Rig` (C cameras) and `StereoRig` (its two-camera case), with JSON files.

Each camera has its own OpenCV camera frame and its own `FlatPort` in that frame. A `Rig` holds every
camera's pose cam_from_ref: x_cam = rotations[c] @ x_ref + translations[c] (metres); a `StereoRig` is a Rig
whose reference is the left camera, so x_right = R x_left + t (cv2.stereoCalibrate's convention).
`reconstruct.triangulate` takes a stereo rig (attributes left, right, R, t).
"""

import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import flatport
from flatport._typing import ArrayLike, Float, PathLike, Real, Vector3

from ._serial import camera_from_dict, camera_to_dict

RIG_SCHEMA = "flatport.rig/1"
SCHEMA = "flatport.stereo_rig/1"


def _read_json(path):
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text (JSON) file") from None


def _unnest(d, what):
    """The rig's dict: d itself, or d["rig"] for the result JSON of `flatport calibrate-stereo`."""
    if not isinstance(d, dict):
        raise ValueError(f"not a {what}: expected a JSON object, got {type(d).__name__}")
    if "schema" not in d and isinstance(d.get("rig"), dict):
        d = d["rig"]
    return d


def _require(d, keys, what):
    missing = [k for k in keys if k not in d]
    if missing:
        raise ValueError(f"{what}: missing key(s) {', '.join(missing)} (needs {', '.join(keys)})")


def _check_groups(groups, n):
    """{port name: tuple of camera indices} covering each of n cameras once, or None; ValueError otherwise."""
    if groups is None:
        return None
    if not isinstance(groups, dict) or not groups:
        raise ValueError(f"port_groups must be a dict port name -> camera indices, got {groups!r}")
    out, seen = {}, []
    for name, members in groups.items():
        try:
            members = tuple(int(m) for m in members)
        except (TypeError, ValueError):
            raise ValueError(f"port_groups[{name!r}] must list camera indices, got {members!r}") from None
        if not members or any(not 0 <= m < n for m in members):
            raise ValueError(f"port_groups[{name!r}] = {list(members)}: give indices of the {n} cameras")
        out[str(name)] = members
        seen += members
    if sorted(seen) != list(range(n)):
        raise ValueError(f"port_groups must put each of the {n} cameras behind exactly one port, got {out}")
    return out


def entry(field, index, doc):
    """A read-only property: item `index` of the attribute `field` (a stereo pair's side of a pair of them)."""
    return property(lambda self: getattr(self, field)[index], doc=doc)


@dataclasses.dataclass(frozen=True, init=False, eq=False)
class Rig:
    """C >= 1 refractive cameras and their poses cam_from_ref, (C, 3, 3) rotations and (C, 3) translations
    [m]: x_cam = rotations[c] @ x_ref + translations[c]. image_size: (width, height) [px] if known.
    port_groups: port name -> the indices of the cameras behind it (every camera in one group), if known
    (each camera's `port` is then its group's interface seen from that camera); camera_names: the cameras'
    names, if known."""

    cameras: tuple
    rotations: np.ndarray
    translations: np.ndarray
    image_size: tuple | None
    port_groups: dict | None = None
    camera_names: tuple | None = None

    def __init__(
        self,
        cameras: Sequence[flatport.RefractiveCamera],
        rotations: Real[ArrayLike, "C 3 3"] | Sequence[Real[ArrayLike, "3 3"]],
        translations: Real[ArrayLike, "C 3"] | Sequence[Vector3],
        image_size: tuple[int, int] | None = None,
        port_groups: Mapping[str, Sequence[int]] | None = None,
        camera_names: Sequence[str] | None = None,
    ) -> None:
        cameras = tuple(cameras)
        if not cameras:
            raise ValueError("cameras must hold at least one flatport.RefractiveCamera")
        for i, cam in enumerate(cameras):
            flatport.checks.instance(
                cam, f"cameras[{i}]", flatport.RefractiveCamera, "flatport.RefractiveCamera"
            )
        if len(rotations) != len(cameras) or len(translations) != len(cameras):
            raise ValueError(
                f"{len(cameras)} cameras need {len(cameras)} rotations and translations, got "
                f"{len(rotations)} and {len(translations)}"
            )
        poses = [
            flatport.checks.extrinsics(R, t, f"cam_from_ref of camera {c} (x_cam = R x_ref + t)")
            for c, (R, t) in enumerate(zip(rotations, translations, strict=True))
        ]
        object.__setattr__(self, "cameras", cameras)
        object.__setattr__(self, "rotations", np.stack([np.asarray(R) for R, _ in poses]))
        object.__setattr__(self, "translations", np.stack([np.asarray(t) for _, t in poses]))
        size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        object.__setattr__(self, "image_size", size)
        object.__setattr__(self, "port_groups", _check_groups(port_groups, len(cameras)))
        if camera_names is not None:
            camera_names = tuple(str(n) for n in camera_names)
            if len(camera_names) != len(cameras) or len(set(camera_names)) != len(cameras):
                raise ValueError(
                    f"camera_names must give {len(cameras)} distinct names, got {camera_names!r}"
                )
        object.__setattr__(self, "camera_names", camera_names)

    @property
    def n_cameras(self):
        return len(self.cameras)

    def cam_from_cam(self, dst: int, src: int) -> tuple[Float[np.ndarray, "3 3"], Float[np.ndarray, "3"]]:
        """(R, t) with x_dst = R x_src + t between cameras `src` and `dst`."""
        R = self.rotations[dst] @ self.rotations[src].T
        return R, self.translations[dst] - R @ self.translations[src]

    def points_in_camera(
        self, points_in_ref: Real[ArrayLike, "N 3"], camera: int
    ) -> Float[np.ndarray, "N 3"]:
        """(N, 3) points in the reference frame -> camera `camera`'s frame (numpy)."""
        return np.asarray(points_in_ref, np.float64) @ self.rotations[camera].T + self.translations[camera]

    def board_pose_in_camera(
        self, rvec: Real[ArrayLike, "3"], tvec: Real[ArrayLike, "3"], camera: int
    ) -> tuple[Float[np.ndarray, "3"], Float[np.ndarray, "3"]]:
        """A board-to-reference pose (rvec (3,), tvec (3,)) -> the board-to-camera pose (numpy)."""
        R_ref = np.asarray(flatport.rotation_from_rvec(jnp.asarray(rvec, jnp.float64)))
        R = self.rotations[camera] @ R_ref
        t = self.rotations[camera] @ np.asarray(tvec, np.float64) + self.translations[camera]
        return np.asarray(flatport.rvec_from_rotation(jnp.asarray(R))), t

    def pair(self, left: int, right: int) -> "StereoRig":
        """The `StereoRig` of cameras `left` and `right` (its R, t: right_from_left)."""
        R, t = self.cam_from_cam(right, left)
        return StereoRig(self.cameras[left], self.cameras[right], R, t, self.image_size)

    def _layout(self):
        """to_dict's schema, cameras and poses (a StereoRig writes its own), without the image size."""
        return dict(
            schema=RIG_SCHEMA,
            cameras=[camera_to_dict(c) for c in self.cameras],
            rotations=self.rotations.tolist(),
            translations=self.translations.tolist(),
        )

    def to_dict(self) -> dict:
        d = self._layout()
        if self.image_size is not None:
            d["image_size"] = list(self.image_size)
        if self.port_groups is not None:
            d["port_groups"] = {p: list(m) for p, m in self.port_groups.items()}
        if self.camera_names is not None:
            d["camera_names"] = list(self.camera_names)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> "Rig":
        """A Rig from `Rig.to_dict` or `StereoRig.to_dict` (also nested under "rig", as in the result JSON of
        `flatport calibrate-stereo`): a stereo file gives a `StereoRig`. ValueError for what cannot be a rig."""
        d = _unnest(d, "rig")
        if d.get("schema") == SCHEMA:
            return StereoRig.from_dict(d)
        if d.get("schema") != RIG_SCHEMA:
            raise ValueError(
                f"not a rig file: schema {d.get('schema')!r}, expected {RIG_SCHEMA!r} or {SCHEMA!r}"
            )
        _require(d, ("cameras", "rotations", "translations"), "rig")
        cams = [camera_from_dict(c, f"cameras[{i}]") for i, c in enumerate(d["cameras"])]
        try:
            return Rig(
                cams, d["rotations"], d["translations"], d.get("image_size"), d.get("port_groups"),
                d.get("camera_names"),
            )  # fmt: skip
        except (TypeError, ValueError) as err:
            raise ValueError(f"rig: {err}") from None

    def save(self, path: PathLike) -> None:
        """Write the rig as JSON (atomically: a temporary file renamed, so a failure leaves no half file)."""
        flatport.atomic.write_text(path, json.dumps(self.to_dict(), indent=2, allow_nan=False))

    @classmethod
    def load(cls, path: PathLike) -> "Rig":
        """The rig of a JSON file; ValueError (naming the file) if it cannot be a rig."""
        doc = _read_json(path)
        try:
            return cls.from_dict(doc)
        except ValueError as err:
            raise ValueError(f"{path}: {err}") from None


@dataclasses.dataclass(frozen=True, init=False, eq=False)
class StereoRig(Rig):
    """Two refractive cameras and right_from_left: x_right = R @ x_left + t (the left camera is the reference)."""

    def __init__(
        self,
        left: flatport.RefractiveCamera,
        right: flatport.RefractiveCamera,
        R: Real[ArrayLike, "3 3"],
        t: Vector3,
        image_size: tuple[int, int] | None = None,
    ) -> None:
        R, t = flatport.stereo_rig_parts(left, right, R, t)
        super().__init__((left, right), (np.eye(3), R), (np.zeros(3), t), image_size)

    left = entry("cameras", 0, "The left camera (the reference).")
    right = entry("cameras", 1, "The right camera.")
    R = entry("rotations", 1, "right_from_left's rotation: x_right = R x_left + t.")
    t = entry("translations", 1, "right_from_left's translation [m].")

    @property
    def baseline(self):
        """Distance between the camera centres [m]."""
        return float(np.linalg.norm(self.t))

    def to_right(self, points_left: Real[ArrayLike, "N 3"]) -> Float[np.ndarray, "N 3"]:
        """(N, 3) points in the left frame -> the right frame."""
        return self.points_in_camera(points_left, 1)

    def right_pose(
        self, rvec: Real[ArrayLike, "3"], tvec: Real[ArrayLike, "3"]
    ) -> tuple[Float[np.ndarray, "3"], Float[np.ndarray, "3"]]:
        """Board-to-left pose -> board-to-right pose (rvec (3,), tvec (3,))."""
        return self.board_pose_in_camera(rvec, tvec, 1)

    def _layout(self):
        return dict(
            schema=SCHEMA,
            left=camera_to_dict(self.left),
            right=camera_to_dict(self.right),
            R=self.R.tolist(),
            t=self.t.tolist(),
        )

    @classmethod
    def from_dict(cls, d: Mapping) -> "StereoRig":
        """StereoRig from `to_dict`'s dict (or a calibrate-stereo result with the rig under "rig"); ValueError
        for anything that cannot be a rig."""
        d = _unnest(d, "stereo rig")
        if d.get("schema") != SCHEMA:
            raise ValueError(f"not a stereo rig file: schema {d.get('schema')!r}, expected {SCHEMA!r}")
        _require(d, ("left", "right", "R", "t"), "stereo rig")
        left, right = camera_from_dict(d["left"], "left"), camera_from_dict(d["right"], "right")
        try:
            return cls(left, right, d["R"], d["t"], d.get("image_size"))
        except (TypeError, ValueError) as err:
            raise ValueError(f"stereo rig: {err}") from None
