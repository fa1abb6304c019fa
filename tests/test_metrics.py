"""The paper's indices, against signals whose integrals and maxima are known by hand."""

from __future__ import annotations

import numpy as np
import pytest

from omr_codegen.metrics import indices

t = np.arange(0, 10.0 + 1e-9, 0.01)


def test_constant_errors():
    ix = indices(t, np.full_like(t, 0.1), np.full_like(t, -0.2), np.full_like(t, 0.05), "all", 0.0, 10.0)
    assert ix.IAE_xy == pytest.approx(0.3 * 10.0)
    assert ix.IAE_theta == pytest.approx(0.5)
    assert ix.MAE_xy == pytest.approx(0.2) and ix.MAE_theta == pytest.approx(0.05)


def test_ramp_and_window():
    """e_x = t: int_2^6 t dt = 16; the max in the window is 6, not 10."""
    zero = np.zeros_like(t)
    ix = indices(t, t, zero, -t, "w", 2.0, 6.0)
    assert ix.IAE_xy == pytest.approx(16.0, rel=1e-12)
    assert ix.IAE_theta == pytest.approx(16.0, rel=1e-12)
    assert ix.MAE_xy == pytest.approx(6.0) and ix.MAE_theta == pytest.approx(6.0)


def test_absolute_values_of_a_sine():
    """int_0^{2 pi} |sin| = 4; a signed integral would give 0."""
    tt = np.linspace(0, 2 * np.pi, 20001)
    ix = indices(tt, np.sin(tt), np.zeros_like(tt), np.sin(tt), "all", 0.0, 2 * np.pi)
    assert ix.IAE_xy == pytest.approx(4.0, rel=1e-6)
    assert ix.MAE_xy == pytest.approx(1.0, rel=1e-6)


def test_mae_xy_is_the_larger_channel_not_the_norm():
    ix = indices(t, np.full_like(t, 0.3), np.full_like(t, 0.4), np.zeros_like(t), "all", 0.0, 10.0)
    assert ix.MAE_xy == pytest.approx(0.4)


def test_empty_window_is_an_error():
    with pytest.raises(ValueError):
        indices(t, t, t, t, "none", 20.0, 30.0)
