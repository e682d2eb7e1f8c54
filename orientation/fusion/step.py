"""One step of the fusion filter, written once for both execution paths.

The functions here use only scalar float arithmetic and ``math`` and index two flat
sequences: ``s`` (the resumable state, layout ``STATE_FIELDS``) and ``c`` (tuning
parameters in internal units followed by coefficients derived from them and the
sample interval, layout ``COEF_FIELDS``). The streaming filter calls them on Python
lists; ``kernel.py`` compiles the same functions with numba and calls them on numpy
arrays, so both paths execute the same operations in the same order. The batch
loop (``run``) lives here too, beside the step it repeats.

The estimate is the product of three rotations (all sensor/earth maps, Hamilton,
scalar first)

    q = z(delta) * q_a * q_g

* q_g: strapdown integration of the bias-corrected gyro into an almost-inertial frame
  I:  q_g <- q_g * exp((w - b) dt / 2).
* q_a: inclination correction I -> E6 (an earth frame whose z axis is up, heading
  arbitrary). The accelerometer is rotated into I, a_I = q_g a q_g*, where gravity
  is constant and linear accelerations average out, and low-passed there with a
  2nd-order Butterworth filter (time constant tau_acc). Each step the rotation that
  takes the filtered direction n = q_a a_lp q_a* / |.| onto e_z is applied through the
  exponential map:
      r = atan2(|n_xy|, n_z) (n_y, -n_x, 0) / |n_xy|,    q_a <- exp(r / 2) * q_a.
  Start-up: for the first tau_acc seconds a_lp is the time-weighted mean of a_I so far
  (its error shrinks with the window instead of decaying from one possibly accelerated
  first reading); then the low-passes are settled on it and bias estimation in motion starts.
* z(delta) = exp(delta e_z / 2): heading correction E6 -> ENU, a rotation about the
  vertical. With the field in E6, m6 = q_a q_g m (q_a q_g)*, the heading that turns its
  horizontal part to north (+y) is delta_m = pi/2 - atan2(m6_y, m6_x). delta has a scalar
  Kalman filter with relative variance p (1/s): p <- p + dt / tau_mag^2 per step, and a
  reading standing for w seconds (the time since the previous one) updates
      k = p w / (1 + p w),  e = wrap(delta_m - delta),  delta <- delta + k e,  p <- (1 - k) p,
  i.e. z(delta) <- exp(k e e_z / 2) * z(delta). In steady state k = w / tau_mag, a
  first-order filter of time constant tau_mag; from an unknown heading the gains run
  1, 1/2, 1/3, ... (the mean), and after rejected readings p has grown, so it recovers faster.
* Magnetic disturbances: the field norm |m| and dip atan2(-m6_z, |m6_xy|), low-passed
  (mag_current_tau), are compared with a reference (adapting with mag_ref_tau while
  undisturbed). Outside mag_norm_th / mag_dip_th the reading is disturbed: for at most
  mag_max_rejection_time (paid back mag_rejection_factor times faster while undisturbed)
  its weight w is multiplied by Tukey's biweight (1 - (eps / mag_soft_max)^2)^2 of the
  disturbance size eps^2 = (dnorm / norm_ref)^2 + ddip^2 (0 beyond mag_soft_max). A new
  field whose norm and dip stay constant while the sensor turns becomes the reference
  after mag_new_time (mag_new_first_time while the first reference is provisional).

Gyro bias b (sensor frame, rad/s) has a Kalman filter with covariance P (3x3):
  predict    P <- P + (sigma_drift^2 / T_forget) dt I   (variances capped at sigma_init^2)
  at rest    y = LP(w), C = I, R = sigma_rest^2 T_rest / dt
  in motion  a bias error db = b_true - b makes the estimate rotate by R6 db in E6
             (R6 = matrix of q_a q_g), which the inclination correction undoes at the
             rate w_c = r / dt (horizontal part). Passing R6 and R6 b through the same
             low-pass as the accelerometer (so that their lag matches w_c's),
                 y = -w_c + LP(R6 b)_xy,   C = LP(R6)_xy,   R = sigma_motion^2 tau_acc / dt
  heading    likewise the vertical part, undone by the heading correction at the rate
             k e / dt_mag, with row z of R6 and (R6 b)_z through the heading filter's
             first-order low-pass (gain k):
                 y = -k e / dt_mag + LP1(R6 b)_z,  C = LP1(R6)_z,  R = sigma_mag^2 tau_mag / dt_mag
  update     S = C P C' + R,  K = P C' S^-1,  b <- b + K (y - C b),  P <- P - K C P,
  then b is clipped to +-bias_clip. Measurement noises are noise levels over a
  correlation time, so the information gained per second does not depend on the rate.
Rest: for rest_min_time, |w|, |w - LP(w)| < rest_th_gyr and |a - LP(a)| < rest_th_acc
(2nd-order Butterworth low-passes, rest_tau).

Bad input never enters the state: a non-finite gyro skips the integration, a missing (NaN)
accelerometer or magnetometer reading skips its correction (the last accepted
accelerometer, held in I, keeps feeding the low-pass for acc_hold_time), zero, infinite or
gravity-free readings and intervals outside [0, max_dt] are skipped; each is counted.
"""

from __future__ import annotations

import math

from .._jit import jitable as _jitable
from ..integrate import exp_step

__all__ = ["STATE_FIELDS", "COEF_FIELDS", "COUNTER_FIELDS", "step", "output", "refresh",
           "init_state", "set_reference_field", "counts", "run"]


def _lowpass(prefix, channels):
    """State names of 2nd-order low-passes in direct form I: per channel the last two
    inputs and outputs."""
    return tuple(f"{prefix}_{ch}_{tap}" for ch in channels for tap in ("x1", "x2", "y1", "y2"))


