// flatport's fused CPU kernels for numpy rows: the refrax, the projection and the back-projection of one
// flat port, each one loop over the points (XLA:CPU splits the same computations into a kernel per solver
// step, with a memory pass and a thread-pool round trip each). The JAX kernels in _refrax2d.py and
// _camera.py are the reference: these loops write the same IEEE operations in the same order (no fast-math,
// no FMA contraction), for the rows of the common case. Every row outside it (non-finite input, the
// degenerate and closed-form branches of the refrax, projections beyond the fast kernel's range, pixels whose
// undistortion has not converged) is flagged, and the Python side recomputes the flagged rows with the JAX
// kernels. The module releases the GIL: flatport/_native.py runs row ranges on several threads.
//
// Built by pip (setup.py, an optional extension): where it does not build, flatport runs the JAX path.
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#if defined(__GNUC__) && defined(__x86_64__) && defined(__linux__) && !defined(FLATPORT_NO_CLONES)
// One copy per instruction set, picked at load time (ifunc): AVX-512, AVX2 + FMA units, baseline SSE2.
#define FLATPORT_CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define FLATPORT_CLONES
#endif
#if defined(__GNUC__)
#define FLATPORT_INLINE inline __attribute__((always_inline))
#else
#define FLATPORT_INLINE inline
#endif

