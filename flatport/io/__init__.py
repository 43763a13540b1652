"""flatport.io: readers and writers of the files other tools keep a calibration in, to and from a flatport `Rig`.

Layering: a layer above `flatport.calib`. It imports the core (`flatport`) and `flatport.calib` (for `Rig`),
and nothing in the core or in calib imports it (`import flatport` does not load it: `from flatport import io`
or `import flatport.io`).

Formats (each module's docstring says which peer file or document each fact comes from):
  * "flatport": flatport's own rig JSON (`Rig.save` / `Rig.load`).
  * "openptv": an OpenPTV folder: `parameters/ptv.par` (image size, pixel size, the indices n1/n2/n3 and the
    glass thickness) and per camera `cal/camN.tif.ori` (+ `.addpar`), lengths in mm (`openptv`).
  * "colmap": a refractive COLMAP (colmap_underwater) text model folder: cameras.txt with its FLATPORT
    parameters, images.txt with one image per rig camera (`colmap`).
  * "calibmar": calibmar's housing calibration YAML, one camera (`calibmar`).
  * "aquacal": AquaCal's calibration.json; its water surface becomes one plane shared by every camera
    (`aquacal`).
  * "opencv": a cv2.stereoCalibrate-style FileStorage YAML (K1, D1, K2, D2, R, T) with the two ports beside
    it (`opencv_yaml`).
  * OpenPTV calibration-target files (`id X Y Z` [mm]) as a 3D target (`read_openptv_target`).

Every reader raises ValueError naming the file, the line or key, and what was expected. A writer whose format
cannot hold the rig exactly either refuses (ValueError naming what would be lost) or converts with the error it
makes stated in pixels over the image (the lens conversions of OpenPTV, `max_error_px`); such statements are
appended to `notes` (a list) where the caller passes one.
"""

from ._formats import FORMATS as FORMATS
from ._formats import read_rig as read_rig
from ._formats import rig_files as rig_files
from ._formats import write_rig as write_rig
from .aquacal import read_aquacal as read_aquacal
from .aquacal import write_aquacal as write_aquacal
from .calibmar import read_calibmar as read_calibmar
from .calibmar import write_calibmar as write_calibmar
from .colmap import read_colmap as read_colmap
from .colmap import write_colmap as write_colmap
from .opencv_yaml import read_opencv_stereo as read_opencv_stereo
from .opencv_yaml import write_opencv_stereo as write_opencv_stereo
from .openptv import read_openptv as read_openptv
from .openptv import read_openptv_target as read_openptv_target
from .openptv import write_openptv as write_openptv
from .openptv import write_openptv_target as write_openptv_target
