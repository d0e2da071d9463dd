"""No reward for giving up: where the end region cannot be reached, the MDP keeps its vehicles
alive until they time out, whatever the decision period, because a lost vehicle is charged the
hotel cost of the rest of the horizon; the paper's plain penalty makes loss the optimum once
the hotel cost of the horizon exceeds it, and validation says so naming the keys."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from icenav.app import run
from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    Mission,
    PlannerConfig,
    StartConfig,
    VehicleConfig,
)
from icenav.mission import resolve
from icenav.ocean.analytic import make_dataset
from icenav.ocean.files import save_dataset
from icenav.planning.mdp import failure_value, incentive_problems

DAY = 86400.0


def one_way_channel(path):
    """A 40 km x 5 km x 100 m channel under ice (level 0 dry), 1 km cells: the top 50 m of
    water flow east at 5 cm/s, out of the channel's east end (lost); below, the water is still.
    An end region at the west end can never be reached."""
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0
    ds = make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                      times=np.arange(9) * 6 * 3600.0,
                      u=lambda x, y, z, t: np.where(z > -50.0, 0.05, 0.0) + 0 * x + 0 * y + 0 * t,
                      hfac_c=hfac, attrs={"icenav_cyclic": 1})
    return save_dataset(ds, path)


def mission(data, decision_period_s: float, **planner) -> Mission:
    return Mission(
        data=DataConfig(path=str(data)),
        planner=PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0,
                              decision_period_s=decision_period_s, **planner),
        vehicle=VehicleConfig(depth_rating_m=200.0),
        end_regions=(EndRegionConfig(name="west", box=(0.0, 4000.0, 0.0, 5000.0)),),
        start=StartConfig(position=(20500.0, 2500.0, -87.5)),
        experiment=ExperimentConfig(rollouts=8, horizon_days=30.0, policies=("mdp",)))


@pytest.mark.parametrize("decision_period_s", [3600.0, 6 * 3600.0, DAY, 5 * DAY])
def test_the_mdp_keeps_its_vehicles_alive_when_the_end_is_out_of_reach(tmp_path,
                                                                       decision_period_s):
    data = one_way_channel(tmp_path / "channel.nc")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = run(mission(data, decision_period_s), tmp_path / "out",
                      progress=False).results["policies"]["mdp"]
    # the default formulation has no perverse incentive to warn of
    assert not [w for w in caught if "worth" in str(w.message)]
    assert results["timeout_fraction"] == 1.0 and results["reached_fraction"] == 0.0


def test_the_plain_penalty_makes_loss_the_optimum_and_is_warned_of(tmp_path):
    """With 5-day decisions the hotel cost of the horizon, e_h / (1 − γ) = 0.3 W × 432 000 s
    × 0.01 / kJ / 0.002 = 648, is far more than the penalty of 100: the MDP rises into the
    outflow to be lost."""
    data = one_way_channel(tmp_path / "channel.nc")
    plain = mission(data, 5 * DAY, failure_pays_hotel=False)
    with pytest.warns(UserWarning, match=r"planner\.failure_penalty = -100 .*"
                      r"planner\.failure_pays_hotel = false.* = -648 .*"
                      r"vehicle\.hotel_power_w.*planner\.decision_period_s.*"
                      r"set planner\.failure_pays_hotel = true or a failure_penalty below -648"):
        resolve(plain)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        results = run(plain, tmp_path / "out", progress=False).results["policies"]["mdp"]
    assert results["grounded_fraction"] == 1.0


def test_the_failure_value_charges_the_hotel_cost_of_the_horizon():
    vehicle = VehicleConfig()  # 0.3 W hotel load
    # e_h = 0.3 W x 4 h x 0.01 / kJ = 0.0432 per decision; / (1 - 0.998) = 21.6
    assert failure_value(PlannerConfig(), vehicle) == pytest.approx(-121.6)
    assert failure_value(PlannerConfig(failure_pays_hotel=False), vehicle) == -100.0
    assert incentive_problems(PlannerConfig(), vehicle, {"zone": 100.0}) == []


@pytest.mark.parametrize(("reward", "fragment"), [
    (-150.0, r"end region 'zone': its reward -150 is worth no more than being lost \(-121.6\)"),
    (-50.0, r"end region 'zone': its reward -50 is worth less than surviving the horizon "
            r"\(-21.6, vehicle\.hotel_power_w = 0\.3 W"),
])
def test_an_end_region_worth_less_than_giving_up_is_named(reward, fragment):
    problems = incentive_problems(PlannerConfig(), VehicleConfig(), {"zone": reward})
    assert len(problems) == 1 and re.search(fragment, problems[0])