namespace {

FLATPORT_INLINE double max2(double a, double b) { return a > b ? a : b; }

// ok ? x : NaN, as bit operations (GCC turns the plain select before a strided store into masked stores,
// which it cannot vectorise).
// Lane masks as int64 (all ones or zero): GCC's vectoriser gives up on some mixes of bool selects.
FLATPORT_INLINE int64_t lane(bool b) { return -(int64_t)b; }
FLATPORT_INLINE double select_bits(int64_t keep, double a, double b) {
  int64_t abits, bbits;
  memcpy(&abits, &a, 8);
  memcpy(&bbits, &b, 8);
  int64_t out_bits = (abits & keep) | (bbits & ~keep);
  double out;
  memcpy(&out, &out_bits, 8);
  return out;
}
FLATPORT_INLINE double or_nan(int64_t keep, double x) { return select_bits(keep, x, NAN); }

// _raysolve.window_scale(m, -300, 300) (the default window of refrax_2d): an exact power of two.
FLATPORT_INLINE double window_scale_300(double m) {
  int64_t bits;
  memcpy(&bits, &m, 8);
  int64_t exponent = ((bits >> 52) & 0x7FF) - 1023;
  int64_t clipped = exponent < -300 ? -300 : (exponent > 300 ? 300 : exponent);
  int64_t shift = clipped - exponent;
  shift = shift < -1022 ? -1022 : (shift > 1023 ? 1023 : shift);
  int64_t out_bits = (shift + 1023) << 52;
  double out;
  memcpy(&out, &out_bits, 8);
  return out;
}

// The two-media ray-parameter solve of _raysolve._solve (n = 1): start and `iterations` Halley steps, as
// _lower_bound, _upper_bound_two_media and _halley_two_media write them. rsA = rsqrt(A), rsB = rsqrt(B),
// sA = sqrt(A), sB = sqrt(B), B > 0.
FLATPORT_INLINE double solve_two_media(double alpha, double beta, double A, double B, double rsA, double rsB,
                                       double sA, double sB, double s, int iterations) {
  double slope = alpha + beta * rsA;
  double z_a = s / slope;
  double z_b = alpha > 0 ? (s - beta * rsB) / (alpha > 0 ? alpha : 1.0) : 0.0;
  double z = z_a > z_b ? z_a : z_b;  // jnp.maximum: both finite here
  double a = alpha * sB;
  double b = alpha * sA + beta - s * sB;
  double c = s * sA;
  double disc = sqrt(b * b + 4.0 * a * c);
  double upper = b > 0 ? 2.0 * c / (b > 0 ? b + disc : 1.0) : (disc - b) / (a > 0 ? 2.0 * a : 1.0);
  z = sqrt(z * upper);
#pragma GCC unroll 8
  for (int k = 0; k < iterations; k++) {
    double w = sqrt(A + B * z * z);
    double az = alpha * z - s;
    double bz = B * z;
    double p = az * w + beta * z;
    double q = alpha * w * w + az * bz + beta * w;
    double rr = 2.0 * alpha * bz * w * w + az * B * A;
    double step = 2.0 * p * q * w * w / (2.0 * q * q * w - p * rr);
    z = z - step;
  }
  return z;
}

// ------------------------------------------------------------------------------------------------ refrax

struct RefraxParams {
  double e, r, A, B, rsA, rsB, sA, sB, sat_factor, saturated_limit, paraxial;
  int dense, iterations;
};

// _refrax2d._one_port_impl for scalar e > 0, r != 1: y (and u) of each row; flag 1 where the row needs the
// JAX kernel (non-finite, s_x = 0, s_y = 0 or paraxial, saturated).
template <int ITERATIONS, bool WITH_U, bool DENSE>
FLATPORT_INLINE void refrax_loop(const double* __restrict__ sx, const double* __restrict__ sy,
                                 double* __restrict__ y_out, double* __restrict__ u_out, uint8_t* __restrict__ flag, int64_t n, const RefraxParams& P, int iterations) {
  const int its = ITERATIONS > 0 ? ITERATIONS : iterations;
  const double e = P.e, A = P.A, B = P.B, rsA = P.rsA, rsB = P.rsB, sA = P.sA, sB = P.sB;
  const bool dense = DENSE;
  const double er = P.e * P.r, sat_factor = P.sat_factor, saturated_limit = P.saturated_limit;
  const double paraxial = P.paraxial;
#pragma omp simd
  for (int64_t i = 0; i < n; i++) {
    double x = sx[i], yv = sy[i];
    double ax = fabs(x), s = fabs(yv);
    double alpha = dense ? e : ax;
    double beta = dense ? ax : er;
    double sat = beta * rsB;
    bool saturated = (s - sat) * sat_factor > saturated_limit * alpha;
    double slope = alpha + beta * rsA;
    bool straight = s <= paraxial * slope;
    bool finite = (x - x == 0.0) & (yv - yv == 0.0);
    bool regular = finite & (alpha > 0) & (beta > 0) & !saturated & !straight;
    double c = window_scale_300(max2(max2(e, ax), s));
    double z = solve_two_media(alpha * c, beta * c, A, B, rsA, rsB, sA, sB, s * c, its);
    double lin = alpha * z;
    double sign = yv < 0 ? -1.0 : 1.0;
    if (WITH_U || !DENSE) {  // the other medium's share: one more sqrt and division
      double nonlin = beta * z * (1.0 / sqrt(A + B * z * z));
      double yy = dense ? lin : nonlin, uu = dense ? nonlin : lin;
      y_out[i] = sign * yy;
      if (WITH_U) u_out[i] = sign * uu;
    } else {
      y_out[i] = sign * lin;
    }
    flag[i] = regular ? 0 : 1;
  }
}

FLATPORT_CLONES void refrax_rows(const double* sx, const double* sy, double* y, double* u, uint8_t* flag,
                                 int64_t n, const RefraxParams& P) {
#define FLATPORT_REFRAX(w, d)                                              \
  if (P.iterations == 4)                                                   \
    refrax_loop<4, w, d>(sx, sy, y, u, flag, n, P, 4);                     \
  else                                                                     \
    refrax_loop<0, w, d>(sx, sy, y, u, flag, n, P, P.iterations)
  if (u) {
    if (P.dense) { FLATPORT_REFRAX(true, true); } else { FLATPORT_REFRAX(true, false); }
  } else {
    if (P.dense) { FLATPORT_REFRAX(false, true); } else { FLATPORT_REFRAX(false, false); }
  }
#undef FLATPORT_REFRAX
}

// ------------------------------------------------------------------------------------------------ project

// The lens of a camera: K's entries, the 8 distortion coefficients, the valid range, and which of k[8] and the
// skew are zero (their terms are left out, as in the JAX kernels).
struct Lens {
  double fx, fy, cx, cy, skew, k[8], valid_radius_sq;
  int zero[9];
};

struct ProjectParams : Lens {
  double n0, n1, n2, d, A, B, rsA, rsB, sA, sB, inv_r, paraxial_coef, paraxial_sq, large;
  double dn0, dn1, dn2;
  int iterations;
};

// RefractiveCamera._project_kernel (robust=False, one interface, r >= 1) and _pixels_from_homogeneous:
// pixels (interleaved u, v), the mask, and flag 1 for rows beyond the fast kernel's range (|coordinate| >
// 2^24 m, or not finite): the JAX path runs those (and its robust second pass).
FLATPORT_INLINE double cubic_in_S(double w, double S, double a, double b, double c, bool has_a, bool has_b,
                                  bool has_c) {
  double acc = has_a ? w + a * S : w;
  acc = has_b ? w * acc + b * S * S : w * acc;
  acc = has_c ? w * acc + c * S * S * S : w * acc;
  return acc;
}

template <bool TANGENTIAL, bool SKEW, int ITERATIONS, bool MASK>
FLATPORT_INLINE void project_loop(const double* __restrict__ pts, double* __restrict__ uv,
                                  uint8_t* __restrict__ mask, uint8_t* __restrict__ flag, int64_t n,
                                  const ProjectParams& P) {
  const double n0 = P.n0, n1 = P.n1, n2 = P.n2, d = P.d, A = P.A, B = P.B, rsA = P.rsA, rsB = P.rsB;
  const double sA = P.sA, sB = P.sB, inv_r = P.inv_r, coef = P.paraxial_coef;
  const double k1 = P.k[0], k2 = P.k[1], p1 = P.k[2], p2 = P.k[3], k3 = P.k[4], k4 = P.k[5], k5 = P.k[6],
               k6 = P.k[7];
  const bool h1 = !P.zero[0], h2 = !P.zero[1], h3 = !P.zero[4], h4 = !P.zero[5], h5 = !P.zero[6],
             h6 = !P.zero[7];
  const int its = ITERATIONS > 0 ? ITERATIONS : P.iterations;
  const double fx = P.fx, fy = P.fy, cx = P.cx, cy = P.cy, skew = P.skew, s_c = P.valid_radius_sq;
  const double large = P.large, paraxial_sq = P.paraxial_sq, dn0 = P.dn0, dn1 = P.dn1, dn2 = P.dn2;
#pragma omp simd
  for (int64_t i = 0; i < n; i++) {
    double px = pts[3 * i], py = pts[3 * i + 1], pz = pts[3 * i + 2];
    double along = px * n0 + py * n1 + pz * n2;
    double rx = px - along * n0, ry = py - along * n1, rz = pz - along * n2;
    double h = along - d;
    double m = max2(max2(fabs(px), fabs(py)), fabs(pz));
    double sq = rx * rx + ry * ry + rz * rz;
    double rho = sqrt(sq > 0 ? sq : 1.0);
    double h0 = h >= 0 ? h : 0.0;
    bool extreme = !(m <= large);  // also NaN rows: the JAX kernel decides them
    bool valid = h >= 0;
    // _halley_yu(d, r, h0, rho, dense=True): y = d z, or rho where h0 = 0 (the point on the port)
    double z = solve_two_media(d, h0, A, B, rsA, rsB, sA, sB, rho, its);
    double y = h0 <= 0.0 ? rho : d * z;
    double a1 = d + h0 * inv_r;
    double a1_cubed = a1 * a1 * a1;
    bool on_axis = sq * paraxial_sq < a1 * a1;
    double scale = on_axis ? a1_cubed * a1 : rho;
    double share = on_axis ? d * (a1_cubed + coef * h0 * sq) : y;
    double qx = scale * dn0 + share * rx;
    double qy = scale * dn1 + share * ry;
    double qz = scale * dn2 + share * rz;
    double w = qz * qz;
    double S = qx * qx + qy * qy;
    bool ok = valid & (qz > 0) & (S < s_c * w);
    double Pw = cubic_in_S(w, S, k1, k2, k3, h1, h2, h3);
    double Qw = cubic_in_S(w, S, k4, k5, k6, h4, h5, h6);
    double nx = qx * qz * Pw, ny = qy * qz * Pw;
    if (TANGENTIAL) {
      nx = nx + (2.0 * p1 * qx * qy + p2 * (S + 2.0 * qx * qx)) * Qw;
      ny = ny + (p1 * (S + 2.0 * qy * qy) + 2.0 * p2 * qx * qy) * Qw;
    }
    double den = ok ? w * Qw : 1.0;
    double u = (SKEW ? fx * nx + skew * ny : fx * nx) / den + cx;
    double v = fy * ny / den + cy;
    uv[2 * i] = ok ? u : NAN;
    uv[2 * i + 1] = ok ? v : NAN;
    if (MASK) mask[i] = ok ? 1 : 0;
    flag[i] = extreme ? 1 : 0;
  }
}

FLATPORT_CLONES void project_rows(const double* pts, double* uv, uint8_t* mask, uint8_t* flag, int64_t n,
                                  const ProjectParams& P) {
  bool tangential = !P.zero[2] || !P.zero[3], skew = !P.zero[8];
#define FLATPORT_PROJECT(t, s)                                              \
  if (P.iterations == 4) {                                                  \
    if (mask) project_loop<t, s, 4, true>(pts, uv, mask, flag, n, P);       \
    else project_loop<t, s, 4, false>(pts, uv, mask, flag, n, P);           \
  } else {                                                                  \
    if (mask) project_loop<t, s, 0, true>(pts, uv, mask, flag, n, P);       \
    else project_loop<t, s, 0, false>(pts, uv, mask, flag, n, P);           \
  }
  if (tangential) {
    if (skew) { FLATPORT_PROJECT(true, true); } else { FLATPORT_PROJECT(true, false); }
  } else {
    if (skew) { FLATPORT_PROJECT(false, true); } else { FLATPORT_PROJECT(false, false); }
  }
#undef FLATPORT_PROJECT
}

// ------------------------------------------------------------------------------------------------ backproject

struct BackParams : Lens {
  double step_tol;
  double n0, n1, n2, d, mu, grazing;
  int steps;
};

// _distortion._poly3 (value, slope), the absent coefficients' terms left out (the value of one absent is 0).
FLATPORT_INLINE void poly3(double s, double a, double b, double c, bool has_c, double* value, double* slope) {
  double inner = has_c ? b + s * c : b;
  *value = 1.0 + s * (a + s * inner);
  double sl = has_c ? 2.0 * b + s * 3.0 * c : 2.0 * b;
  *slope = a + s * sl;
}

// _distortion._newton_columns: one Newton step of the undistortion; returns det.
template <bool RADIAL_P, bool RADIAL_Q, bool TANGENTIAL>
FLATPORT_INLINE double newton_step(double* x, double* y, double xn, double yn, const double* k, bool h3,
                                   bool h6) {
  double X = *x, Y = *y;
  double s = X * X + Y * Y;
  double p = 1.0, dp = 0.0, q = 1.0, dq = 0.0;
  if (RADIAL_P) poly3(s, k[0], k[1], k[4], h3, &p, &dp);
  double radial = p, radial_s = dp;
  if (RADIAL_Q) {
    poly3(s, k[5], k[6], k[7], h6, &q, &dq);
    double inv_q = 1.0 / q;
    radial = p * inv_q;
    radial_s = (dp - radial * dq) * inv_q;
  }
  double xd = X * radial, yd = Y * radial;
  double j00 = radial + 2.0 * X * X * radial_s;
  double j01 = 2.0 * X * Y * radial_s;
  double j11 = radial + 2.0 * Y * Y * radial_s;
  if (TANGENTIAL) {
    double p1 = k[2], p2 = k[3];
    xd = xd + 2.0 * p1 * X * Y + p2 * (s + 2.0 * X * X);
    yd = yd + p1 * (s + 2.0 * Y * Y) + 2.0 * p2 * X * Y;
    j00 = j00 + 2.0 * p1 * Y + 6.0 * p2 * X;
    j01 = j01 + 2.0 * p1 * X + 2.0 * p2 * Y;
    j11 = j11 + 6.0 * p1 * Y + 2.0 * p2 * X;
  }
  double rx = xd - xn, ry = yd - yn;
  double det = j00 * j11 - j01 * j01;
  double inv = 1.0 / (det != 0 ? det : 1.0);
  *x = X - (j11 * rx - j01 * ry) * inv;
  *y = Y - (j00 * ry - j01 * rx) * inv;
  return det;
}

// RefractiveCamera.normalized_coordinates (its fast path: `steps` Newton steps, then the convergence test)
// and _backproject for one interface: origins on the port, directions in the water, the mask; flag 1 where
// the undistortion did not converge (the JAX path runs those rows: more steps, then the bracketed solver).
template <bool RADIAL_P, bool RADIAL_Q, bool TANGENTIAL, int STEPS, bool MASK>
FLATPORT_INLINE void backproject_loop(const double* __restrict__ uv, double* __restrict__ origin,
                                      double* __restrict__ direction, uint8_t* __restrict__ mask,
                                      uint8_t* __restrict__ flag, int64_t n, const BackParams& P) {
  const double n0 = P.n0, n1 = P.n1, n2 = P.n2, mu = P.mu;
  double kz[8];
  for (int j = 0; j < 8; j++) kz[j] = P.zero[j] ? 0.0 : P.k[j];
  const bool h3 = !P.zero[4], h6 = !P.zero[7];
  const int steps = STEPS > 0 ? STEPS : P.steps;
  const double fx = P.fx, fy = P.fy, cx = P.cx, cy = P.cy, skew = P.skew, s_c = P.valid_radius_sq;
  const double tol = P.step_tol, dist = P.d, grazing = P.grazing;
#pragma omp simd
  for (int64_t i = 0; i < n; i++) {
    double u = uv[2 * i], v = uv[2 * i + 1];
    double yn = (v - cy) / fy;
    double xn = (u - cx - skew * yn) / fx;
    bool finite = (xn - xn == 0.0) & (yn - yn == 0.0);
    xn = finite ? xn : 0.0;
    yn = finite ? yn : 0.0;
    double x = xn, y = yn;
#pragma GCC unroll 8
    for (int k = 0; k < steps; k++) newton_step<RADIAL_P, RADIAL_Q, TANGENTIAL>(&x, &y, xn, yn, kz, h3, h6);
    double x0 = x, y0 = y;
    double det = newton_step<RADIAL_P, RADIAL_Q, TANGENTIAL>(&x, &y, xn, yn, kz, h3, h6);
    double step = max2(fabs(x - x0), fabs(y - y0));
    double scale = max2(1.0, max2(fabs(x0), fabs(y0)));
    int64_t converged = lane(step <= tol * scale) & lane(det > 0);
    int64_t ok = converged & lane(x0 * x0 + y0 * y0 < s_c) & lane(finite);
    x = select_bits(ok, x, 0.0);
    y = select_bits(ok, y, 0.0);
    double inv = 1.0 / sqrt(x * x + y * y + 1.0);
    double vx = x * inv, vy = y * inv, vz = inv;
    double c = vx * n0 + vy * n1 + vz * n2;
    ok = ok & lane(c > 0);
    double sc = dist / select_bits(ok, c, 1.0);
    double ox = sc * vx, oy = sc * vy, oz = sc * vz;
    double sin2 = mu * mu * (1.0 - c * c);
    int64_t tir_free = lane(sin2 <= grazing);
    double rest = 1.0 - sin2;
    rest = rest > 0.0 ? rest : 0.0;
    double c2 = sqrt(select_bits(tir_free, rest, 1.0));
    double g = c2 - mu * c;
    double dx = mu * vx + g * n0, dy = mu * vy + g * n1, dz = mu * vz + g * n2;
    ok = ok & tir_free;
    origin[3 * i] = or_nan(ok, ox);
    origin[3 * i + 1] = or_nan(ok, oy);
    origin[3 * i + 2] = or_nan(ok, oz);
    direction[3 * i] = or_nan(ok, dx);
    direction[3 * i + 1] = or_nan(ok, dy);
    direction[3 * i + 2] = or_nan(ok, dz);
    if (MASK) mask[i] = (uint8_t)(ok & 1);
    flag[i] = (uint8_t)(~converged & 1);
  }
}

FLATPORT_CLONES void backproject_rows(const double* uv, double* origin, double* direction, uint8_t* mask,
                                      uint8_t* flag, int64_t n, const BackParams& P) {
  bool rp = !(P.zero[0] && P.zero[1] && P.zero[4]);
  bool rq = !(P.zero[5] && P.zero[6] && P.zero[7]);
  bool tg = !(P.zero[2] && P.zero[3]);
#define FLATPORT_BACK(a, b, c) backproject_loop<a, b, c, 3, true>(uv, origin, direction, mask, flag, n, P)
  if (rp) {
    if (rq) {
      if (tg) FLATPORT_BACK(true, true, true); else FLATPORT_BACK(true, true, false);
    } else {
      if (tg) FLATPORT_BACK(true, false, true); else FLATPORT_BACK(true, false, false);
    }
  } else {
    if (rq) {
      if (tg) FLATPORT_BACK(false, true, true); else FLATPORT_BACK(false, true, false);
    } else {
      if (tg) FLATPORT_BACK(false, false, true); else FLATPORT_BACK(false, false, false);
    }
  }
#undef FLATPORT_BACK
}

// ------------------------------------------------------------------------------------------------ Python glue

// A writable or read-only C-contiguous buffer of `count` items of `itemsize` bytes, or None (NULL).
struct Buffer {
  Py_buffer view;
  bool held = false;
  ~Buffer() {
    if (held) PyBuffer_Release(&view);
  }
  bool get(PyObject* obj, bool writable, Py_ssize_t count, Py_ssize_t itemsize, const char* name,
           bool allow_none = false) {
    if (allow_none && obj == Py_None) return true;
    int flags = PyBUF_C_CONTIGUOUS | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &view, flags) != 0) return false;
    held = true;
    if (view.len != count * itemsize) {
      PyErr_Format(PyExc_ValueError, "%s: expected %zd bytes, got %zd", name, count * itemsize, view.len);
      return false;
    }
    return true;
  }
  template <class T>
  T* ptr() {
    return held ? static_cast<T*>(view.buf) : nullptr;
  }
};

