"""A counted ``wamqp bench soak``: correctness under goal churn, not timing.

Daemon + 1 kHz real-time bridge (kinematic plant) as processes on a free loopback port,
40 churn actions (goals, cancels and bad goals) ≈ 0.5 s apart, then the bridge is
stopped: the run is counted in actions, so what is asserted does not depend on the
machine's speed. Asserted: nothing crashed (both exit 0),
no non-finite command or status field, every bad goal refused with its error, every
accepted goal ended in a terminal state that status reports by id, daemon memory
growth under 50 MB. Latency and lost commands are printed, not asserted (a shared
2-core machine decides those; docs/hardening.md has the 10-minute figures).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import pytest

from wamqp.benchmarks import soak
from wamqp.config import default_config_path

pytestmark = pytest.mark.timeout(400)

log = logging.getLogger(__name__)


ACTIONS = 40


def test_soak_of_counted_churn(tmp_path: Path) -> None:
    # seconds is the bridge's outer guard only: the churn ends after ACTIONS actions
    r = soak.run(str(default_config_path()), seconds=600.0, rate_hz=1000.0,
                 plant="kinematic", controller="default", window_s=10.0, goal_period_s=0.5,
                 workdir=tmp_path, actions=ACTIONS)
    log.info("soak of %d actions:\n%s", ACTIONS, soak._report(r))
    (tmp_path / "soak.json").write_text(json.dumps(r, indent=2))
    assert r["daemon_alive_at_end"] and r["daemon_exit_code"] == 0, r
    assert r["invalid_commands"] == 0 and r["nonfinite_status"] == 0, r
    sent = r["goals_sent"]
    assert sum(sent.values()) == ACTIONS, sent
    # every well-formed goal sent was accepted (none refused, none unanswered)
    assert r["goals_accepted"] == sent.get("object", 0) + sent.get("joints", 0) > 0, sent
    assert r["bad_goals_refused"] >= 1 and not r["bad_goals_accepted"], r
    assert not r["refused_unexpectedly"] and r["no_answer"] == 0, r
    assert not r["goals_not_terminal"], r["goals_not_terminal"]
    assert sum(r["goal_outcomes"].values()) == r["goals_accepted"], r["goal_outcomes"]
    assert r["statuses_polled"] >= 1
    assert r["rss_growth_mb"] < 50.0, r
    assert r["states"] > 0 and r["answered"] > 0, r  # it ran, it answered
    assert all(math.isfinite(w["latency_p99_ms"]) for w in r["windows"] if w["answered"]), \
        r["windows"]
    assert r["correct"], r
