"""flatport: exact flat-port refraction for underwater cameras.

Public API (everything else is private). Importing flatport enables float64 in JAX.
"""

from . import _atomic as atomic  # noqa: F401  (files written whole, with the umask's mode)
from . import _checks as checks  # noqa: F401  (the input contract of the entry points)
from . import _config  # noqa: F401
from ._advise import Advice as Advice
from ._advise import AdviceRow as AdviceRow
from ._advise import advise as advise
from ._advise import register_advise_stereo as register_advise_stereo
from ._blocks import BLOCK_ROWS as BLOCK_ROWS
from ._blocks import map_row_blocks as map_row_blocks
from ._camera import RefractiveCamera as RefractiveCamera
from ._camera import project_numpy as project_numpy
from ._camera import refract_direction as refract_direction
from ._camera import stereo_rig_parts as stereo_rig_parts
from ._config import COMPILER_OPTIONS as COMPILER_OPTIONS
from ._config import compilation_cache_dir as compilation_cache_dir
from ._config import enable_compilation_cache as enable_compilation_cache
from ._config import filter_jit as filter_jit
from ._config import jit as jit
from ._conics import Conic as Conic
from ._conics import DiacausticPoints as DiacausticPoints
from ._conics import characteristic_conic as characteristic_conic
from ._conics import characteristic_conic_eval as characteristic_conic_eval
from ._conics import diacaustic as diacaustic
from ._conics import diacaustic_cusps as diacaustic_cusps
from ._conics import diacaustic_from_refrax as diacaustic_from_refrax
from ._conics import diacaustic_implicit as diacaustic_implicit
from ._conics import inside_diacaustic as inside_diacaustic
from ._conics import involute_conic as involute_conic
from ._conics import involute_conic_eval as involute_conic_eval
from ._conics import quartic_real_root_count as quartic_real_root_count
from ._dask_rows import is_dask_collection as is_dask_collection
from ._dask_rows import map_dask_rows as map_dask_rows
from ._distortion import distort as distort
from ._distortion import distort_with_mask as distort_with_mask
from ._distortion import distortion_valid_radius as distortion_valid_radius
from ._distortion import undistort as undistort
from ._distortion import validate_dist as validate_dist
from ._intrinsics import apply_K as apply_K
from ._intrinsics import apply_K_inverse as apply_K_inverse
from ._intrinsics import validate_K as validate_K
from ._native import native_kernels_enabled as native_kernels_enabled
from ._port import FlatPort as FlatPort
from ._port import refrax as refrax
from ._port import refrax_path as refrax_path
from ._port import refrax_with_mask as refrax_with_mask
from ._quartic import refrax_quartic as refrax_quartic
from ._refrax2d import refrax_2d as refrax_2d
from ._refrax2d import refrax_2d_yu as refrax_2d_yu
from ._tolerance import FLOAT64_FLOOR as FLOAT64_FLOOR
from ._tolerance import choose_iterations as choose_iterations
from ._tolerance import iteration_error_bound as iteration_error_bound
from ._tolerance import iterations_for_camera as iterations_for_camera
from ._transforms import invert_transform as invert_transform
from ._transforms import rotation_from_rvec as rotation_from_rvec
from ._transforms import rotations_from_rvecs as rotations_from_rvecs
from ._transforms import rvec_from_rotation as rvec_from_rotation
from ._transforms import rvecs_from_rotations as rvecs_from_rotations
from ._transforms import transform_points as transform_points
