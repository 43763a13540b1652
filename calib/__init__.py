"""calib: calibration of flat-port housings (mono and stereo) from views of a known target.

Public API (everything else is private).
"""

from ._housing import calibrate_housing as calibrate_housing
from ._result import HousingResult as HousingResult
from ._uncertainty import Uncertainty as Uncertainty
from ._uncertainty import cramer_rao_bound as cramer_rao_bound
