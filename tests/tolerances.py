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

# --- test_refrax_accuracy.py (see that file's header for what each bounds)
KAPPA_EPS_MAX = 4.0
SPECIAL_ULP = 2.0
RESIDUAL_REL = 1e-45
BRENTQ_REL = 1e-13
BENIGN_KAPPA = 100.0
LIMIT_REL = 1e-12
FD_REL = 1e-12

# --- test_conics.py (see that file's header for what each bounds)
TOL_EXACT = 1e-13
TOL_ENVELOPE = 1e-12
MARGIN_GRID = 1e-2
DELTA_NEAR = 1e-8

# --- test_distortion.py (see that file's header for what each bounds)
OPENCV_PX = 1e-9
ROUND_TRIP_NORM = 1e-12
K_ROUND_TRIP = 1e-12
RADIUS_RTOL = 1e-14

# --- test_opencv_adapter.py (see that file's header for what each bounds)
RODRIGUES = 1e-13
PNP_POSE = 1e-8
TRIANGULATE = 1e-9
UNDISTORT_CV = 1e-10
CHARUCO_PX = 0.05
CALIB_REL = 1e-4

# --- test_data_synth.py (see that file's header for what each bounds)
DETECT_RMS_PX = 0.1
ORDER_MAX_PX = 0.5
TRACE_ABS = 1e-12
NOISE_STD_REL = 0.10

# --- test_refractor.py (see that file's header for what each bounds)
REFRACTOR_REL = 1e-12
JACFWD_REL = 1e-9
ORDER_WINDOW = 0.05

# --- test_compile_options.py: flatport.COMPILER_OPTIONS only change the vector width, not the operations or
# their order per element, so results agree to rounding of reassociated reductions at most.
COMPILE_OPTIONS_PX = 1e-9
COMPILE_OPTIONS_M = 1e-12

# --- test_capture.py / test_cli_capture.py (see those files' headers)
CIRCLES_PX = 0.1
CAPTURE_GRAIN = 0.15
CHARUCO_CAPTURE_PX = 0.2
CRB_SIGMAS = 4.0
CAPTURE_RMS_PX = 0.2
INAIR_F_REL = 5e-3

# --- test_epipolar.py / test_dense.py / test_scenes.py (issue 14)
# The curve at a point's true depth against the point's projection [px]: the same float64 projection of a
# point rebuilt from its ray (rounding of ~1e-16 relative on metres, times ~1e3 px/m).
EPIPOLAR_PX = 1e-9
# Depth of the residual's closest point against the truth (relative): Gauss-Newton on 1/z converges
# quadratically from the polyline foot; 3 steps leave rounding.
EPIPOLAR_DEPTH_REL = 1e-9
# Scene intersections: a traced point satisfies its surface's equation to rounding [m].
SCENE_SURFACE_M = 1e-9
# Dense stereo at 160 x 120 (f = 125 px, 0.2 m baseline): one pixel of disparity is ~1.5 % of depth at 2 m.
# The median error measured 0.34 % (textured plane); the bound leaves 1.5x for other seeds.
DENSE_MEDIAN_REL_160 = 0.005
DENSE_VALID_SHARE_160 = 0.85

# --- test_extremes.py: projection at 1e-300..1e300 m against 50-digit mpmath, relative to |pixel - c| + fx
# (a few eps of the ray direction times the magnification, the refrax's kappa included); derivatives
# against the mpmath derivative, relative to the largest entry.
EXTREME_PX_REL = 1e-13
EXTREME_JAC_REL = 1e-9
# --- test_rig.py: a rig calibration's estimate against the Cramér–Rao bound at the truth
RIG_CRB_SIGMAS = 4.0  # per-scene |error| < 4 sigma_CRB (p ~ 6e-5 per Gaussian component)
RIG_STD_VS_CRB = 1.5  # reported std within a factor 1.5 of the bound at the truth

# --- test_native.py: the native kernels (flatport/_native.cpp) against the JAX kernels they mirror. Same
# formulas and operation order; XLA:CPU contracts multiply-adds into FMAs and has its own rsqrt, so single
# operations differ by an ulp and the results by a few ulps of each row's largest value.
NATIVE_REL = 64 * EPS
