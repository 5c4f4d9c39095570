"""Reading identification data: jaxpole CSVs, pushes and the complexpendulum lab data.

Formats (comma separated, one header line, SI units):

* **trajectory** CSV: columns ``t, x, x_dot, theta, theta_dot, force`` (any order;
  extra columns are ignored). theta = 0 upright (jaxpole's convention).
* **pushes** CSV: the trajectory columns (``x_dot``, ``theta_dot`` optional) plus an
  integer column ``push`` numbering the pushes; each push starts at rest when its force
  starts. A trajectory CSV without ``push`` is one push.
* **complexpendulum** CSV (real rig, ``../shared/data/complexpendulum``): columns
  ``Time, PWM, X, Xdot, Theta, Thetadot``; the force is the rig's affine map
  ``F = M1 PWM + M0`` with ``M1``, ``M0`` from its ``params.xml`` while the drive is
  on, and ``F = 0`` while it is off (``|PWM| <= 0.001``, the rig simulator's dead
  zone: the offset M0 = -0.22 N is a property of the running drive, a free swing with
  PWM 0 has no force on the cart). Theta is pi when hanging (jaxpole's convention)
  and is logged wrapped to (-pi, pi]: the reader unwraps it (`unwrap_angle`), so
  differences and filters never see the 2 pi jumps.

Missing or misnamed columns raise ``ValueError`` naming them and the columns found.
"""

from __future__ import annotations

import csv
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from io import StringIO

import numpy as np

from jaxpole.files import atomic_write_text

TRAJECTORY_COLUMNS = ("t", "x", "x_dot", "theta", "theta_dot", "force")
PUSH_REQUIRED = ("t", "x", "force")
COMPLEXPENDULUM_COLUMNS = ("Time", "PWM", "X", "Xdot", "Theta", "Thetadot")


@dataclass(frozen=True)
class Trajectory:
    """One recorded trajectory (NumPy arrays ``(N,)``; missing columns are None;
    ``lines``: the CSV line of each sample, when read from a file)."""

    t: np.ndarray
    x: np.ndarray
    force: np.ndarray
    x_dot: np.ndarray | None = None
    theta: np.ndarray | None = None
    theta_dot: np.ndarray | None = None
    source: str = ""
    pwm: np.ndarray | None = None  # the rig's drive command, when logged
    lines: np.ndarray | None = None

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def window(self, start: float | None = None, end: float | None = None):
        """The samples with ``start <= t <= end`` [s] (None: the log's own ends)."""
        lo = -np.inf if start is None else start
        hi = np.inf if end is None else end
        keep = (self.t >= lo - 1e-9) & (self.t <= hi + 1e-9)
        if keep.sum() < 2:
            raise ValueError(
                f"{self.source}: the window [{start}, {end}] s holds {int(keep.sum())} "
                f"sample(s); the log spans [{self.t[0]:g}, {self.t[-1]:g}] s"
            )
        cut = {n: (None if getattr(self, n) is None else getattr(self, n)[keep])
               for n in ("t", "x", "force", "x_dot", "theta", "theta_dot", "pwm",
                         "lines")}
        return Trajectory(source=self.source, **cut)

    def push(self, with_theta: bool = True):
        """``(t, x, force[, theta])`` for `jaxpole.sysid.identify_friction`."""
        if with_theta and self.theta is not None:
            return (self.t, self.x, self.force, self.theta)
        return (self.t, self.x, self.force)


