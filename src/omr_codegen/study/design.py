"""The design: where in the parameter space each sample of a study lies.

:func:`unit_design` draws the points in the unit cube (``scipy.stats.qmc``: scrambled
Sobol or a Latin hypercube, reproducible from the seed); :func:`design` maps them
through each distribution's inverse CDF into the parameters' own units (a tie takes
its target's column); :func:`sample_parameters` turns one row into the plant FMU's
parameters and the sampled sensing options. Depends on :mod:`.spec` only.
"""

from __future__ import annotations

import warnings

import numpy as np

from omr_codegen.sensing import is_integer_key
from omr_codegen.study.spec import StudySpec, contact_point, wheel_of_distance

__all__ = ["unit_design", "design", "sample_parameters"]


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
    ``spec.recorded``, in the parameters' own units. The distributions are the design's
    dimensions (in the order of the file); a tie's column is its target's draw, at the
    same unit-cube coordinates."""
    u = unit_design(len(spec.distributions), spec.samples, spec.sampler, spec.seed)
    column = {d.name: j for j, d in enumerate(spec.distributions)}
    values = [d.values(u[:, j]) for j, d in enumerate(spec.distributions)]
    values += [t.follow(spec.distributions[column[t.target]]).values(u[:, column[t.target]]) for t in spec.ties]
    # a whole-number sensing option is recorded as the integer the run uses
    values = [np.rint(v) if is_integer_key(name) else v for name, v in zip(spec.recorded, values)]
    return np.column_stack(values) if values else u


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

