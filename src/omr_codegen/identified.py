"""The identified robot's uncertainty, machine-readable (issue 21, item 6): the
``identified.json`` sidecar that ``omr-codegen identify --out DIR`` writes beside
``robot.toml``, and that a study file names (``[uncertainty] identified = FILE``) to
draw its robots from.

The file holds the nine shared physical parameters (:meth:`RobotSpec.shared_names`
order) as estimated, their 9 x 9 covariance ``covariance_physical`` (the Gauss-Newton
covariance of the fit mapped through the map back to physical parameters, zero rows
and columns for the parameters held), which were held and why, and the identified
robot file itself (``robot_toml``, the same text as ``robot.toml``), with the log's and the nominal robot's
digests. :func:`sidecar_text` writes it; :func:`load_identified` reads and checks it
into an :class:`IdentifiedUncertainty`, whose :meth:`~IdentifiedUncertainty.draw`
maps standard-normal coordinates to parameter values (mean plus the covariance's
square root times them).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.spec import RobotSpec

__all__ = ["FORMAT", "SIDECAR", "sidecar_text", "IdentifiedUncertainty", "load_identified"]

#: The sidecar's file name beside ``robot.toml``.
SIDECAR = "identified.json"

#: What its ``format`` key says, and the version this module reads.
FORMAT = "omr-codegen identified robot"
VERSION = 1

#: Largest sidecar read, bytes.
MAX_BYTES = 1 << 20


def sidecar_text(result: Any) -> str:
    """The sidecar of ``result`` (an :class:`omr_codegen.identify.Identification`) as
    JSON text: deterministic (the same fit, the same bytes), a newline at the end."""
    from omr_codegen import __version__

    names = list(RobotSpec.shared_names())
    cov = np.asarray(result.covariance_physical, dtype=float)
    held = set(result.held)
    for i, k in enumerate(names):  # held parameters carry no uncertainty of this fit
        if k in held:
            cov[i, :] = 0.0
            cov[:, i] = 0.0
    cov = (cov + cov.T) / 2
    robot_toml = result.robot_toml()
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "generator": f"omr-codegen {__version__}",
        "log_sha256": result.log_sha256,
        "nominal_sha256": result.nominal.digest(),
        "robot_sha256": _robot_of(robot_toml, SIDECAR, "robot_toml", "").digest(),
        "names": names,
        "estimates": {k: float(result.values[k]) for k in names},
        "estimated": [k for k in names if k not in held],
        "held": {k: result.held[k] for k in names if k in held},
        "covariance_physical": [[float(v) for v in row] for row in cov],
        "robot_toml": robot_toml,
    }
    return json.dumps(doc, indent=1, allow_nan=False) + "\n"


@dataclass(frozen=True)
class IdentifiedUncertainty:
    """A checked sidecar: ``values`` the nine parameters' estimates (by name);
    ``names`` those estimated (their variance > 0), in :meth:`RobotSpec.shared_names`
    order; ``mean`` and ``covariance`` theirs (k and k x k); ``robot`` the identified
    robot; ``where`` the file, ``sha256`` its digest."""

    values: dict[str, float]
    names: tuple[str, ...]
    mean: np.ndarray = field(repr=False)
    covariance: np.ndarray = field(repr=False)
    robot: RobotSpec
    where: str
    sha256: str

    def root(self) -> np.ndarray:
        """A square root ``L`` of the covariance (``L L^T = covariance``), from its
        eigendecomposition (a Gauss-Newton covariance can be singular to rounding,
        where Cholesky fails), columns in a fixed order."""
        w, V = np.linalg.eigh(self.covariance)
        return V * np.sqrt(np.clip(w, 0.0, None))

    def draw(self, z: np.ndarray) -> np.ndarray:
        """Parameter values (n x k) at standard-normal coordinates ``z`` (n x k):
        ``mean + L z`` (:meth:`root`), a multivariate normal when ``z`` is."""
        return self.mean + np.atleast_2d(z) @ self.root().T

    def as_dict(self) -> dict[str, Any]:
        """What shapes a study's draws, as plain data (its digest's input)."""
        return {"sha256": self.sha256, "names": list(self.names), "mean": [float(v) for v in self.mean],
                "covariance": [[float(v) for v in row] for row in self.covariance], "values": self.values}


def load_identified(path: str | Path, key: str = "uncertainty.identified", where: str = "") -> IdentifiedUncertainty:
    """Read and check the sidecar at ``path``; ``key`` and ``where`` (the file that names
    it) go into the error line. Raises :class:`ConfigError` for a file that is not this
    format, estimates that are not positive and finite, a covariance that is not 9 x 9,
    symmetric, positive semi-definite and zero for the held parameters, or no parameter
    estimated."""
    from omr_codegen.spec import read_input_text

    p = Path(path)
    try:
        text = read_input_text(p, key, "identified.json file")
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.value, exc.expected, where or exc.where) from None
    bad = lambda what: ConfigError(key, str(p), what, where)  # noqa: E731
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError):
        raise bad("a JSON file (identify --out DIR writes DIR/identified.json)") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or doc.get("version") != VERSION:
        raise bad(f"a sidecar of format {FORMAT!r} version {VERSION} (identify --out DIR writes DIR/{SIDECAR})")
    names = list(RobotSpec.shared_names())
    if doc.get("names") != names:
        raise bad(f"names {names} in this order")
    estimates = doc.get("estimates")
    if not isinstance(estimates, dict) or set(estimates) != set(names) or not all(
            isinstance(estimates[k], (int, float)) and not isinstance(estimates[k], bool)
            and math.isfinite(estimates[k]) and estimates[k] > 0 for k in names):
        raise bad("estimates of the nine parameters, each finite and > 0")
    raw = doc.get("covariance_physical")
    try:
        cov = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        cov = np.zeros(0)
    if cov.shape != (9, 9) or not np.all(np.isfinite(cov)):
        raise bad("covariance_physical: a 9 x 9 matrix of finite numbers")
    scale = float(np.abs(cov).max()) or 1.0
    if not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-12 * scale):
        raise bad("covariance_physical: a symmetric matrix")
    held = doc.get("held", {})
    if not isinstance(held, dict):
        raise bad("held: a table of parameter -> why")
    for i, k in enumerate(names):
        if k in held and np.any(cov[i] != 0):
            raise bad(f"covariance_physical: zero in the row and column of {k}, which was held")
    variance = np.diag(cov)
    drawn = [i for i in range(9) if variance[i] > 0]
    if not drawn:
        raise bad("covariance_physical: a variance > 0 for at least one parameter (all nine were held)")
    sub = cov[np.ix_(drawn, drawn)]
    sd = np.sqrt(np.diag(sub))
    eig = np.linalg.eigvalsh(sub / np.outer(sd, sd))  # the correlations': scale-free (units differ by 1e9)
    if np.any(np.diag(cov) < 0) or eig.min() < -1e-9:
        raise bad(f"covariance_physical: positive semi-definite (its correlation matrix has the eigenvalue "
                  f"{eig.min():.3g})")
    robot = _robot_of(doc.get("robot_toml"), str(p), key, where)
    values = {k: float(estimates[k]) for k in names}
    return IdentifiedUncertainty(values=values, names=tuple(names[i] for i in drawn),
                                 mean=np.array([values[names[i]] for i in drawn]), covariance=sub, robot=robot,
                                 where=str(p), sha256=hashlib.sha256(text.encode()).hexdigest())


def _robot_of(text: Any, source: str, key: str, where: str) -> RobotSpec:
    """The identified robot from the sidecar's ``robot_toml`` (the robot file
    ``identify`` wrote beside it, whole), validated as any robot file is."""
    import tomllib
    from decimal import Decimal

    if not isinstance(text, str):
        raise ConfigError(key, source, "robot_toml: the identified robot file's text", where)
    try:
        table = tomllib.loads(text, parse_float=Decimal)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(key, source, f"robot_toml: a robot file ({exc})", where) from None
    try:
        return RobotSpec.from_table(table, f"{source} robot_toml")
    except ConfigError as exc:
        raise ConfigError(key, source, f"robot_toml: a valid robot file ({exc.line()})", where) from None