def _read_table(path: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``(header, values (rows, columns), line number of each row)``; ValueError
    naming the file (and line) for what is not a numeric CSV table."""
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise ValueError(f"{path}: empty file (no header line)") from None
            rows = [(reader.line_num, r) for r in reader
                    if r and any(c.strip() for c in r)]
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text (UTF-8) CSV file: {err.reason} at "
                         f"byte {err.start}") from None
    except csv.Error as err:
        raise ValueError(f"{path}: line {reader.line_num}: not CSV: {err}") from None
    if not rows:
        raise ValueError(f"{path}: no data rows after the header")
    values = []
    for line, r in rows:
        if len(r) != len(header):
            raise ValueError(
                f"{path}: line {line} is ragged: {len(r)} field(s), expected "
                f"{len(header)} like the header {header}"
            )
        try:
            values.append([float(c) for c in r])
        except ValueError:
            bad = next(c for c in r if not _is_float(c))
            raise ValueError(
                f"{path}: line {line}: non-numeric entry {bad!r}") from None
    return header, np.array(values, dtype=float), np.array([ln for ln, _ in rows])


def _is_float(text) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _columns(path, header, required, optional=()):
    missing = [c for c in required if c not in header]
    if missing:
        lower = {h.lower(): h for h in header}
        hints = [f"{m!r} (found {lower[m.lower()]!r}?)" for m in missing
                 if m.lower() in lower and lower[m.lower()] != m]
        hint = ("; case differs for " + ", ".join(hints)) if hints else ""
        raise ValueError(
            f"{path}: missing column(s) {missing}; found {header}; "
            f"required {list(required)}" + (f", optional {list(optional)}"
                                             if optional else "") + hint
        )
    return {c: header.index(c) for c in (*required, *optional) if c in header}


def detect_format(path: str) -> str:
    """``"complexpendulum"``, ``"pushes"`` or ``"trajectory"`` from the header."""
    try:
        with open(path, newline="") as fh:
            header = [h.strip() for h in next(csv.reader(fh), [])]
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text (UTF-8) CSV file: {err.reason} at "
                         f"byte {err.start}") from None
    except csv.Error as err:
        raise ValueError(f"{path}: line 1: not CSV: {err}") from None
    if "PWM" in header or "Time" in header:
        return "complexpendulum"
    if "push" in header:
        return "pushes"
    return "trajectory"


def read_trajectory(path: str) -> Trajectory:
    """Read a trajectory CSV with all of ``t, x, x_dot, theta, theta_dot, force``."""
    header, data, lines = _read_table(path)
    idx = _columns(path, header, TRAJECTORY_COLUMNS)
    cols = {c: data[:, i] for c, i in idx.items()}
    cols["theta"] = unwrap_angle(cols["theta"])
    return Trajectory(source=path, lines=lines, **cols)


def read_pushes(path: str) -> list[Trajectory]:
    """Read a pushes CSV (``push`` column optional) into one `Trajectory` per push."""
    header, data, lines = _read_table(path)
    optional = ("x_dot", "theta", "theta_dot", "push")
    idx = _columns(path, header, PUSH_REQUIRED, optional)
    if "push" in idx:
        ids = data[:, idx["push"]]
        bad = ~np.isfinite(ids) | (ids != np.round(ids))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{path}: line {lines[i]}: push id {float(ids[i])!r}; "
                             "allowed: an integer numbering the push")
        order = list(dict.fromkeys(ids.tolist()))
    else:
        ids = np.zeros(len(data))
        order = [0.0]
    out = []
    for pid in order:
        sel = ids == pid
        if "push" in idx:
            first = int(np.argmax(sel))
            gap = np.flatnonzero(~sel[first:first + int(sel.sum())])
            if gap.size:
                j = first + int(gap[0])
                raise ValueError(
                    f"{path}: line {lines[j]}: push {int(pid)} is interrupted by "
                    f"push {int(ids[j])}; allowed: each push's rows together")
        kw = {c: data[sel, i] for c, i in idx.items() if c != "push"}
        if "theta" in kw:
            kw["theta"] = unwrap_angle(kw["theta"])
        source = f"{path}#push={int(pid)}" if "push" in idx else path
        out.append(Trajectory(source=source, lines=lines[sel], **kw))
    return out


def read_rig_params(path: str) -> dict[str, float]:
    """The attributes of a complexpendulum ``params.xml`` as floats (ValueError
    naming the file for invalid XML or a non-numeric attribute)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"{path}: invalid XML: {err}") from None
    out = {}
    for k, v in root.attrib.items():
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"{path}: attribute {k}={v!r} is not a number") from None
    return out


def read_complexpendulum(path: str, *, params_xml: str | None = None,
                         gain: float | None = None,
                         offset: float | None = None) -> Trajectory:
    """Read a complexpendulum CSV (``Time, PWM, X, Xdot, Theta, Thetadot``).

    The force [N] is ``gain * PWM + offset`` (the rig's affine actuator map). Unless
    given, ``gain`` = M1 and ``offset`` = M0 are read from ``params_xml`` (default:
    ``params.xml`` beside the CSV).
    """
    header, data, lines = _read_table(path)
    idx = _columns(path, header, COMPLEXPENDULUM_COLUMNS)
    if gain is None or offset is None:
        xml = params_xml or os.path.join(os.path.dirname(path), "params.xml")
        if not os.path.exists(xml):
            raise ValueError(
                f"{path}: the PWM->force map needs M1 and M0: pass gain= and offset= "
                f"or a params.xml (not found at {xml})"
            )
        rig = read_rig_params(xml)
        for key in ("M1", "M0"):
            if key not in rig:
                raise ValueError(f"{xml}: attribute {key!r} missing; found {list(rig)}")
        gain = rig["M1"] if gain is None else gain
        offset = rig["M0"] if offset is None else offset
    col = {c: data[:, i] for c, i in idx.items()}
    force = pwm_to_force(col["PWM"], gain, offset)
    return Trajectory(t=col["Time"], x=col["X"], force=force, x_dot=col["Xdot"],
                      theta=unwrap_angle(col["Theta"]),
                      theta_dot=_fix_wrap_artefacts(col["Time"], col["Theta"],
                                                    col["Thetadot"]),
                      source=path, pwm=col["PWM"], lines=lines)