STATE_FIELDS = (
    "qg_w", "qg_x", "qg_y", "qg_z",          # q_g, sensor -> almost-inertial frame I
    "qa_w", "qa_x", "qa_y", "qa_z",          # q_a, I -> E6 (inclination correction)
    "delta",                                 # heading correction E6 -> ENU, rad
    "b_x", "b_y", "b_z",                     # gyro bias, rad/s, sensor frame
    "p_xx", "p_xy", "p_xz", "p_yy", "p_yz", "p_zz",  # bias covariance, (rad/s)^2
    "acc_i_x", "acc_i_y", "acc_i_z",         # last accepted accelerometer in I, m/s^2
    "acc_age",                               # s since that reading
    "acc_raw_x", "acc_raw_y", "acc_raw_z",   # last accepted accelerometer, sensor frame
    "acc_mean_x", "acc_mean_y", "acc_mean_z",  # start-up: time-weighted mean of acc_i
    "acc_time",                              # s since the first accepted reading
    "rest_time", "rest",
    "mag_age", "mag_n", "heading_var", "heading_age",
    "hlp_20", "hlp_21", "hlp_22", "hlp_b",   # first-order low-pass (gain of the heading
                                             # filter) of row z of R6 and of (R6 b)_z
    "norm_lp", "dip_lp", "ref_norm", "ref_dip", "ref_state",
    "undisturbed_time", "reject_time", "cand_norm", "cand_dip", "cand_time", "mag_disturbed",
    "seen_gyr", "seen_acc", "seen_mag", "acc_rejected", "coef_dt",
    "n_samples", "n_dt_bad", "n_gyr_bad",
    "n_acc_missing", "n_acc_invalid", "n_acc_rejected",
    "n_mag_missing", "n_mag_invalid", "n_mag_rejected",
    *_lowpass("alp", "xyz"),                                  # of acc_i
    *_lowpass("rlp", ("00", "01", "02", "10", "11", "12")),   # of rows x, y of R6
    *_lowpass("rblp", "xy"),                                  # of (R6 b)_xy
    *_lowpass("rg", "xyz"),                                   # rest detector: gyro
    *_lowpass("ra", "xyz"),                                   # rest detector: acc_raw
)

COEF_FIELDS = (
    # tuning parameters in internal units (rad, rad/s, s, m/s^2, uT)
    "use_acc", "use_mag",
    "tau_acc", "acc_min_norm", "acc_max_dev", "gravity", "acc_hold_time",
    "tau_mag", "mag_soft_max", "mag_min_norm", "mag_current_tau", "mag_ref_tau",
    "mag_norm_th", "mag_dip_th",
    "mag_min_undisturbed_time", "mag_max_rejection_time", "mag_rejection_factor",
    "mag_new_time", "mag_new_first_time", "mag_new_min_gyr",
    "bias_sigma_init", "bias_forgetting_time", "bias_sigma_drift", "bias_sigma_motion",
    "bias_sigma_rest", "bias_sigma_mag", "bias_clip", "bias_motion", "bias_external",
    "rest_tau", "rest_min_time", "rest_th_gyr", "rest_th_acc", "max_dt",
    # derived from the above and the interval dt (see ``refresh``)
    "dt",
    "acc_b0", "acc_b1", "acc_b2", "acc_a1", "acc_a2",
    "rest_b0", "rest_b1", "rest_b2", "rest_a1", "rest_a2",
    "bias_q", "bias_r_motion", "bias_r_rest", "bias_r_mag",
)

_S = {name: k for k, name in enumerate(STATE_FIELDS)}
COUNTER_FIELDS = tuple(name for name in STATE_FIELDS if name.startswith("n_"))
_C = {name: k for k, name in enumerate(COEF_FIELDS)}
N_STATE = len(STATE_FIELDS)
N_COEF = len(COEF_FIELDS)

# Integer constants (numba freezes module globals at compile time).
QG = _S["qg_w"]
QA = _S["qa_w"]
DELTA = _S["delta"]
B = _S["b_x"]
P = _S["p_xx"]
ACC_MEAN = _S["acc_mean_x"]
ACC_TIME = _S["acc_time"]
ACC_I = _S["acc_i_x"]
ACC_AGE = _S["acc_age"]
ALP = _S["alp_x_x1"]
RLP = _S["rlp_00_x1"]
RBLP = _S["rblp_x_x1"]
ACC_RAW = _S["acc_raw_x"]
RG = _S["rg_x_x1"]
RA = _S["ra_x_x1"]
REST_TIME = _S["rest_time"]
REST = _S["rest"]
MAG_AGE = _S["mag_age"]
MAG_N = _S["mag_n"]
HEADING_VAR = _S["heading_var"]
HEADING_AGE = _S["heading_age"]
HLP = _S["hlp_20"]
NORM_LP = _S["norm_lp"]
DIP_LP = _S["dip_lp"]
REF_NORM = _S["ref_norm"]
REF_DIP = _S["ref_dip"]
REF_STATE = _S["ref_state"]
UNDIST_T = _S["undisturbed_time"]
REJECT_T = _S["reject_time"]
CAND_NORM = _S["cand_norm"]
CAND_DIP = _S["cand_dip"]
CAND_T = _S["cand_time"]
MAG_DIST = _S["mag_disturbed"]
SEEN_GYR = _S["seen_gyr"]
SEEN_ACC = _S["seen_acc"]
SEEN_MAG = _S["seen_mag"]
ACC_REJ = _S["acc_rejected"]
COEF_DT = _S["coef_dt"]
N_SAMPLES = _S["n_samples"]
N_DT_BAD = _S["n_dt_bad"]
N_GYR_BAD = _S["n_gyr_bad"]
N_ACC_MISSING = _S["n_acc_missing"]
N_ACC_INVALID = _S["n_acc_invalid"]
N_ACC_REJECTED = _S["n_acc_rejected"]
N_MAG_MISSING = _S["n_mag_missing"]
N_MAG_INVALID = _S["n_mag_invalid"]
N_MAG_REJECTED = _S["n_mag_rejected"]

