"""calib: calibration of flat-port housings (mono, stereo and rigs of N cameras) from views of a known target.

Public API (everything else is private).
"""

from typing import TYPE_CHECKING

from flatport._lazy import lazy_exports as _lazy_exports

# Every name is loaded on first use (PEP 562), so that a command that needs one of them (StereoRig, to
# read a rig file) does not import the whole package: its solvers (optimistix, lineax), the detectors
# (OpenCV) and scipy (issue 26 point 6: small jobs start fast; benchmarks/cli_bench.py --small).
_LAZY = {
    "cramer_rao_bound": "_bounds",
    "stereo_cramer_rao_bound": "_bounds",
    "ViewDetection": "_detect",
    "detect_board": "_detect",
    "detect_views": "_detect",
    "calibrate_housing": "_housing",
    "calibrate_in_air": "_inair",
    "detect_chessboard": "_inair",
    "refine_distortion": "_lens",
    "CalibOptions": "_options",
    "HousingResult": "_result",
    "Rig": "_rig",
    "StereoRig": "_rig",
    "rig_cramer_rao_bound": "_bounds",
    "calibrate_rig": "_rig_fit",
    "RigResult": "_rig_result",
    "SceneOptions": "_scene",
    "SceneResult": "_scene",
    "refine_from_scene": "_scene",
    "SceneObservations": "_scene_obs",
    "scene_tracks": "_scene_tracks",
    "camera_from_dict": "_serial",
    "camera_to_dict": "_serial",
    "jsonable": "_serial",
    "LMTolerances": "_solve",
    "StereoResult": "_stereo",
    "calibrate_stereo": "_stereo",
    "Uncertainty": "_uncertainty",
}


__getattr__, __dir__ = _lazy_exports(__name__, _LAZY, globals())


if TYPE_CHECKING:  # the same names, for static readers (the API reference, type checkers)
    from ._bounds import cramer_rao_bound as cramer_rao_bound
    from ._bounds import rig_cramer_rao_bound as rig_cramer_rao_bound
    from ._bounds import stereo_cramer_rao_bound as stereo_cramer_rao_bound
    from ._detect import ViewDetection as ViewDetection
    from ._detect import detect_board as detect_board
    from ._detect import detect_views as detect_views
    from ._housing import calibrate_housing as calibrate_housing
    from ._inair import calibrate_in_air as calibrate_in_air
    from ._inair import detect_chessboard as detect_chessboard
    from ._lens import refine_distortion as refine_distortion
    from ._options import CalibOptions as CalibOptions
    from ._result import HousingResult as HousingResult
    from ._rig import Rig as Rig
    from ._rig import StereoRig as StereoRig
    from ._rig_fit import calibrate_rig as calibrate_rig
    from ._rig_result import RigResult as RigResult
    from ._scene import SceneOptions as SceneOptions
    from ._scene import SceneResult as SceneResult
    from ._scene import refine_from_scene as refine_from_scene
    from ._scene_obs import SceneObservations as SceneObservations
    from ._scene_tracks import scene_tracks as scene_tracks
    from ._serial import camera_from_dict as camera_from_dict
    from ._serial import camera_to_dict as camera_to_dict
    from ._serial import jsonable as jsonable
    from ._solve import LMTolerances as LMTolerances
    from ._stereo import StereoResult as StereoResult
    from ._stereo import calibrate_stereo as calibrate_stereo
    from ._uncertainty import Uncertainty as Uncertainty
