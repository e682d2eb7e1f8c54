"""imutrack estimate: the orientation of every sample of a whole log, as fast as possible.

    imutrack estimate session.csv -o orientation.csv [--euler] [--bias] [--flags]
    imutrack estimate trial.hdf5 -o est.csv --compare [--plot est.png]
    imutrack estimate trial.hdf5 -o est.csv --offline     # acausal: uses future samples too
    imutrack estimate trial.hdf5 --compare --params tuned.toml   # FusionParams from a file
    imutrack estimate session.csv --calibration wt901.toml -o out.csv   # calibrated first (imutrack calibrate)
    imutrack estimate session.csv -o ned.csv --frame NED --euler        # earth frame NED (or NWU)

The output CSV has '#' metadata lines, then the header ``t_s,qw,qx,qy,qz`` (+ Euler
angles in degrees, gyro bias in rad/s, flags), one row per input sample; the
quaternion is sensor-to-earth (ENU in marg mode), written with 17 significant digits.

``--compare`` (logs that carry a reference orientation: BROAD, EuRoC ground truth, a
phone's own orientation, a simulator log) prints the BROAD error metric: RMS of the
total, heading and inclination error angles in degrees over the samples where the
reference is valid. In gyro mode nothing is absolute, so the estimate is aligned to
the reference at its first valid sample (the figure the BROAD README quotes for
gyroscope-only integration).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from imutrack.errors import ImutrackError, LogFormatError, UsageError, require
from imutrack.orientation import quaternion as quat
from imutrack.orientation.frames import EARTH_FRAMES, FROM_ENU
from imutrack.orientation.fusion import MODES, FusionParams, fuse
from imutrack.orientation.metrics import error_angles, rmse_deg

from ..params_file import load_params
from .common import Progress

__all__ = ["add_parser", "estimate_recording"]

#: Rows formatted and written per chunk (the progress bar advances per chunk).
_CHUNK = 50_000


def add_parser(commands) -> None:
    est = commands.add_parser("estimate", help="estimate the orientation of a whole log, offline")
    est.add_argument("log", help="log file or export folder "
                     "(imutrack CSV, BROAD, EuRoC, Sensor Logger, phyphox, x-io, raw capture)")
    est.add_argument("--output", "-o", metavar="OUT", help="CSV to write (t_s, qw, qx, qy, qz, ...)")
    est.add_argument("--format", default=None, help="force the log format instead of recognising it")
    est.add_argument("--protocol", default=None, help="raw serial capture: the protocol its bytes are in")
    est.add_argument("--rate", type=float, default=None,
                     help="raw capture of a protocol without device time: its rate, Hz")
    est.add_argument("--mode", default="auto", choices=MODES,
                     help="estimator mode (default: auto, from the sensors in the log)")
    est.add_argument("--params", metavar="FILE",
                     help="estimator parameters: a JSON or TOML file of FusionParams names and values")
    est.add_argument("--calibration", metavar="FILE.toml",
                     help="a calibration file (imutrack calibrate) applied to the log's samples first")
    est.add_argument("--offline", action="store_true", help="acausal estimate: use past and future samples")
    est.add_argument("--frame", default="ENU", choices=EARTH_FRAMES,
                     help="earth frame of the written quaternion and Euler angles: q_F = c_F * q_ENU (default ENU)")
    est.add_argument("--euler", action="store_true", help="add yaw_deg, pitch_deg, roll_deg (intrinsic ZYX)")
    est.add_argument("--bias", action="store_true", help="add the estimated gyro bias, rad/s")
    est.add_argument("--flags", action="store_true", help="add rest, mag_disturbed, acc_rejected (0/1)")
    est.add_argument("--compare", action="store_true", help="print the error against the log's reference orientation")
    est.add_argument("--plot", metavar="PNG",
                     help="with --compare: save a plot of estimate and reference (needs matplotlib)")
    est.set_defaults(run=run)


def estimate_recording(recording, mode: str = "auto", offline: bool = False, align_to_reference: bool = False,
                       params: FusionParams | None = None):
    """(q (N, 4), FusionResult) for a Recording; gyro mode aligned to the first valid reference if asked."""
    result = fuse(recording.batch, params, mode=mode, offline=offline)
    q = result.q
    if align_to_reference and result.mode == "gyro" and recording.reference is not None:
        k = _first_valid_reference(recording)
        # q_k = q0 P_k with P the gyro product; choose q0' so that q'_k = r_k: q' = r_k q_k* q.
        q = quat.multiply(quat.multiply(recording.reference[k], quat.conjugate(q[k])), q)
    return q, result


def _first_valid_reference(recording) -> int:
    """Index of the first sample with a reference orientation (whether or not it is scored)."""
    valid = np.all(np.isfinite(recording.reference), axis=1)
    if not valid.any():
        raise UsageError("the log's reference orientation has no valid sample")
    return int(np.argmax(valid))


def _reference_mask(recording) -> np.ndarray:
    valid = np.all(np.isfinite(recording.reference), axis=1)
    if recording.reference_valid is not None:
        valid &= recording.reference_valid
    return valid


def _write(path: str, recording, q: np.ndarray, result, args) -> None:
    columns = ["t_s", "qw", "qx", "qy", "qz"]
    q = quat.multiply(FROM_ENU[args.frame], q)  # the earth frame asked for (orientation.frames)
    blocks = [recording.batch.t[:, None], q]
    if args.euler:
        columns += ["yaw_deg", "pitch_deg", "roll_deg"]
        blocks.append(np.degrees(quat.to_euler_zyx(q)))
    if args.bias:
        columns += ["bias_x_rad_s", "bias_y_rad_s", "bias_z_rad_s"]
        blocks.append(result.bias)
    if args.flags:
        columns += ["rest", "mag_disturbed", "acc_rejected"]
        blocks.append(np.stack([result.rest, result.mag_disturbed, result.acc_rejected], axis=1).astype(np.float64))
    table = np.hstack(blocks)
    formats = ["%.17g"] * table.shape[1]
    if args.flags:
        formats[-3:] = ["%d"] * 3
    header = (
        f"# imutrack estimate of {args.log}\n"
        f"# mode: {result.mode}{' (offline)' if args.offline else ''}\n"
        f"# frame: {result.frame}\n"
        f"# earth frame: {args.frame}{'' if args.frame == 'ENU' else f' (q_{args.frame} = c * q_ENU)'}\n"
        + (f"# params: {args.params}\n" if args.params else "")
        + (f"# calibration: {args.calibration}\n" if args.calibration else "")
        + "# quaternion: (w, x, y, z), sensor-to-earth; Euler: intrinsic ZYX, degrees\n"
        + ",".join(columns)
        + "\n"
    )
    row = ",".join(formats) + "\n"
    progress = Progress("writing", len(table))
    try:
        with open(path, "w", encoding="ascii", newline="\n") as out:
            out.write(header)
            for start in range(0, len(table), _CHUNK):
                chunk = table[start : start + _CHUNK]
                # One %-format of the whole chunk: no per-row Python call.
                out.write((row * len(chunk)) % tuple(chunk.ravel().tolist()))
                progress.update(start + len(chunk))
    except OSError as exc:
        raise ImutrackError(f"{path}: {exc.strerror or exc}") from None


def _compare(recording, q: np.ndarray, result, args) -> None:
    if recording.reference is None:
        raise UsageError(f"{args.log}: this log carries no reference orientation to compare with")
    valid = _reference_mask(recording)
    errors = error_angles(q, recording.reference)
    total, heading, inclination = (rmse_deg(a, valid) for a in (errors.total, errors.heading, errors.inclination))
    print(f"{args.log}: {int(valid.sum())} samples compared, mode {result.mode}{' offline' if args.offline else ''}")
    print(f"  RMSE total {total:.3f} deg, heading {heading:.3f} deg, inclination {inclination:.3f} deg")
    if result.mode == "imu":
        print("  (imu mode: heading is relative to the start, so compare the inclination)")
    if args.plot:
        _plot(args.plot, recording, q, errors, valid)


def _plot(path: str, recording, q, errors, valid) -> None:
    matplotlib = require("matplotlib", "plot", "--plot")
    matplotlib.use("Agg")  # no display: before pyplot is imported
    plt = require("matplotlib.pyplot", "plot", "--plot")
    t = recording.batch.t - recording.batch.t[0]
    est = np.degrees(quat.to_euler_zyx(q))
    ref = np.degrees(quat.to_euler_zyx(np.where(np.isfinite(recording.reference), recording.reference, 1.0)))
    ref[~np.all(np.isfinite(recording.reference), axis=1)] = np.nan
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(10, 9))
    for ax, k, name in zip(axes, range(3), ("yaw", "pitch", "roll")):
        ax.plot(t, ref[:, k], label="reference", lw=1)
        ax.plot(t, est[:, k], label="estimate", lw=1)
        ax.set_ylabel(f"{name} (deg)")
    axes[0].legend(loc="upper right")
    for name, angle in (("total", errors.total), ("heading", errors.heading), ("inclination", errors.inclination)):
        axes[3].plot(t, np.where(valid, np.degrees(angle), np.nan), label=name, lw=1)
    axes[3].set_ylabel("error (deg)")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    print(f"  plot saved to {path}")


def run(args: argparse.Namespace) -> int:
    from imutrack.drivers.logs import open_log

    if not args.output and not args.compare:
        raise UsageError("nothing to do: give --output OUT.csv and/or --compare")
    if args.plot and not args.compare:
        raise UsageError("--plot goes with --compare")
    params = None if args.params is None else load_params(args.params)
    given = (("format", args.format), ("protocol", args.protocol), ("rate_hz", args.rate))
    options = {k: v for k, v in given if v is not None}
    recording = open_log(args.log, **options)
    if len(recording) == 0:
        raise LogFormatError(args.log, "no samples")
    if args.calibration:
        from imutrack.drivers.calibration_file import read_calibration

        recording.batch = read_calibration(args.calibration).apply_batch(recording.batch)
    q, result = estimate_recording(recording, args.mode, args.offline, align_to_reference=args.compare, params=params)
    if args.output:
        _write(args.output, recording, q, result, args)
        print(f"imutrack estimate: {len(q)} samples, mode {result.mode}, written to {args.output}", file=sys.stderr)
    if args.compare:
        _compare(recording, q, result, args)
    return 0