C_USE_ACC = _C["use_acc"]
C_USE_MAG = _C["use_mag"]
C_TAU_ACC = _C["tau_acc"]
C_ACC_MIN = _C["acc_min_norm"]
C_ACC_DEV = _C["acc_max_dev"]
C_GRAVITY = _C["gravity"]
C_ACC_HOLD = _C["acc_hold_time"]
C_TAU_MAG = _C["tau_mag"]
C_MAG_MIN = _C["mag_min_norm"]
C_MAG_SOFT = _C["mag_soft_max"]
C_MAG_CUR_TAU = _C["mag_current_tau"]
C_MAG_REF_TAU = _C["mag_ref_tau"]
C_MAG_NORM_TH = _C["mag_norm_th"]
C_MAG_DIP_TH = _C["mag_dip_th"]
C_MAG_MIN_UNDIST = _C["mag_min_undisturbed_time"]
C_MAG_MAX_REJ = _C["mag_max_rejection_time"]
C_MAG_REJ_FACTOR = _C["mag_rejection_factor"]
C_MAG_NEW_T = _C["mag_new_time"]
C_MAG_NEW_FIRST_T = _C["mag_new_first_time"]
C_MAG_NEW_GYR = _C["mag_new_min_gyr"]
C_BIAS_SIGMA_INIT = _C["bias_sigma_init"]
C_BIAS_FORGET = _C["bias_forgetting_time"]
C_BIAS_DRIFT = _C["bias_sigma_drift"]
C_BIAS_MOTION_SIGMA = _C["bias_sigma_motion"]
C_BIAS_REST_SIGMA = _C["bias_sigma_rest"]
C_BIAS_CLIP = _C["bias_clip"]
C_BIAS_MAG_SIGMA = _C["bias_sigma_mag"]
C_BIAS_EXTERNAL = _C["bias_external"]
C_BIAS_MOTION = _C["bias_motion"]
C_REST_TAU = _C["rest_tau"]
C_REST_MIN_T = _C["rest_min_time"]
C_REST_TH_GYR = _C["rest_th_gyr"]
C_REST_TH_ACC = _C["rest_th_acc"]
C_MAX_DT = _C["max_dt"]
C_DT = _C["dt"]
C_ACC_BW = _C["acc_b0"]
C_REST_BW = _C["rest_b0"]
C_BIAS_Q = _C["bias_q"]
C_BIAS_R_MOTION = _C["bias_r_motion"]
C_BIAS_R_REST = _C["bias_r_rest"]
C_BIAS_R_MAG = _C["bias_r_mag"]

# Relative heading variance (1/s) standing for "unknown": the next reading sets the heading.
HEADING_VAR_UNKNOWN = 1.0e12
# Relative change of the sample interval after which the coefficients are recomputed.
DT_TOLERANCE = 0.01
TWO_PI = 2.0 * math.pi


def counts(s) -> dict:
    """The counters of state s: {"samples": n, "acc_missing": n, ...} (ints)."""
    return {name[2:]: int(s[_S[name]]) for name in COUNTER_FIELDS}


# --- scalar helpers -----------------------------------------------------------------

@_jitable
def qmul(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a b of two quaternions given by components."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@_jitable
def qexp(vx, vy, vz):
    """exp of the pure quaternion (0, v): (cos|v|, v sin|v| / |v|)."""
    theta = math.sqrt(vx * vx + vy * vy + vz * vz)
    k = math.sin(theta) / theta if theta > 0.0 else 1.0
    return math.cos(theta), vx * k, vy * k, vz * k


@_jitable
def qrot(w, x, y, z, vx, vy, vz):
    """The sandwich q v q* = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty,
            vy + w * ty + z * tx - x * tz,
            vz + w * tz + x * ty - y * tx)


@_jitable
def load_q(s, i):
    return s[i], s[i + 1], s[i + 2], s[i + 3]


@_jitable
def store_unit_q(s, i, w, x, y, z):
    n = math.sqrt(w * w + x * x + y * y + z * z)
    s[i] = w / n
    s[i + 1] = x / n
    s[i + 2] = y / n
    s[i + 3] = z / n


@_jitable
def wrap(angle):
    """angle wrapped into [-pi, pi)."""
    return angle - TWO_PI * math.floor((angle + math.pi) / TWO_PI)


@_jitable
def butterworth(s, i, c, j, x):
    """One step of a 2nd-order IIR in direct form I, state s[i..i+3] = x1, x2, y1, y2
    (last inputs, outputs), coefficients c[j..j+4] = b0, b1, b2, a1, a2:
        y = b0 x + b1 x1 + b2 x2 - a1 y1 - a2 y2.
    (Direct form I keeps its state meaningful when the coefficients change with dt.)"""
    y = c[j] * x + c[j + 1] * s[i] + c[j + 2] * s[i + 1] - c[j + 3] * s[i + 2] - c[j + 4] * s[i + 3]
    s[i + 1] = s[i]
    s[i] = x
    s[i + 3] = s[i + 2]
    s[i + 2] = y
    return y


@_jitable
def butterworth_settle(s, i, x):
    """Set the filter state to the steady state for a constant input x (output = x)."""
    s[i] = x
    s[i + 1] = x
    s[i + 2] = x
    s[i + 3] = x


@_jitable
def butterworth_design(c, j, tau, dt):
    """2nd-order Butterworth low-pass, cut-off fc = sqrt(2) / (2 pi tau), by the bilinear
    transform with pre-warping: K = tan(pi fc dt),
        b0 = K^2 / D, b1 = 2 b0, b2 = b0, a1 = 2 (K^2 - 1) / D, a2 = (1 - sqrt2 K + K^2) / D,
    D = 1 + sqrt2 K + K^2. The cut-off is capped below Nyquist."""
    fc = math.sqrt(2.0) / (TWO_PI * tau)
    k = math.tan(math.pi * min(fc * dt, 0.45))
    d = 1.0 + math.sqrt(2.0) * k + k * k
    c[j] = k * k / d
    c[j + 1] = 2.0 * c[j]
    c[j + 2] = c[j]
    c[j + 3] = 2.0 * (k * k - 1.0) / d
    c[j + 4] = (1.0 - math.sqrt(2.0) * k + k * k) / d


@_jitable
def refresh(c, dt):
    """Recompute the derived coefficients of c for the sample interval dt (s)."""
    c[C_DT] = dt
    butterworth_design(c, C_ACC_BW, c[C_TAU_ACC], dt)
    butterworth_design(c, C_REST_BW, c[C_REST_TAU], dt)
    c[C_BIAS_Q] = c[C_BIAS_DRIFT] * c[C_BIAS_DRIFT] / c[C_BIAS_FORGET]
    c[C_BIAS_R_MOTION] = c[C_BIAS_MOTION_SIGMA] * c[C_BIAS_MOTION_SIGMA] * c[C_TAU_ACC]
    c[C_BIAS_R_REST] = c[C_BIAS_REST_SIGMA] * c[C_BIAS_REST_SIGMA] * c[C_REST_TAU]
    c[C_BIAS_R_MAG] = c[C_BIAS_MAG_SIGMA] * c[C_BIAS_MAG_SIGMA] * c[C_TAU_MAG]


@_jitable
def init_state(s, c, w, x, y, z):
    """Fresh state with initial orientation q_g = (w, x, y, z) (unit), q_a = 1, delta = 0."""
    for k in range(N_STATE):
        s[k] = 0.0
    store_unit_q(s, QG, w, x, y, z)
    s[QA] = 1.0
    s[HEADING_VAR] = HEADING_VAR_UNKNOWN
    v = c[C_BIAS_SIGMA_INIT] * c[C_BIAS_SIGMA_INIT]
    s[P] = v
    s[P + 3] = v
    s[P + 5] = v


def set_reference_field(s, norm, dip):
    """Start with a confirmed reference field (uT, rad), e.g. one known from the whole log."""
    s[REF_NORM] = norm
    s[REF_DIP] = dip
    s[CAND_NORM] = norm
    s[CAND_DIP] = dip
    s[REF_STATE] = 2.0


@_jitable
def output(s):
    """The estimate q = z(delta) q_a q_g (sensor -> ENU, or the mode's frame)."""
    w, x, y, z = qmul(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[QG], s[QG + 1], s[QG + 2], s[QG + 3])
    half = 0.5 * s[DELTA]
    cz = math.cos(half)
    sz = math.sin(half)
    return cz * w - sz * z, cz * x - sz * y, cz * y + sz * x, cz * z + sz * w


#: Largest plausible reading of each sensor, per axis: gyro rad/s (MEMS ranges end near
#: 70 rad/s), accelerometer m/s^2 (1000 g), magnetometer uT (0.1 T). A reading beyond is
#: invalid (wrong units, corrupted bytes): skipped and counted like NaN, which also keeps
#: every square and product in the filter far from overflow.
GYR_LIMIT = 1.0e3
ACC_LIMIT = 1.0e4
MAG_LIMIT = 1.0e5


@_jitable
def plausible3(x, y, z, limit):
    """All three finite and below ``limit`` in magnitude (NaN compares False)."""
    return abs(x) < limit and abs(y) < limit and abs(z) < limit


# --- the parts of one step ----------------------------------------------------------

@_jitable
def integrate_gyro(s, gx, gy, gz, dt):
    """q_g <- q_g exp((w - b) dt / 2): the integrator's own step (orientation.integrate.exp_step)."""
    w, x, y, z = exp_step(s[QG], s[QG + 1], s[QG + 2], s[QG + 3], gx - s[B], gy - s[B + 1], gz - s[B + 2], dt)
    s[QG] = w
    s[QG + 1] = x
    s[QG + 2] = y
    s[QG + 3] = z


@_jitable
def align_inclination(s, nx, ny, nz):
    """q_a <- exp(r / 2) q_a with r the rotation taking direction (nx, ny, nz) (E6) onto e_z.

    Returns the rotation vector r (rad, E6; r_z = 0)."""
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    nx /= norm
    ny /= norm
    nz /= norm
    h = math.sqrt(nx * nx + ny * ny)
    angle = math.atan2(h, nz)
    if h > 1e-300:
        rx = angle * ny / h
        ry = -angle * nx / h
    else:  # n = +-e_z: no rotation, or a half turn about any horizontal axis (x)
        rx = angle
        ry = 0.0
    ew, ex, ey, ez = qexp(0.5 * rx, 0.5 * ry, 0.0)
    w, x, y, z = qmul(ew, ex, ey, ez, s[QA], s[QA + 1], s[QA + 2], s[QA + 3])
    store_unit_q(s, QA, w, x, y, z)
    return rx, ry


@_jitable
def r6_rows(s):
    """Rows x and y of the rotation matrix of q6 = q_a q_g (sensor -> E6)."""
    w, x, y, z = qmul(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[QG], s[QG + 1], s[QG + 2], s[QG + 3])
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
            2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x))