bool read_params(PyObject* obj, double* out, Py_ssize_t count) {
  Buffer b;
  if (!b.get(obj, false, count, sizeof(double), "params")) return false;
  memcpy(out, b.view.buf, count * sizeof(double));
  return true;
}

// A params vector's lens block (fx, fy, cx, cy, skew, k[8], valid_radius_sq) and, apart, its 9 zero flags;
// each returns the next entry.
const double* read_lens(const double* f, Lens& L) {
  L.fx = *f++; L.fy = *f++; L.cx = *f++; L.cy = *f++; L.skew = *f++;
  for (int j = 0; j < 8; j++) L.k[j] = *f++;
  L.valid_radius_sq = *f++;
  return f;
}

const double* read_zeros(const double* f, Lens& L) {
  for (int j = 0; j < 9; j++) L.zero[j] = (int)*f++;
  return f;
}

// The row count of a call: the length of obj's buffer in items of itemsize bytes; -1 with the Python error set.
Py_ssize_t row_count(PyObject* obj, Py_ssize_t itemsize) {
  Py_buffer probe;
  if (PyObject_GetBuffer(obj, &probe, PyBUF_SIMPLE) != 0) return -1;
  Py_ssize_t n = probe.len / itemsize;
  PyBuffer_Release(&probe);
  return n;
}

