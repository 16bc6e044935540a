"""wamqp.planner.detours: the route syntax of the scene-design tool."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.exceptions import ConfigError
from wamqp.planner.detours import parse_route


def test_a_route_is_a_name_and_box_translations_in_metres() -> None:
    name, legs = parse_route("back, up: -0.05,0,0; -0.05,0,0.05")
    assert name == "back, up"
    np.testing.assert_array_equal(legs[0], [-0.05, 0.0, 0.0])
    np.testing.assert_array_equal(legs[1], [-0.05, 0.0, 0.05])


@pytest.mark.parametrize("text", ["no colon", "x: 1,2", "x: a,b,c", ": 0,0,0", "x: 0,0,nan"])
def test_a_malformed_route_is_an_error_naming_the_option(text: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_route(text)
    assert err.value.field == "--route"
