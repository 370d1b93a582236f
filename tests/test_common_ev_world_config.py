"""EV world config: paper defaults, and bad values rejected with the field named."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from common.ev_world.config import BatteryConfig, DriverConfig, DriverKind, EVWorldConfig, PriceConfig, RewardConfig


def test_paper_defaults():
    c = EVWorldConfig()
    assert (c.reward.lambda_p, c.reward.lambda_a, c.reward.lambda_g) == (9.0, 1.0, 100.0)
    assert (c.reward.kappa_ta, c.reward.kappa_ra) == (36.0, 16.0)
    assert (c.battery.capacity_mwh, c.battery.eta_c, c.battery.eta_d) == (0.03, 0.98, 0.98)
    assert (c.battery.a_min, c.battery.a_max) == (-0.2, 1.0)
    assert [k.beta1_range for k in c.drivers.kinds] == [(0.85, 0.95), (0.85, 0.9), (0.9, 0.95)]
    assert [k.trip_hours_range for k in c.drivers.kinds] == [(1, 4), (1, 2), (2, 4)]
    assert c.drivers.kind_ratio == (3, 1, 1) and c.drivers.beta2_clip == (6, 12)
    assert c.prices.history_hours == 48 and c.prices.n_test_days == 100 and c.fleet.num_evs == 30


@pytest.mark.parametrize(
    ("factory", "field"),
    [
        (lambda: BatteryConfig(eta_c=1.2), "eta_c"),
        (lambda: BatteryConfig(capacity_mwh=0), "capacity_mwh"),
        (lambda: BatteryConfig(a_min=0.1), "a_min"),
        (lambda: RewardConfig(lambda_g=-1), "lambda_g"),
        (lambda: PriceConfig(history_hours=0), "history_hours"),
        (lambda: PriceConfig(source="nowhere"), "source"),
        (lambda: EVWorldConfig.model_validate({"battery": {"eta_d": "x"}}), "battery.eta_d"),
        (lambda: EVWorldConfig.model_validate({"fleet": {"num_evs": 0}}), "fleet.num_evs"),
        (lambda: BatteryConfig(typo_field=1), "typo_field"),
    ],
)
def test_bad_value_names_the_field(factory, field):
    with pytest.raises(ValidationError) as e:
        factory()
    assert field in str(e.value)


def test_cross_field_checks_name_the_field():
    with pytest.raises(ValidationError, match="beta1_range"):
        DriverKind(beta1_range=(0.9, 0.8), trip_hours_range=(1, 2))
    with pytest.raises(ValidationError, match="kind_ratio"):
        DriverConfig(kind_ratio=(1, 1))
    with pytest.raises(ValidationError, match="beta2_clip"):
        DriverConfig(beta2_clip=(-1.0, 1.0))


def test_config_is_frozen():
    c = EVWorldConfig()
    with pytest.raises(ValidationError):
        c.reward.lambda_p = 3.0  # type: ignore[misc]