// A call's params vector (count float64, copied to p) and its row count (obj's buffer in items of itemsize
// bytes); -1 with the Python error set.
Py_ssize_t read_call(PyObject* o_params, double* p, Py_ssize_t count, PyObject* o_rows, Py_ssize_t itemsize) {
  if (!read_params(o_params, p, count)) return -1;
  return row_count(o_rows, itemsize);
}

// refrax(sx, sy, y, u or None, flag, params: float64[13]) with params
// (e, r, A, B, rsA, rsB, sA, sB, sat_factor, saturated_limit, paraxial, dense, iterations)
PyObject* py_refrax(PyObject*, PyObject* args) {
  PyObject *o_sx, *o_sy, *o_y, *o_u, *o_flag, *o_p;
  if (!PyArg_ParseTuple(args, "OOOOOO", &o_sx, &o_sy, &o_y, &o_u, &o_flag, &o_p)) return nullptr;
  double p[13];
  Py_ssize_t n = read_call(o_p, p, 13, o_sx, sizeof(double));
  if (n < 0) return nullptr;
  Buffer sx, sy, y, u, flag;
  if (!sx.get(o_sx, false, n, 8, "sx") || !sy.get(o_sy, false, n, 8, "sy") || !y.get(o_y, true, n, 8, "y") ||
      !u.get(o_u, true, n, 8, "u", true) || !flag.get(o_flag, true, n, 1, "flag"))
    return nullptr;
  RefraxParams P{p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], (int)p[11], (int)p[12]};
  Py_BEGIN_ALLOW_THREADS refrax_rows(sx.ptr<double>(), sy.ptr<double>(), y.ptr<double>(), u.ptr<double>(),
                                     flag.ptr<uint8_t>(), n, P);
  Py_END_ALLOW_THREADS Py_RETURN_NONE;
}

