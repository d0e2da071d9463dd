"""A cavity with a known optimal depth policy (``ocean.analytic.rising_core_channel``): an
inflow core in the middle of the water column that rises with the sea bed. Holding 50 % of the
column rides the core at its speed U all the way, the fastest any depth-only vehicle can go, so
the optimum arrival time is the distance over U; the 50 % depth fraction follows it, and the
MDP, with lattice levels as fine as the model's, arrives within 10 % of it."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.app import report, run
from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    Mission,
    PlannerConfig,
    StartConfig,
    VehicleConfig,
)
from icenav.ocean.analytic import rising_core_channel
from icenav.ocean.cavity import Cavity
from icenav.ocean.files import save_dataset

START_X, END_X = 2500.0, 52000.0


@pytest.fixture(scope="module")
def channel(tmp_path_factory):
    ds = rising_core_channel(core_halfwidth_m=20.0)
    return ds, save_dataset(ds, tmp_path_factory.mktemp("core") / "core.nc")


def optimum_h(ds) -> float:
    return (END_X - START_X) / ds.attrs["core_speed_m_s"] / 3600.0


def test_the_flow_is_fastest_on_the_core_and_divergence_free(channel):
    ds, _ = channel
    flow = Cavity(ds).flow
    x = np.full(61, 30000.0)
    z = np.linspace(-420.0, -130.0, 61)
    u, _, w = flow.velocity(x, np.full(61, 2500.0), z, np.zeros(61))
    core = 0.5 * (ds.attrs["ceiling_m"] + ds.attrs["floor_start_m"]
                  + ds.attrs["floor_slope"] * 30000.0)
    assert z[np.argmax(u)] == pytest.approx(core, abs=10.0)
    # on the core a water parcel climbs with it: w / u = dm/dx = slope / 2 (to the linear
    # interpolation of a 20 m core between 10 m levels)
    assert (w / u)[np.argmax(u)] == pytest.approx(0.5 * ds.attrs["floor_slope"], rel=0.1)
    # the C-grid divergence of every full cell off the closed west face: (U_e − U_w)/dx +
    # (W_top − W_bottom)/dz, small against either term (the core is two levels thick)
    u_faces, w_faces = ds["U"].values[0][:, 2], ds["W"].values[0][:, 2]
    dudx = (u_faces[:-1, 2:] - u_faces[:-1, 1:-1]) / 1000.0
    dwdz = (w_faces[:-1, 1:-1] - w_faces[1:, 1:-1]) / 10.0
    full = ds["hFacC"].values[:, 2, 1:-1] == 1.0
    full = full[:-1] & full[1:]
    assert np.abs(dudx + dwdz)[full].max() < 0.06 * np.abs(dudx[full]).max()


def test_the_ideal_follower_the_oracle_and_the_mdp_arrive_close_to_the_optimum(channel,
                                                                               tmp_path):
    ds, path = channel
    mid = 0.5 * (ds.attrs["ceiling_m"] + ds.attrs["floor_start_m"]
                 + ds.attrs["floor_slope"] * START_X)
    mission = Mission(
        data=DataConfig(path=str(path)),
        planner=PlannerConfig(stride_xy_m=1000.0, stride_z_m=10.0),  # the model's levels
        vehicle=VehicleConfig(depth_rating_m=700.0),
        end_regions=(EndRegionConfig(name="east", box=(END_X, 60000.0, 0.0, 5000.0)),),
        start=StartConfig(position=(START_X, 2500.0, mid)),
        experiment=ExperimentConfig(rollouts=8, horizon_days=8.0, depth_fraction=0.5,
                                    policies=("depth_fraction", "mdp"), oracle=True,
                                    oracle_stride_z_m=5.0))
    out = tmp_path / "out"
    results = run(mission, out, progress=False).results
    best = optimum_h(ds)
    follower, mdp = results["policies"]["depth_fraction"], results["policies"]["mdp"]
    assert follower["reached_fraction"] == 1.0 and mdp["reached_fraction"] == 1.0
    assert best <= follower["median_time_h"] <= 1.06 * best
    assert best <= mdp["median_time_h"] <= 1.10 * best
    # the oracle finds the core to within its resolution (one 4-hour decision period in the
    # arrival time, 5 m levels in a 20 m core), and no policy beats it
    oracle = results["oracle"]
    assert oracle["reached_fraction"] == 1.0 and oracle["resolution"]["stride_z_m"] == 5.0
    assert best <= oracle["median_time_h"] <= follower["median_time_h"] + 4.0
    flown = oracle["flown"]  # the oracle's plan, flown in the simulator
    assert flown["reached_fraction"] == 1.0
    assert best <= flown["median_time_h"] <= oracle["median_time_h"] + 4.0
    for name in ("depth_fraction", "mdp"):
        regret = results["policies"][name]["regret"]
        assert regret["missed_fraction"] == 0.0 and regret["beats_oracle"] == 0
        assert regret["time_ratio_median"] == pytest.approx(
            results["policies"][name]["median_time_h"] / oracle["median_time_h"], rel=0.02)
    # the oracle is a cached stage, and `icenav report` draws the regret columns again
    table = (out / "table.txt").read_text()
    assert "T/oracle" in table and "Clairvoyant oracle" in table
    again = run(mission, out, progress=False).results["oracle"]
    assert again["from_cache"] and again["arrival_time_h"] == oracle["arrival_time_h"]
    (out / "table.txt").unlink()
    report(out)
    assert (out / "table.txt").read_text() == table