@_jitable
def r6_row_z(s):
    """Row z of the rotation matrix of q6 = q_a q_g (sensor -> E6)."""
    w, x, y, z = qmul(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[QG], s[QG + 1], s[QG + 2], s[QG + 3])
    return 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)


@_jitable
def settle_bias_filters(s, c):
    r00, r01, r02, r10, r11, r12 = r6_rows(s)
    bx, by, bz = s[B], s[B + 1], s[B + 2]
    butterworth_settle(s, RLP, r00)
    butterworth_settle(s, RLP + 4, r01)
    butterworth_settle(s, RLP + 8, r02)
    butterworth_settle(s, RLP + 12, r10)
    butterworth_settle(s, RLP + 16, r11)
    butterworth_settle(s, RLP + 20, r12)
    butterworth_settle(s, RBLP, r00 * bx + r01 * by + r02 * bz)
    butterworth_settle(s, RBLP + 4, r10 * bx + r11 * by + r12 * bz)


@_jitable
def start_accelerometer(s, c, ax, ay, az):
    """First accepted accelerometer reading: start the mean on it and align q_a."""
    s[SEEN_ACC] = 1.0
    s[ACC_TIME] = 0.0
    for k in range(3):
        s[ACC_MEAN + k] = s[ACC_I + k]
    nx, ny, nz = qrot(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[ACC_I], s[ACC_I + 1], s[ACC_I + 2])
    align_inclination(s, nx, ny, nz)
    butterworth_settle(s, RA, ax)
    butterworth_settle(s, RA + 4, ay)
    butterworth_settle(s, RA + 8, az)


@_jitable
def accept_accelerometer(s, c, ax, ay, az):
    """Classify a reading; keep it (in I and raw) when usable. Returns True if kept."""
    s[ACC_REJ] = 0.0
    if ax != ax or ay != ay or az != az:
        s[N_ACC_MISSING] += 1.0
        return False
    if not plausible3(ax, ay, az, ACC_LIMIT):
        s[N_ACC_INVALID] += 1.0
        return False
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm < c[C_ACC_MIN]:
        s[N_ACC_INVALID] += 1.0
        return False
    if s[SEEN_ACC] > 0.0 and abs(norm - c[C_GRAVITY]) > c[C_ACC_DEV]:
        s[N_ACC_REJECTED] += 1.0
        s[ACC_REJ] = 1.0
        return False
    ix, iy, iz = qrot(s[QG], s[QG + 1], s[QG + 2], s[QG + 3], ax, ay, az)
    s[ACC_I] = ix
    s[ACC_I + 1] = iy
    s[ACC_I + 2] = iz
    s[ACC_AGE] = 0.0
    s[ACC_RAW] = ax
    s[ACC_RAW + 1] = ay
    s[ACC_RAW + 2] = az
    return True


