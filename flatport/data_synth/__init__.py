"""Synthetic ground truth: boards, views, stereo scenes, rendered images, and the refrax reference."""

from .boards import BoardSpec as BoardSpec
from .boards import CharucoBoard as CharucoBoard
from .boards import charuco_board as charuco_board
from .boards import checkerboard_points as checkerboard_points
from .capture import CaptureEffects as CaptureEffects
from .capture import Hand as Hand
from .capture import apply_capture_effects as apply_capture_effects
from .render import backproject_fast as backproject_fast
from .render import charuco_texture as charuco_texture
from .render import render_board_image as render_board_image
from .rig import Fish as Fish
from .rig import StereoPoints as StereoPoints
from .rig import StereoRig as StereoRig
from .rig import StereoViews as StereoViews
from .rig import stereo_rig as stereo_rig
from .rig import stereo_scene_points as stereo_scene_points
from .rig import stereo_views as stereo_views
from .rig import synthetic_fish as synthetic_fish
from .views import Observations as Observations
from .views import Scene as Scene
from .views import observe as observe
from .views import project_board as project_board
from .views import random_board_poses as random_board_poses
from .views import tilted_normal as tilted_normal
from .views import typical_camera as typical_camera
from .views import typical_scene as typical_scene
