"""The result of `calibrate_rig`, with a JSON-ready dictionary and the stereo pair of any two cameras."""

import dataclasses

import numpy as np

from ._report import FitReport
from ._rig import Rig, StereoRig
from ._serial import camera_to_dict, jsonable, port_to_dict


@dataclasses.dataclass
class RigResult(FitReport):
    """Outcome of `calibrate_rig`.

    names: camera names, the first the reference; rig (property): the `calib.Rig`; cameras: name -> calibrated `RefractiveCamera` (its port in
    its own frame); ports (property): name -> `FlatPort`; cam_from_ref: name -> (R (3, 3), t (3,)) with
    x_cam = R x_ref + t; shared_port: whether one interface serves every camera, then `interface` is that
    `FlatPort` in the reference frame (else None); rms [px] over all inlier corners, rms_per_camera,
    per_frame_rms (V, C) (NaN where a camera missed a frame); sigma_px: the pixel noise estimated from the
    residuals; std: {name: std} in natural units: the shared port's normal_a/b, distance, ratio,
    thickness<i> unprefixed, a camera's own port's prefixed "<name>_", the rig's "<name>_rvec0..2" [rad] and
    "<name>_t0..2" [m]; normal_std_deg: port -> angular std of its normal; corr_names, corr: their
    correlation; determined: port -> free groups; held: port -> {group: (value, reason)} (ports are "shared"
    or the camera names); model_tests; rvecs, tvecs (V, 3): ref_from_board, x_ref = R(rvec) x_board + tvec;
    inliers: name -> per frame its (M,) mask in that camera's corner order (None: it missed the frame);
    success/result/result_code/num_steps: the final solve; timings [s]; verdicts: port -> {group: `Verdict`}
    (determined / at_bound / not_determined / held, as in mono: `_verdicts`), the ports keyed as in `held`;
    warnings: implausible estimates, each naming its port ("<port>: ..."), and a poor fit (RMS far above
    the noise, a port on its floor, a baseline far from its start, a contradicted prior; `_rig_global`);
    port_groups: port name -> the cameras behind it (ports are keyed by these names in determined, held,
    verdicts; a port of one camera is named as its camera, the single shared one "shared"). A camera's
    intrinsics (refine_intrinsics) are the camera's, never a port's: "<camera>_k_fx".. in std,
    determined[camera], held[camera] and verdicts[camera]["intrinsics"], whatever port it looks through.
    """

    names: tuple
    cameras: dict
    cam_from_ref: dict
    shared_port: bool
    interface: object
    rms: float
    rms_per_camera: dict
    per_frame_rms: np.ndarray
    sigma_px: float
    std: dict
    normal_std_deg: dict
    corr_names: tuple
    corr: np.ndarray
    held: dict
    determined: dict
    model_tests: list
    rvecs: np.ndarray
    tvecs: np.ndarray
    success: bool
    result: str
    result_code: int
    num_steps: int
    inliers: dict
    timings: dict
    uncertainty: object = dataclasses.field(repr=False, default=None)
    verdicts: dict = dataclasses.field(default_factory=dict)  # port -> {group: `_verdicts.Verdict`}
    warnings: list = dataclasses.field(default_factory=list)  # implausible estimates, a poor fit
    port_groups: dict = dataclasses.field(default_factory=dict)  # port name -> the names of its cameras

    @property
    def ports(self):
        """name -> the camera's `FlatPort` in its own frame."""
        return {n: c.port for n, c in self.cameras.items()}

    @property
    def rig(self):
        """The calibrated `calib.Rig` (cameras in `names` order, cam_from_ref poses); save it with `.save`."""
        groups = {p: tuple(self.names.index(n) for n in ns) for p, ns in self.port_groups.items()}
        return Rig(
            [self.cameras[n] for n in self.names],
            [self.cam_from_ref[n][0] for n in self.names],
            [self.cam_from_ref[n][1] for n in self.names],
            port_groups=groups or None,
            camera_names=self.names,
        )

    def stereo_rig(self, left: str, right: str) -> StereoRig:
        """`StereoRig` of two of the cameras (x_right = R x_left + t), for `reconstruct.triangulate`."""
        for name in (left, right):
            if name not in self.cameras:
                raise ValueError(
                    f"no camera {name!r} in this rig (cameras: {', '.join(map(str, self.names))})"
                )
        return self.rig.pair(self.names.index(left), self.names.index(right))

    def to_dict(self) -> dict:
        return jsonable(
            dict(
                cameras={
                    n: dict(
                        camera_to_dict(c),
                        R_from_ref=self.cam_from_ref[n][0],
                        t_from_ref=self.cam_from_ref[n][1],
                        rms_px=self.rms_per_camera[n],
                    )
                    for n, c in self.cameras.items()
                },
                reference=self.names[0],
                shared_port=self.shared_port,
                port_groups={p: list(ns) for p, ns in self.port_groups.items()},
                interface=None if self.interface is None else port_to_dict(self.interface),
                rms_px=self.rms,
                per_frame_rms_px=self.per_frame_rms,
                **self._uncertainty_dict(),
                determined={k: list(v) for k, v in self.determined.items()},
                held={
                    p: {g: dict(value=v[0], reason=v[1]) for g, v in h.items()} for p, h in self.held.items()
                },
                model_tests=self.model_tests,
                rvecs=self.rvecs,
                tvecs=self.tvecs,
                solver=self._solver_dict(),
                n_outliers=int(
                    sum(int((~m).sum()) for masks in self.inliers.values() for m in masks if m is not None)
                ),
                timings_s=self.timings,
                verdicts={p: {g: v.to_dict() for g, v in vs.items()} for p, vs in self.verdicts.items()},
                warnings=list(self.warnings),
            )
        )