@_jitable
def start_inclination(s, c, dt):
    """Start-up, for tau_acc after the first reading: q_a follows the time-weighted mean of
    a_I so far, m <- m + (a_I - m) dt / T (T the time since the first reading), whose
    error shrinks as T grows instead of decaying from one possibly accelerated sample.
    Then the low-passes are settled on the mean and the regular correction takes over, and
    the heading's start-up mean restarts (its earlier readings saw a rougher inclination)."""
    s[ACC_TIME] += dt
    w = dt / s[ACC_TIME]
    for k in range(3):
        s[ACC_MEAN + k] += w * (s[ACC_I + k] - s[ACC_MEAN + k])
    nx, ny, nz = qrot(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[ACC_MEAN], s[ACC_MEAN + 1], s[ACC_MEAN + 2])
    align_inclination(s, nx, ny, nz)
    if s[ACC_TIME] >= c[C_TAU_ACC]:
        for k in range(3):
            butterworth_settle(s, ALP + 4 * k, s[ACC_MEAN + k])
        settle_bias_filters(s, c)
        s[HEADING_VAR] = HEADING_VAR_UNKNOWN


@_jitable
def correct_inclination(s, c, dt):
    """Low-pass a_I, align q_a with it, and update the bias from the correction rate."""
    lx = butterworth(s, ALP, c, C_ACC_BW, s[ACC_I])
    ly = butterworth(s, ALP + 4, c, C_ACC_BW, s[ACC_I + 1])
    lz = butterworth(s, ALP + 8, c, C_ACC_BW, s[ACC_I + 2])
    # Low-passed R6 and R6 b, with R6 of the prediction (before this correction).
    r00, r01, r02, r10, r11, r12 = r6_rows(s)
    bx, by, bz = s[B], s[B + 1], s[B + 2]
    c00 = butterworth(s, RLP, c, C_ACC_BW, r00)
    c01 = butterworth(s, RLP + 4, c, C_ACC_BW, r01)
    c02 = butterworth(s, RLP + 8, c, C_ACC_BW, r02)
    c10 = butterworth(s, RLP + 12, c, C_ACC_BW, r10)
    c11 = butterworth(s, RLP + 16, c, C_ACC_BW, r11)
    c12 = butterworth(s, RLP + 20, c, C_ACC_BW, r12)
    rbx = butterworth(s, RBLP, c, C_ACC_BW, r00 * bx + r01 * by + r02 * bz)
    rby = butterworth(s, RBLP + 4, c, C_ACC_BW, r10 * bx + r11 * by + r12 * bz)
    nx, ny, nz = qrot(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], lx, ly, lz)
    rx, ry = align_inclination(s, nx, ny, nz)
    if c[C_BIAS_MOTION] > 0.0 and c[C_BIAS_EXTERNAL] == 0.0 and s[REST] == 0.0:
        # innovation y - C b with y = -r / dt + LP(R6 b)_xy, C = LP(R6)_xy
        e0 = -rx / dt + rbx - (c00 * bx + c01 * by + c02 * bz)
        e1 = -ry / dt + rby - (c10 * bx + c11 * by + c12 * bz)
        kalman_update2(s, c00, c01, c02, c10, c11, c12, e0, e1, c[C_BIAS_R_MOTION] / dt)


@_jitable
def kalman_update2(s, c00, c01, c02, c10, c11, c12, e0, e1, r):
    """Bias update with a 2x3 measurement matrix C (rows c0, c1), innovation e, noise r I."""
    pxx, pxy, pxz, pyy, pyz, pzz = s[P], s[P + 1], s[P + 2], s[P + 3], s[P + 4], s[P + 5]
    # u0 = P c0, u1 = P c1 (P symmetric, so C P = [u0'; u1'])
    u0x = pxx * c00 + pxy * c01 + pxz * c02
    u0y = pxy * c00 + pyy * c01 + pyz * c02
    u0z = pxz * c00 + pyz * c01 + pzz * c02
    u1x = pxx * c10 + pxy * c11 + pxz * c12
    u1y = pxy * c10 + pyy * c11 + pyz * c12
    u1z = pxz * c10 + pyz * c11 + pzz * c12
    s00 = c00 * u0x + c01 * u0y + c02 * u0z + r
    s01 = c00 * u1x + c01 * u1y + c02 * u1z
    s11 = c10 * u1x + c11 * u1y + c12 * u1z + r
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    # K = [u0 u1] S^-1
    k0x = u0x * i00 + u1x * i01
    k1x = u0x * i01 + u1x * i11
    k0y = u0y * i00 + u1y * i01
    k1y = u0y * i01 + u1y * i11
    k0z = u0z * i00 + u1z * i01
    k1z = u0z * i01 + u1z * i11
    s[B] += k0x * e0 + k1x * e1
    s[B + 1] += k0y * e0 + k1y * e1
    s[B + 2] += k0z * e0 + k1z * e1
    # P <- P - K C P = P - (K_0 u0' + K_1 u1')
    s[P] = pxx - (k0x * u0x + k1x * u1x)
    s[P + 1] = pxy - (k0x * u0y + k1x * u1y)
    s[P + 2] = pxz - (k0x * u0z + k1x * u1z)
    s[P + 3] = pyy - (k0y * u0y + k1y * u1y)
    s[P + 4] = pyz - (k0y * u0z + k1y * u1z)
    s[P + 5] = pzz - (k0z * u0z + k1z * u1z)