// project(points (n, 3), uv (n, 2), mask or None, flag, params: float64[40]) with params
// (n0, n1, n2, d, A, B, rsA, rsB, sA, sB, inv_r, paraxial_coef, paraxial_sq, large, dn0, dn1, dn2,
//  fx, fy, cx, cy, skew, k[8], valid_radius_sq, zero[9], iterations)
PyObject* py_project(PyObject*, PyObject* args) {
  PyObject *o_pts, *o_uv, *o_mask, *o_flag, *o_p;
  if (!PyArg_ParseTuple(args, "OOOOO", &o_pts, &o_uv, &o_mask, &o_flag, &o_p)) return nullptr;
  double p[41];
  Py_ssize_t n = read_call(o_p, p, 41, o_flag, 1);
  if (n < 0) return nullptr;
  Buffer pts, uv, mask, flag;
  if (!pts.get(o_pts, false, 3 * n, 8, "points") || !uv.get(o_uv, true, 2 * n, 8, "uv") ||
      !mask.get(o_mask, true, n, 1, "mask", true) || !flag.get(o_flag, true, n, 1, "flag"))
    return nullptr;
  ProjectParams P;
  const double* f = p;
  P.n0 = *f++; P.n1 = *f++; P.n2 = *f++; P.d = *f++; P.A = *f++; P.B = *f++; P.rsA = *f++; P.rsB = *f++;
  P.sA = *f++; P.sB = *f++; P.inv_r = *f++; P.paraxial_coef = *f++; P.paraxial_sq = *f++; P.large = *f++;
  P.dn0 = *f++; P.dn1 = *f++; P.dn2 = *f++;
  f = read_zeros(read_lens(f, P), P);
  P.iterations = (int)*f++;
  Py_BEGIN_ALLOW_THREADS project_rows(pts.ptr<double>(), uv.ptr<double>(), mask.ptr<uint8_t>(),
                                      flag.ptr<uint8_t>(), n, P);
  Py_END_ALLOW_THREADS Py_RETURN_NONE;
}

