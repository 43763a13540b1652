"""The one table of test tolerances. Each entry says what it bounds and why that value.

Prefer fixing test data over relaxing an entry.
"""

EPS = 2.0**-52

# Refrax accuracy: relative error in units of kappa * eps (kappa: the root's relative condition number).
REFRAX_KAPPA_EPS = 4.0
# Projection with ratio 1 vs cv2.projectPoints [px]: both evaluate the same formula in float64.
CV2_PROJECT_PX = 1e-9
# Back-projection round trip: distance from the ray to the point, relative to the point's depth.
ROUND_TRIP_REL = 1e-9
# Pixel round trip project(backproject(uv)) [px].
ROUND_TRIP_PX = 1e-8
# Derivatives vs central finite differences (step h ~ 1e-6 relative): truncation ~h^2, rounding ~eps/h.
FD_RTOL = 1e-6
FD_ATOL = 1e-8
