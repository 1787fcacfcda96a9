import numpy as np
import pytest

from conductor.control.message_age import age_caps, message_ages_ms, set_age_ms
from conductor.core.contracts import AgentKind, FeatureMessage


def _msg(agent: int, t: float) -> FeatureMessage:
    kind = AgentKind.RSU if agent == 0 else AgentKind.CAV
    return FeatureMessage(agent, kind, t, np.eye(4), b"")


def test_ages_are_how_long_before_the_anchor_each_cav_sensed():
    msgs = [_msg(0, 10.0), _msg(3, 9.93), _msg(5, 10.02)]
    ages = message_ages_ms(msgs)
    # 70 ms older; one that sensed after the anchor adds nothing
    np.testing.assert_allclose(ages, [70.0, 0.0], atol=1e-9)
    assert message_ages_ms(msgs[:1]).shape == (0,)
    assert set_age_ms(ages, [1, 0]) == pytest.approx(70.0)
    assert set_age_ms(ages, []) == 0.0


def test_caps_keep_the_oldest_affordable_and_thin_to_the_limit():
    ages = np.array([90.0, 10.0, 40.0, 10.0, 60.0, 20.0, 300.0])
    # 300 ms is beyond any deadline of 130 ms; the rest are distinct: 10, 20, 40, 60, 90
    assert age_caps(ages, 130.0, 8) == (10.0, 20.0, 40.0, 60.0, 90.0)
    caps = age_caps(ages, 130.0, 3)
    assert len(caps) == 3 and caps[0] == 10.0 and caps[-1] == 90.0
    assert age_caps(ages, 130.0, 1) == (90.0,)  # one limit: every affordable CAV
    assert age_caps(ages, 50.0, 8) == (10.0, 20.0, 40.0)
    assert age_caps(ages, 5.0, 8) == (0.0,)  # nobody affordable: K_cav = 0 only
    # synchronised (or no) CAVs: the one unrestricted order
    assert age_caps(np.zeros(4), 130.0, 4) == (float("inf"),)
    assert age_caps(np.zeros(0), 130.0, 4) == (float("inf"),)
    with pytest.raises(ValueError):
        age_caps(ages, 130.0, 0)
