"""ipi_mav.validate: the one place values are checked (messages name the value and the rule)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ipi_mav.errors import ConfigError
from ipi_mav.validate import finite, finite_tuple, in_range, nonnegative, positive, probability


def test_finite_accepts_reals_and_returns_floats() -> None:
    assert finite("x", 1.5) == 1.5
    out = finite("x", 2)
    assert out == 2.0 and type(out) is float
    assert type(finite("x", np.float32(0.5))) is float


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, True, "1", None, 1j])
def test_finite_refuses_and_names_the_value(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"^speed_m_s must be a finite number \(in m/s\)"):
        finite("speed_m_s", bad, "m/s")


def test_bounds_give_the_rule_and_the_unit() -> None:
    with pytest.raises(ConfigError, match=r"^dt_s must be > 0 s \(finite\), got 0\.0$"):
        positive("dt_s", 0.0, "s")
    with pytest.raises(ConfigError, match=r"^td_s must be >= 0 \(finite\), got -1\.0$"):
        nonnegative("td_s", -1.0)
    with pytest.raises(ConfigError, match=r"temperature_c=80\.0 is out of range: use -2\.\.40"):
        in_range("temperature_c", 80.0, -2.0, 40.0, "°C")
    with pytest.raises(ConfigError, match="p="):
        probability("p", 1.5)
    assert positive("a", 3) == 3.0 and nonnegative("b", 0) == 0.0 and probability("p", 1) == 1.0


def test_finite_tuple() -> None:
    assert finite_tuple("v", (1, 2.5, 3), 3, "m") == (1.0, 2.5, 3.0)
    with pytest.raises(ConfigError, match=r"v must be a tuple of 3 finite numbers"):
        finite_tuple("v", (1.0, 2.0), 3)
    with pytest.raises(ConfigError, match=r"v must be a tuple of 3"):
        finite_tuple("v", [1.0, 2.0, 3.0], 3)  # a list is not a frozen config's value
    with pytest.raises(ConfigError, match=r"^v\[1\] must be a finite number"):
        finite_tuple("v", (0.0, math.nan, 0.0), 3)