@_jitable
def kalman_update_direct(s, yx, yy, yz, r):
    """Bias update with C = I: S = P + r I, K = P S^-1, b += K (y - b), P -= K P."""
    pxx, pxy, pxz, pyy, pyz, pzz = s[P], s[P + 1], s[P + 2], s[P + 3], s[P + 4], s[P + 5]
    a, b_, c_, d, e, f = pxx + r, pxy, pxz, pyy + r, pyz, pzz + r
    # inverse of the symmetric [[a b c] [b d e] [c e f]] by cofactors
    m00 = d * f - e * e
    m01 = c_ * e - b_ * f
    m02 = b_ * e - c_ * d
    m11 = a * f - c_ * c_
    m12 = b_ * c_ - a * e
    m22 = a * d - b_ * b_
    det = a * m00 + b_ * m01 + c_ * m02
    m00 /= det
    m01 /= det
    m02 /= det
    m11 /= det
    m12 /= det
    m22 /= det
    k00 = pxx * m00 + pxy * m01 + pxz * m02
    k01 = pxx * m01 + pxy * m11 + pxz * m12
    k02 = pxx * m02 + pxy * m12 + pxz * m22
    k10 = pxy * m00 + pyy * m01 + pyz * m02
    k11 = pxy * m01 + pyy * m11 + pyz * m12
    k12 = pxy * m02 + pyy * m12 + pyz * m22
    k20 = pxz * m00 + pyz * m01 + pzz * m02
    k21 = pxz * m01 + pyz * m11 + pzz * m12
    k22 = pxz * m02 + pyz * m12 + pzz * m22
    ex, ey, ez = yx - s[B], yy - s[B + 1], yz - s[B + 2]
    s[B] += k00 * ex + k01 * ey + k02 * ez
    s[B + 1] += k10 * ex + k11 * ey + k12 * ez
    s[B + 2] += k20 * ex + k21 * ey + k22 * ez
    s[P] = pxx - (k00 * pxx + k01 * pxy + k02 * pxz)
    s[P + 1] = pxy - (k00 * pxy + k01 * pyy + k02 * pyz)
    s[P + 2] = pxz - (k00 * pxz + k01 * pyz + k02 * pzz)
    s[P + 3] = pyy - (k10 * pxy + k11 * pyy + k12 * pyz)
    s[P + 4] = pyz - (k10 * pxz + k11 * pyz + k12 * pzz)
    s[P + 5] = pzz - (k20 * pxz + k21 * pyz + k22 * pzz)


@_jitable
def predict_bias(s, c, dt):
    """P <- P + q dt I, each variance capped at sigma_init^2."""
    q = c[C_BIAS_Q] * dt
    cap = c[C_BIAS_SIGMA_INIT] * c[C_BIAS_SIGMA_INIT]
    s[P] = min(s[P] + q, cap)
    s[P + 3] = min(s[P + 3] + q, cap)
    s[P + 5] = min(s[P + 5] + q, cap)


@_jitable
def clip_bias(s, c):
    lim = c[C_BIAS_CLIP]
    for k in range(3):
        s[B + k] = min(max(s[B + k], -lim), lim)


@_jitable
def detect_rest(s, c, gx, gy, gz, gyr_ok, dt):
    """Rest when, for rest_min_time, the rate, its deviation from its low-pass and the
    accelerometer's deviation from its low-pass all stay under their thresholds.
    At rest the low-passed rate measures the bias. Returns the low-passed rate."""
    if not gyr_ok:
        s[REST_TIME] = 0.0
        s[REST] = 0.0
        return 0.0, 0.0, 0.0
    lx = butterworth(s, RG, c, C_REST_BW, gx)
    ly = butterworth(s, RG + 4, c, C_REST_BW, gy)
    lz = butterworth(s, RG + 8, c, C_REST_BW, gz)
    th_g = c[C_REST_TH_GYR] * c[C_REST_TH_GYR]
    dx, dy, dz = gx - lx, gy - ly, gz - lz
    dev_g = dx * dx + dy * dy + dz * dz
    still = dev_g < th_g and lx * lx + ly * ly + lz * lz < th_g
    if s[SEEN_ACC] > 0.0:
        ax, ay, az = s[ACC_RAW], s[ACC_RAW + 1], s[ACC_RAW + 2]
        mx = butterworth(s, RA, c, C_REST_BW, ax)
        my = butterworth(s, RA + 4, c, C_REST_BW, ay)
        mz = butterworth(s, RA + 8, c, C_REST_BW, az)
        ex, ey, ez = ax - mx, ay - my, az - mz
        dev_a = ex * ex + ey * ey + ez * ez
        still = still and dev_a < c[C_REST_TH_ACC] * c[C_REST_TH_ACC]
    s[REST_TIME] = s[REST_TIME] + dt if still else 0.0
    s[REST] = 1.0 if s[REST_TIME] >= c[C_REST_MIN_T] else 0.0
    return lx, ly, lz


@_jitable
def close_field(norm, dip, ref_norm, ref_dip, c):
    return abs(norm - ref_norm) < c[C_MAG_NORM_TH] * ref_norm and abs(dip - ref_dip) < c[C_MAG_DIP_TH]


@_jitable
def track_disturbance(s, c, norm, dip, dtm, turning):
    """Magnetic disturbance detector on the field norm and dip (angle below the horizon).

    Disturbed while the low-passed norm/dip differ from the reference by more than the
    thresholds; undisturbed again after mag_min_undisturbed_time within them, the
    reference then adapting slowly. A new field whose norm and dip stay constant while the
    sensor turns is accepted as the reference after mag_new_time."""
    if s[MAG_N] == 0.0:
        s[NORM_LP] = norm
        s[DIP_LP] = dip
    else:
        k = 1.0 - math.exp(-dtm / c[C_MAG_CUR_TAU])
        s[NORM_LP] += k * (norm - s[NORM_LP])
        s[DIP_LP] += k * (dip - s[DIP_LP])
    s[MAG_N] += 1.0
    n_lp, d_lp = s[NORM_LP], s[DIP_LP]
    if s[REF_STATE] == 0.0:  # provisional reference: the first field
        s[REF_NORM] = n_lp
        s[REF_DIP] = d_lp
        s[REF_STATE] = 1.0
        s[UNDIST_T] = c[C_MAG_MIN_UNDIST]
        s[CAND_NORM] = n_lp
        s[CAND_DIP] = d_lp
    k_ref = 1.0 - math.exp(-dtm / c[C_MAG_REF_TAU])
    if close_field(n_lp, d_lp, s[REF_NORM], s[REF_DIP], c):
        s[UNDIST_T] += dtm
        if s[UNDIST_T] >= c[C_MAG_MIN_UNDIST]:
            s[MAG_DIST] = 0.0
            s[REF_NORM] += k_ref * (n_lp - s[REF_NORM])
            s[REF_DIP] += k_ref * (d_lp - s[REF_DIP])
            s[REJECT_T] = max(s[REJECT_T] - c[C_MAG_REJ_FACTOR] * dtm, 0.0)
    else:
        s[UNDIST_T] = 0.0
        s[MAG_DIST] = 1.0
    if close_field(n_lp, d_lp, s[CAND_NORM], s[CAND_DIP], c):
        s[CAND_NORM] += k_ref * (n_lp - s[CAND_NORM])
        s[CAND_DIP] += k_ref * (d_lp - s[CAND_DIP])
        if turning:
            s[CAND_T] += dtm
    else:
        s[CAND_NORM] = n_lp
        s[CAND_DIP] = d_lp
        s[CAND_T] = 0.0
    needed = c[C_MAG_NEW_FIRST_T] if s[REF_STATE] == 1.0 else c[C_MAG_NEW_T]
    if s[CAND_T] >= needed and (s[MAG_DIST] > 0.0 or s[REF_STATE] == 1.0):
        s[REF_NORM] = s[CAND_NORM]
        s[REF_DIP] = s[CAND_DIP]
        s[REF_STATE] = 2.0
        s[MAG_DIST] = 0.0
        s[UNDIST_T] = c[C_MAG_MIN_UNDIST]
        s[REJECT_T] = 0.0


