"""Reading identification data: jaxpole CSVs, pushes and the complexpendulum lab data.

Formats (comma separated, one header line, SI units):

* **trajectory** CSV: columns ``t, x, x_dot, theta, theta_dot, force`` (any order;
  extra columns are ignored). theta = 0 upright (jaxpole's convention).
* **pushes** CSV: the trajectory columns (``x_dot``, ``theta_dot`` optional) plus an
  integer column ``push`` numbering the pushes; each push starts at rest when its force
  starts. A trajectory CSV without ``push`` is one push.
* **complexpendulum** CSV (real rig, ``../shared/data/complexpendulum``): columns
  ``Time, PWM, X, Xdot, Theta, Thetadot``; the force is the affine map
  ``F = M1 PWM + M0`` with ``M1``, ``M0`` from the rig's ``params.xml``. Theta is
  already pi when hanging.

Missing or misnamed columns raise ``ValueError`` naming them and the columns found.
"""

from __future__ import annotations

import csv
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

TRAJECTORY_COLUMNS = ("t", "x", "x_dot", "theta", "theta_dot", "force")
PUSH_REQUIRED = ("t", "x", "force")
COMPLEXPENDULUM_COLUMNS = ("Time", "PWM", "X", "Xdot", "Theta", "Thetadot")


@dataclass(frozen=True)
class Trajectory:
    """One recorded trajectory (NumPy arrays ``(N,)``; missing columns are None)."""

    t: np.ndarray
    x: np.ndarray
    force: np.ndarray
    x_dot: np.ndarray | None = None
    theta: np.ndarray | None = None
    theta_dot: np.ndarray | None = None
    source: str = ""

    def push(self, with_theta: bool = True):
        """``(t, x, force[, theta])`` for `jaxpole.sysid.identify_friction`."""
        if with_theta and self.theta is not None:
            return (self.t, self.x, self.force, self.theta)
        return (self.t, self.x, self.force)


def _read_table(path: str) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty file (no header line)") from None
        rows = [r for r in reader if r and any(c.strip() for c in r)]
    if not rows:
        raise ValueError(f"{path}: no data rows after the header")
    try:
        data = np.array([[float(c) for c in r] for r in rows], dtype=float)
    except ValueError as err:
        raise ValueError(f"{path}: non-numeric entry ({err})") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise ValueError(
            f"{path}: rows have a different number of fields than the header "
            f"({len(header)} columns: {header})"
        )
    return header, data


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
    with open(path, newline="") as fh:
        header = [h.strip() for h in next(csv.reader(fh), [])]
    if "PWM" in header or "Time" in header:
        return "complexpendulum"
    if "push" in header:
        return "pushes"
    return "trajectory"


def read_trajectory(path: str) -> Trajectory:
    """Read a trajectory CSV with all of ``t, x, x_dot, theta, theta_dot, force``."""
    header, data = _read_table(path)
    idx = _columns(path, header, TRAJECTORY_COLUMNS)
    cols = {c: data[:, i] for c, i in idx.items()}
    return Trajectory(source=path, **cols)


def read_pushes(path: str) -> list[Trajectory]:
    """Read a pushes CSV (``push`` column optional) into one `Trajectory` per push."""
    header, data = _read_table(path)
    optional = ("x_dot", "theta", "theta_dot", "push")
    idx = _columns(path, header, PUSH_REQUIRED, optional)
    if "push" in idx:
        ids = data[:, idx["push"]]
        order = list(dict.fromkeys(ids.tolist()))
    else:
        ids = np.zeros(len(data))
        order = [0.0]
    out = []
    for pid in order:
        sel = data[ids == pid]
        kw = {c: sel[:, i] for c, i in idx.items() if c != "push"}
        out.append(Trajectory(source=f"{path}#push={int(pid)}", **kw))
    return out


def read_rig_params(path: str) -> dict[str, float]:
    """The attributes of a complexpendulum ``params.xml`` as floats."""
    root = ET.parse(path).getroot()
    return {k: float(v) for k, v in root.attrib.items()}


def read_complexpendulum(path: str, *, params_xml: str | None = None,
                         gain: float | None = None,
                         offset: float | None = None) -> Trajectory:
    """Read a complexpendulum CSV (``Time, PWM, X, Xdot, Theta, Thetadot``).

    The force [N] is ``gain * PWM + offset`` (the rig's affine actuator map). Unless
    given, ``gain`` = M1 and ``offset`` = M0 are read from ``params_xml`` (default:
    ``params.xml`` beside the CSV).
    """
    header, data = _read_table(path)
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
    force = gain * col["PWM"] + offset
    return Trajectory(t=col["Time"], x=col["X"], force=force, x_dot=col["Xdot"],
                      theta=col["Theta"], theta_dot=col["Thetadot"], source=path)


def read_any(path: str) -> list[Trajectory]:
    """Read any supported file as a list of trajectories (pushes)."""
    fmt = detect_format(path)
    if fmt == "complexpendulum":
        return [read_complexpendulum(path)]
    return read_pushes(path)


def write_trajectory(path: str, t, x, x_dot, theta, theta_dot, force,
                     push=None) -> None:
    """Write a trajectory (or, with ``push`` ids, a pushes) CSV."""
    cols = [np.asarray(v, float) for v in (t, x, x_dot, theta, theta_dot, force)]
    names = list(TRAJECTORY_COLUMNS)
    if push is not None:
        cols.append(np.asarray(push, float))
        names.append("push")
    n = cols[0].shape[0]
    for name, c in zip(names, cols, strict=True):
        if c.shape != (n,):
            raise ValueError(f"{name} must have shape ({n},), got {c.shape}")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        for row in np.stack(cols, axis=1):
            w.writerow([repr(float(v)) if i < 6 else str(int(v))
                        for i, v in enumerate(row)])
