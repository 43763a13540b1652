"""flatport: exact flat-port refraction for underwater cameras.

Public API (everything else is private). Importing flatport enables float64 in JAX.
"""

from . import _config  # noqa: F401
from ._camera import RefractiveCamera as RefractiveCamera
from ._camera import refract_direction as refract_direction
from ._port import FlatPort as FlatPort
from ._port import refrax as refrax
from ._port import refrax_path as refrax_path
from ._port import refrax_with_mask as refrax_with_mask
from ._quartic import refrax_quartic as refrax_quartic
from ._refrax2d import refrax_2d as refrax_2d
from ._refrax2d import refrax_2d_yu as refrax_2d_yu
from ._transforms import invert_transform as invert_transform
from ._transforms import rotation_from_rvec as rotation_from_rvec
from ._transforms import rvec_from_rotation as rvec_from_rotation
from ._transforms import transform_points as transform_points