def _fix_wrap_artefacts(t, theta, theta_dot):
    """The rig's logged angular velocity with its wrap artefacts replaced.

    A logged |theta_dot| above pi / (2 h) (a quarter turn per sample, 157 rad/s at
    100 Hz, far beyond any swing of the pole) is a difference taken across the +-pi
    wrap (FreeFallHold.csv starts with 310 rad/s); such samples get the wrapped
    backward difference of the logged angle instead (0 for the first).
    """
    h = np.diff(t, prepend=t[0] - (t[1] - t[0]) if t.size > 1 else 1.0)
    bad = np.abs(theta_dot) > 0.5 * np.pi / np.maximum(h, 1e-12)
    if not bad.any():
        return theta_dot
    d = np.remainder(np.diff(theta, prepend=theta[0]) + np.pi, 2 * np.pi) - np.pi
    return np.where(bad, d / h, theta_dot)


DRIVE_DEADZONE = 1e-3  # |PWM| at or below which the rig's drive is off


def pwm_to_force(pwm, gain, offset, deadzone=DRIVE_DEADZONE):
    """The rig's actuator map [N]: ``gain PWM + offset`` while ``|PWM| > deadzone``,
    0 while the drive is off (as the complexpendulum simulator models its rig)."""
    pwm = np.asarray(pwm, float)
    return np.where(np.abs(pwm) > deadzone, gain * pwm + offset, 0.0)


def unwrap_angle(theta):
    """An angle log [rad] with its 2 pi jumps removed (NumPy; steps > pi are wraps).

    Identification differentiates and filters the angle, so it must see the
    continuous angle. The first sample is kept; re-wrapping the result gives the
    input back. Sampling must be fast enough that the true angle moves less than pi
    per sample (at 100 Hz: below 314 rad/s).
    """
    return np.unwrap(np.asarray(theta, float))


def read_any(path: str) -> list[Trajectory]:
    """Read any supported file as a list of trajectories (pushes)."""
    fmt = detect_format(path)
    if fmt == "complexpendulum":
        return [read_complexpendulum(path)]
    return read_pushes(path)


def write_trajectory(path: str, t, x, x_dot, theta, theta_dot, force,
                     push=None) -> None:
    """Write a trajectory (or, with ``push`` ids, a pushes) CSV, atomically."""
    cols = [np.asarray(v, float) for v in (t, x, x_dot, theta, theta_dot, force)]
    names = list(TRAJECTORY_COLUMNS)
    if push is not None:
        cols.append(np.asarray(push, float))
        names.append("push")
    n = cols[0].shape[0]
    for name, c in zip(names, cols, strict=True):
        if c.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {c.shape}")
    fh = StringIO()
    w = csv.writer(fh)
    w.writerow(names)
    for row in np.stack(cols, axis=1):
        w.writerow([repr(float(v)) if i < 6 else str(int(v))
                    for i, v in enumerate(row)])
    atomic_write_text(path, fh.getvalue())


def write_complexpendulum(path: str, t, pwm, x, theta) -> None:
    """Write a log in the complexpendulum format (``Time, PWM, X, Xdot, Theta,
    Thetadot``): the velocities are backward differences as the rig logs them (the
    angle's wrapped to (-pi, pi]), the first one 0; written atomically."""
    t, pwm, x, theta = (np.asarray(v, float) for v in (t, pwm, x, theta))
    n = t.shape[0]
    for name, c in (("pwm", pwm), ("x", x), ("theta", theta)):
        if c.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {c.shape}")
    h = np.diff(t)
    xd = np.concatenate([[0.0], np.diff(x) / h])
    dth = np.remainder(np.diff(theta) + np.pi, 2 * np.pi) - np.pi
    thd = np.concatenate([[0.0], dth / h])
    fh = StringIO()
    w = csv.writer(fh)
    w.writerow(COMPLEXPENDULUM_COLUMNS)
    for row in zip(t, pwm, x, xd, theta, thd, strict=True):
        w.writerow([repr(float(v)) for v in row])
    atomic_write_text(path, fh.getvalue())