@_jitable
def correct_heading(s, c, mx, my, mz, gx, gy, gz):
    """Heading correction from one magnetometer reading (uT, sensor frame)."""
    if mx != mx or my != my or mz != mz:
        s[N_MAG_MISSING] += 1.0
        return
    norm = math.sqrt(mx * mx + my * my + mz * mz) if plausible3(mx, my, mz, MAG_LIMIT) else 0.0
    if norm < c[C_MAG_MIN] or s[SEEN_ACC] == 0.0:
        s[N_MAG_INVALID] += 1.0
        return
    w, x, y, z = qmul(s[QA], s[QA + 1], s[QA + 2], s[QA + 3], s[QG], s[QG + 1], s[QG + 2], s[QG + 3])
    ex, ey, ez = qrot(w, x, y, z, mx, my, mz)
    h = math.sqrt(ex * ex + ey * ey)
    if h < 1e-6 * norm:  # vertical field: no heading information
        s[N_MAG_INVALID] += 1.0
        return
    dtm = min(s[MAG_AGE], c[C_MAX_DT])
    s[MAG_AGE] = 0.0
    rx, ry, rz = gx - s[B], gy - s[B + 1], gz - s[B + 2]
    turning = rx * rx + ry * ry + rz * rz >= c[C_MAG_NEW_GYR] * c[C_MAG_NEW_GYR]
    track_disturbance(s, c, norm, math.atan2(-ez, h), dtm, turning)
    target = 0.5 * math.pi - math.atan2(ey, ex)
    if s[MAG_DIST] > 0.0 and s[REJECT_T] < c[C_MAG_MAX_REJ]:
        # Rejected: a mildly disturbed field still carries heading information, so it keeps
        # a weight reduced by Tukey's biweight of the disturbance size, (1 - (eps/eps_max)^2)^2
        # for eps < eps_max (else none), eps^2 = (dnorm / ref_norm)^2 + ddip^2 (rad), the
        # low-passed norm and dip against the reference.
        s[REJECT_T] += dtm
        s[N_MAG_REJECTED] += 1.0
        if c[C_MAG_SOFT] > 0.0 and s[SEEN_MAG] > 0.0:
            dn = (s[NORM_LP] - s[REF_NORM]) / s[REF_NORM]
            dd = s[DIP_LP] - s[REF_DIP]
            u = (dn * dn + dd * dd) / (c[C_MAG_SOFT] * c[C_MAG_SOFT])
            if u < 1.0:
                update_heading(s, target, dtm * (1.0 - u) * (1.0 - u))
        return
    s[HEADING_AGE] = 0.0
    r20, r21, r22 = r6_row_z(s)
    if s[SEEN_MAG] == 0.0:
        s[SEEN_MAG] = 1.0
        s[DELTA] = wrap(target)
        s[HLP] = r20
        s[HLP + 1] = r21
        s[HLP + 2] = r22
        s[HLP + 3] = r20 * s[B] + r21 * s[B + 1] + r22 * s[B + 2]
        return
    steady = s[HEADING_VAR] * c[C_TAU_MAG] < 2.0  # near p_ss = 1 / tau_mag
    k, e = update_heading(s, target, dtm)
    # Vertical bias through the heading correction, as for the inclination: the E6 frame
    # turns by (R6 db)_z, which the heading filter (first-order, gain k) undoes at the
    # rate k e / dtm; row z of R6 and (R6 b)_z pass through the same first-order filter.
    s[HLP] += k * (r20 - s[HLP])
    s[HLP + 1] += k * (r21 - s[HLP + 1])
    s[HLP + 2] += k * (r22 - s[HLP + 2])
    s[HLP + 3] += k * (r20 * s[B] + r21 * s[B + 1] + r22 * s[B + 2] - s[HLP + 3])
    if (c[C_BIAS_MAG_SIGMA] > 0.0 and c[C_BIAS_EXTERNAL] == 0.0 and s[REST] == 0.0
            and steady and dtm > 0.0):
        c0, c1, c2 = s[HLP], s[HLP + 1], s[HLP + 2]
        innovation = -k * e / dtm + s[HLP + 3] - (c0 * s[B] + c1 * s[B + 1] + c2 * s[B + 2])
        kalman_update1(s, c0, c1, c2, innovation, c[C_BIAS_R_MAG] / dtm)
        clip_bias(s, c)


@_jitable
def update_heading(s, target, weight):
    """Scalar Kalman update of delta with the reading's heading target (rad).

    The heading's relative variance p (1/s) grows by dt / tau_mag^2 per second (see
    ``step``); a reading has relative noise 1 / weight, weight = the time it stands for
    (s, reduced for disturbed readings), so k = p w / (1 + p w), delta <- delta + k e,
    p <- (1 - k) p. In steady state k = dt / tau_mag (the first-order filter of time
    constant tau_mag); from an unknown heading the gains run 1, 1/2, 1/3, ... (the mean),
    and after a rejected stretch p has grown, so the heading recovers faster.
    Returns (k, e)."""
    pw = s[HEADING_VAR] * weight
    k = pw / (1.0 + pw)
    e = wrap(target - s[DELTA])
    s[DELTA] = wrap(s[DELTA] + k * e)
    s[HEADING_VAR] -= k * s[HEADING_VAR]
    return k, e