// backproject(uv (n, 2), origin (n, 3), direction (n, 3), mask or None, flag, params: float64[30]) with
// params (fx, fy, cx, cy, skew, k[8], valid_radius_sq, step_tol, n0, n1, n2, d, mu, grazing, zero[9], steps)
PyObject* py_backproject(PyObject*, PyObject* args) {
  PyObject *o_uv, *o_o, *o_d, *o_mask, *o_flag, *o_p;
  if (!PyArg_ParseTuple(args, "OOOOOO", &o_uv, &o_o, &o_d, &o_mask, &o_flag, &o_p)) return nullptr;
  double p[31];
  Py_ssize_t n = read_call(o_p, p, 31, o_flag, 1);
  if (n < 0) return nullptr;
  Buffer uv, origin, direction, mask, flag;
  if (!uv.get(o_uv, false, 2 * n, 8, "uv") || !origin.get(o_o, true, 3 * n, 8, "origin") ||
      !direction.get(o_d, true, 3 * n, 8, "direction") || !mask.get(o_mask, true, n, 1, "mask", true) ||
      !flag.get(o_flag, true, n, 1, "flag"))
    return nullptr;
  BackParams P;
  const double* f = read_lens(p, P);
  P.step_tol = *f++;
  P.n0 = *f++; P.n1 = *f++; P.n2 = *f++; P.d = *f++; P.mu = *f++; P.grazing = *f++;
  f = read_zeros(f, P);
  P.steps = (int)*f++;
  if (P.steps != 3 || !mask.held) {
    PyErr_SetString(PyExc_ValueError, "backproject: compiled for 3 undistortion steps and a mask only");
    return nullptr;
  }
  Py_BEGIN_ALLOW_THREADS backproject_rows(uv.ptr<double>(), origin.ptr<double>(), direction.ptr<double>(),
                                          mask.ptr<uint8_t>(), flag.ptr<uint8_t>(), n, P);
  Py_END_ALLOW_THREADS Py_RETURN_NONE;
}

PyMethodDef methods[] = {
    {"refrax", py_refrax, METH_VARARGS, "refrax(sx, sy, y, u, flag, params): see _native.cpp"},
    {"project", py_project, METH_VARARGS, "project(points, uv, mask, flag, params): see _native.cpp"},
    {"backproject", py_backproject, METH_VARARGS,
     "backproject(uv, origin, direction, mask, flag, params): see _native.cpp"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native_kernels", "flatport's fused CPU kernels (see _native.cpp)", -1,
                      methods};

}  // namespace

PyMODINIT_FUNC PyInit__native_kernels(void) { return PyModule_Create(&module); }
