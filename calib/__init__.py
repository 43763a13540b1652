"""calib: calibration of flat-port housings (mono, stereo and rigs of N cameras) from views of a known target.

Public API (everything else is private).
"""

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