@_jitable
def kalman_update1(s, c0, c1, c2, e, r):
    """Bias update with one measurement row C = (c0, c1, c2), innovation e, noise r."""
    pxx, pxy, pxz, pyy, pyz, pzz = s[P], s[P + 1], s[P + 2], s[P + 3], s[P + 4], s[P + 5]
    ux = pxx * c0 + pxy * c1 + pxz * c2
    uy = pxy * c0 + pyy * c1 + pyz * c2
    uz = pxz * c0 + pyz * c1 + pzz * c2
    inv = 1.0 / (c0 * ux + c1 * uy + c2 * uz + r)
    kx, ky, kz = ux * inv, uy * inv, uz * inv
    s[B] += kx * e
    s[B + 1] += ky * e
    s[B + 2] += kz * e
    s[P] = pxx - kx * ux
    s[P + 1] = pxy - kx * uy
    s[P + 2] = pxz - kx * uz
    s[P + 3] = pyy - ky * uy
    s[P + 4] = pyz - ky * uz
    s[P + 5] = pzz - kz * uz


@_jitable
def step(s, c, gx, gy, gz, ax, ay, az, mx, my, mz, dt):
    """Advance the filter by one sample.

    gyr (rad/s), acc (m/s^2), mag (uT) in the sensor frame; a missing reading is NaN.
    dt (s): interval ending at this sample; 0 for the first (initialisation only)."""
    s[N_SAMPLES] += 1.0
    if not (dt >= 0.0 and dt <= c[C_MAX_DT]):
        s[N_DT_BAD] += 1.0
        dt = 0.0
    if dt > 0.0 and abs(dt - s[COEF_DT]) > DT_TOLERANCE * dt:
        s[COEF_DT] = dt
    if s[COEF_DT] > 0.0 and c[C_DT] != s[COEF_DT]:
        refresh(c, s[COEF_DT])
    gyr_ok = plausible3(gx, gy, gz, GYR_LIMIT)
    if not gyr_ok:
        s[N_GYR_BAD] += 1.0
    elif s[SEEN_GYR] == 0.0:
        s[SEEN_GYR] = 1.0
        butterworth_settle(s, RG, gx)
        butterworth_settle(s, RG + 4, gy)
        butterworth_settle(s, RG + 8, gz)
    if dt > 0.0 and gyr_ok:
        integrate_gyro(s, gx, gy, gz, dt)

    if c[C_USE_ACC] > 0.0:
        if accept_accelerometer(s, c, ax, ay, az) and s[SEEN_ACC] == 0.0:
            start_accelerometer(s, c, ax, ay, az)
        elif dt > 0.0 and s[SEEN_ACC] > 0.0 and s[ACC_AGE] <= c[C_ACC_HOLD]:
            if s[ACC_TIME] < c[C_TAU_ACC]:
                start_inclination(s, c, dt)
            else:
                correct_inclination(s, c, dt)
        s[ACC_AGE] += dt

    # Gyro mode is integration only: the bias is estimated with the accelerometer's help
    # (rest detection, inclination corrections), so without it the bias stays as given.
    if dt > 0.0 and c[C_USE_ACC] > 0.0:
        lx, ly, lz = detect_rest(s, c, gx, gy, gz, gyr_ok, dt)
        predict_bias(s, c, dt)
        if s[REST] > 0.0 and c[C_BIAS_EXTERNAL] == 0.0:
            kalman_update_direct(s, lx, ly, lz, c[C_BIAS_R_REST] / dt)
        clip_bias(s, c)

    if c[C_USE_MAG] > 0.0:
        s[HEADING_VAR] = min(s[HEADING_VAR] + dt / (c[C_TAU_MAG] * c[C_TAU_MAG]), HEADING_VAR_UNKNOWN)
        correct_heading(s, c, mx, my, mz, gx, gy, gz)
        s[MAG_AGE] += dt
        s[HEADING_AGE] += dt


@_jitable
def run(s, c, t, gyr, acc, mag, given, q_out, bias_out, sigma_out, flags_out):
    """Batch loop: step through rows k of t (N,), gyr/acc/mag (N, 3) (NaN = missing),
    writing q_out (N, 4), bias_out (N, 3) rad/s, sigma_out (N, 3) rad/s and flags_out
    (N, 4) = (rest, mag_disturbed, acc_rejected, heading_age s). dt of row 0 is 0
    (initialisation). With c[bias_external] set (the offline passes), row k of given
    (N, 4) supplies the bias (rad/s, columns 0-2; not estimated) and tau_mag (s, column 3)."""
    n = t.shape[0]
    external = c[C_BIAS_EXTERNAL] > 0.0
    for k in range(n):
        dt = t[k] - t[k - 1] if k > 0 else 0.0
        if external:
            s[B] = given[k, 0]
            s[B + 1] = given[k, 1]
            s[B + 2] = given[k, 2]
            c[C_TAU_MAG] = given[k, 3]
        step(s, c, gyr[k, 0], gyr[k, 1], gyr[k, 2], acc[k, 0], acc[k, 1], acc[k, 2],
             mag[k, 0], mag[k, 1], mag[k, 2], dt)
        w, x, y, z = output(s)
        q_out[k, 0] = w
        q_out[k, 1] = x
        q_out[k, 2] = y
        q_out[k, 3] = z
        bias_out[k, 0] = s[B]
        bias_out[k, 1] = s[B + 1]
        bias_out[k, 2] = s[B + 2]
        sigma_out[k, 0] = math.sqrt(max(s[P], 0.0))
        sigma_out[k, 1] = math.sqrt(max(s[P + 3], 0.0))
        sigma_out[k, 2] = math.sqrt(max(s[P + 5], 0.0))
        flags_out[k, 0] = s[REST]
        flags_out[k, 1] = s[MAG_DIST]
        flags_out[k, 2] = s[ACC_REJ]
        flags_out[k, 3] = s[HEADING_AGE]
