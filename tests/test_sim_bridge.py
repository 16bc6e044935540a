"""The simulated bridge's command line (``wamqp.service.sim_bridge``) without a network:
its ``[sim]`` overrides and the error a bad one gives."""

from __future__ import annotations

import pytest

from wamqp.config import default_config_path, load_config
from wamqp.exceptions import ConfigError
from wamqp.service.sim_bridge import apply_sim_overrides, build_parser, run_bridge

CFG = load_config(default_config_path())


def _args(*argv: str):
    return build_parser("wamqp sim", "test").parse_args(list(argv))


def test_overrides_set_the_sim_keys_and_leave_the_rest() -> None:
    cfg = apply_sim_overrides(CFG, _args("--actuator-lag", "0.03", "--noise", "1e-4",
                                         "--rate", "250", "--watchdog", "0.5"))
    assert (cfg.sim.actuator_lag_s, cfg.sim.joint_noise_rad, cfg.sim.rate_hz,
            cfg.sim.watchdog_s) == (0.03, 1e-4, 250.0, 0.5)
    assert cfg.controller == CFG.controller and cfg.grasp == CFG.grasp
    assert apply_sim_overrides(CFG, _args()) is CFG


@pytest.mark.parametrize(("flag", "value"), [("--noise", "-1e-3"), ("--actuator-lag", "nan"),
                                             ("--rate", "0"), ("--watchdog", "-1")])
def test_a_bad_override_names_the_flag(flag: str, value: str) -> None:
    with pytest.raises(ConfigError) as err:
        apply_sim_overrides(CFG, _args(f"{flag}={value}"))
    assert err.value.field == flag
    assert "sim." in err.value.message  # and the key it sets


def test_the_bridge_exits_2_with_the_flag_in_its_message(capsys: pytest.CaptureFixture[str]
                                                         ) -> None:
    """A bad override stops the bridge before it opens any session."""
    rc = run_bridge(["--noise=-1"], "wamqp sim", "test",
                    lambda cfg: None)  # type: ignore[arg-type,return-value]
    assert rc == 2
    assert "--noise" in capsys.readouterr().err
