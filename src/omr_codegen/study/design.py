"""The design: where in the parameter space each sample of a study lies.

:func:`unit_design` draws the points in the unit cube (``scipy.stats.qmc``: scrambled
Sobol or a Latin hypercube, reproducible from the seed); :func:`design` maps them
through each distribution's inverse CDF into the parameters' own units (a tie takes
its target's column; the parameters of ``[uncertainty] identified`` are drawn jointly,
:func:`identified_draws`); :func:`sample_parameters` turns one row into the plant FMU's
parameters and the sampled sensing options. Depends on :mod:`.spec` only.
"""

from __future__ import annotations

import warnings

import numpy as np

from omr_codegen.sensing import is_integer_key
from omr_codegen.study.spec import StudySpec, contact_point, wheel_of_distance

__all__ = ["unit_design", "design", "designed", "identified_draws", "sample_parameters", "MAX_REDRAWS"]

#: How many times one sample's identified draw is redrawn before the study is refused.
MAX_REDRAWS = 1000


def unit_design(dimensions: int, samples: int, sampler: str, seed: int) -> np.ndarray:
    """``samples`` points in the unit cube ``[0, 1)^dimensions``: scrambled Sobol
    (its first ``samples`` points; balanced at powers of 2) or a Latin hypercube,
    reproducible from ``seed``."""
    from scipy.stats import qmc

    if dimensions == 0:
        return np.zeros((samples, 0))
    if sampler == "sobol":
        engine = qmc.Sobol(dimensions, scramble=True, rng=np.random.default_rng(seed))
        with warnings.catch_warnings():  # "balance properties ... require n = 2^m": said in the docs
            warnings.simplefilter("ignore", UserWarning)
            return engine.random(samples)
    return qmc.LatinHypercube(dimensions, rng=np.random.default_rng(seed)).random(samples)


def design(spec: StudySpec) -> np.ndarray:
    """The study's samples: one row per sample, one column per name of
    ``spec.recorded``, in the parameters' own units (:func:`designed`'s first part)."""
    return designed(spec)[0]


def designed(spec: StudySpec) -> tuple[np.ndarray, list[tuple[int, list[str]]]]:
    """The study's samples and the identified draws that were redrawn.

    The distributions are the design's first dimensions (in the order of the file); a
    tie's column is its target's draw, at the same unit-cube coordinates; the
    parameters of ``[uncertainty] identified`` take the design's last dimensions,
    jointly (:func:`identified_draws`). Returns ``(values, redrawn)``: ``values`` one
    row per sample, one column per name of ``spec.recorded``; ``redrawn`` each sample
    whose identified draw was not physical and was drawn again, with the parameters
    that were not."""
    k = len(spec.identified_names)
    u = unit_design(len(spec.distributions) + k, spec.samples, spec.sampler, spec.seed)
    column = {d.name: j for j, d in enumerate(spec.distributions)}
    values = [d.values(u[:, j]) for j, d in enumerate(spec.distributions)]
    values += [t.follow(spec.distributions[column[t.target]]).values(u[:, column[t.target]]) for t in spec.ties]
    redrawn: list[tuple[int, list[str]]] = []
    if k:
        block, redrawn = identified_draws(spec, u[:, len(spec.distributions):])
        values += list(block.T)
    # a whole-number sensing option is recorded as the integer the run uses
    values = [np.rint(v) if is_integer_key(name) else v for name, v in zip(spec.recorded, values)]
    return (np.column_stack(values) if values else u), redrawn


def identified_draws(spec: StudySpec, u: np.ndarray) -> tuple[np.ndarray, list[tuple[int, list[str]]]]:
    """The identified parameters (``spec.identified_names``) at the unit-cube points
    ``u`` (samples x k): through the standard normal's inverse CDF, then
    ``mean + L z`` with ``L L^T`` the identified covariance, a multivariate normal
    (:meth:`~omr_codegen.identified.IdentifiedUncertainty.draw`). A draw with a value
    the plant FMU refuses (a mass or resistance <= 0: not physical) is replaced by one
    from standard normals seeded by the study's seed and the sample's number, the
    first that is physical (deterministic). Returns ``(values, redrawn)``; raises
    :class:`ConfigError` when :data:`MAX_REDRAWS` draws of one sample all fail."""
    from scipy.stats import norm

    from omr_codegen.errors import ConfigError
    from omr_codegen.study.spec import plant_parameter_ranges

    found = spec.identified
    names = spec.identified_names
    ranges = plant_parameter_ranges(spec.robot)
    z = norm.ppf(np.clip(u, 1e-12, 1 - 1e-12))
    x = found.draw(z)

    def refused(row: np.ndarray) -> list[str]:
        return [n for n, v in zip(names, row) if not (np.isfinite(v) and v > 0 and ranges[n].holds(float(v)))]

    redrawn = []
    for i in range(len(x)):
        bad = refused(x[i])
        if not bad:
            continue
        redrawn.append((i, bad))
        rng = np.random.default_rng([spec.seed, i])
        for _ in range(MAX_REDRAWS):
            x[i] = found.draw(rng.standard_normal(len(names)))[0]
            if not refused(x[i]):
                break
        else:
            raise ConfigError("uncertainty.identified", found.where, f"a covariance whose draws are physical: "
                              f"{MAX_REDRAWS} draws for sample {i} all had {', '.join(bad)} <= 0 or beyond the "
                              "plant FMU's range", spec.where)
    return x, redrawn


def sample_parameters(spec: StudySpec, values: np.ndarray) -> dict[str, float]:
    """The plant FMU's parameters (and the ``sensing.*`` values) for one row of
    :func:`design`: a ``wheel<i>_distance`` sets ``wheel<i>_x`` and ``wheel<i>_y``
    (:func:`contact_point`)."""
    params = dict(spec.plant_base)
    for name, v in zip(spec.recorded, values):
        wheel = wheel_of_distance(name)
        if wheel is None:
            params[name] = float(v)
        else:
            params[f"wheel{wheel}_x"], params[f"wheel{wheel}_y"] = contact_point(spec.plant_base, wheel, float(v))
    return params

