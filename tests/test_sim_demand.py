"""The simulator inserts its whole demand: every lane and ramp carries traffic in every minute, the
ramps' volumes are the demand's, and a run whose traffic is not its demand fails with a message; its
recorded footprints (wander and noise included) do not overlap."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

pytest.importorskip("sumo", reason="the simulator needs eclipse-sumo (pip install 'ded[sim]')")

from ded.cli import main  # noqa: E402
from ded.data.classic_txt import NGSIM_COLUMNS  # noqa: E402
from ded.errors import DedError  # noqa: E402
from ded.sim.scenario import LANE_OFFRAMP, LANE_ONRAMP, load_scenario, scenario_path  # noqa: E402
from ded.sim.simulator import simulate  # noqa: E402
from ded.sim.sumo_checks import SumoReport, insertion_problems  # noqa: E402
from ded.sim.sumo_inputs import _routes_xml, demand_flows, demand_slices  # noqa: E402

MINUTES = 15
SEED = 21


def _scenario(tmp: Path, name: str, whole_vehicles: bool = True, **simulation) -> Path:
    config = OmegaConf.load(scenario_path("us101-like"))
    config.name = name
    config.demand.whole_vehicles = whole_vehicles
    for key, value in simulation.items():
        config.simulation[key] = value
    path = tmp / f"{name}.yaml"
    OmegaConf.save(config, path)
    return path


@pytest.fixture(scope="module")
def fixed() -> Path:
    """The default scenario (version 3), which sorts its routes, checks its insertion and keeps footprints apart."""
    scenario = load_scenario("us101-like")
    assert (scenario.simulation.route_order, scenario.simulation.insertion_check, scenario.demand.whole_vehicles,
            scenario.keep_footprints_apart) == ("departure", "fail", True, True)
    return scenario_path("us101-like")


@pytest.fixture(scope="module")
def fifteen_minutes(tmp_path_factory, fixed) -> pd.DataFrame:
    """One 15-minute recording with the scenario's noise, shared by the tests of this file (about 50 s
    on an idle 2-core machine, SUMO most of it)."""
    (path,) = simulate(tmp_path_factory.mktemp("sim-15"), scenario=str(fixed), minutes=MINUTES, seed=SEED)
    return pd.read_csv(path, sep=r"\s+", header=None, names=NGSIM_COLUMNS,
                       usecols=["Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width", "Lane_ID"])


def test_the_route_file_is_sorted_by_departure(fixed):
    scenario = load_scenario(fixed)
    flows = demand_flows(scenario, 1140.0)
    begins = [flow.begin_s for flow in flows]
    assert begins == sorted(begins) and len({flow.route for flow in flows}) == 4
    xml = _routes_xml(scenario, 1140.0)
    written = [float(part.split('"')[1]) for part in xml.split(' begin=')[1:]]
    assert written == begins


@pytest.mark.slow
def test_every_lane_and_ramp_carries_traffic_every_minute(fifteen_minutes):
    minute = (fifteen_minutes["Frame_ID"].to_numpy() - 1) // 600
    rows = pd.crosstab(minute, fifteen_minutes["Lane_ID"].to_numpy())
    assert list(rows.columns) == list(range(1, 9)) and list(rows.index) == list(range(MINUTES))
    assert (rows.to_numpy() > 0).all(), f"rows per minute and lane:\n{rows}"


def _demand_vehicles(fixed: Path, routes: tuple[str, ...]) -> float:
    """Vehicles the routes' flows send during the recorded window (the variation's phase of seed SEED)."""
    from ded.sim.simulator import recording_seeds

    scenario = load_scenario(fixed)
    sumo_seed, _ = recording_seeds(scenario.seed, SEED, 1)[0]
    phase = float(np.random.default_rng(sumo_seed).uniform(0.0, 2 * np.pi))
    start = scenario.simulation.warmup_s
    window = (start, start + MINUTES * 60)
    return sum(flow.vph / 3600 * max(0.0, min(flow.end_s, window[1]) - max(flow.begin_s, window[0]))
               for flow in demand_flows(scenario, window[1], phase) if flow.route in routes)


@pytest.mark.slow
def test_ramp_volumes_match_the_demand(fifteen_minutes, fixed):
    for lane, routes in ((LANE_ONRAMP, ("ramp_through", "ramp_exit")), (LANE_OFFRAMP, ("main_exit", "ramp_exit"))):
        vehicles = fifteen_minutes.loc[fifteen_minutes["Lane_ID"] == lane, "Vehicle_ID"].nunique()
        expected = _demand_vehicles(fixed, routes)
        assert abs(vehicles / expected - 1) <= 0.10, f"lane {lane}: {vehicles} vehicles for a demand of {expected:.0f}"


def test_a_dropped_flow_fails_the_run(tmp_path, capsys):
    """Version 2's route order drops flows: with the check set to fail, `ded simulate` exits 2."""
    # SUMO reads 200 s of departures ahead: the drops begin with a run longer than that
    bad = _scenario(tmp_path, "unsorted", route_order="route", insertion_check="fail")
    assert main(["simulate", "--out", str(tmp_path / "out"), "--scenario", str(bad), "--minutes", "0.2"]) == 2
    error = capsys.readouterr().err
    assert "ded simulate: error:" in error and "SUMO dropped" in error and re.search(r"main_exit_\d", error)
    assert len(error.strip().splitlines()) == 1
    assert not list((tmp_path / "out").glob("*.txt"))


def test_a_demand_the_road_cannot_take_fails_the_run(tmp_path):
    config = OmegaConf.load(_scenario(tmp_path, "jam", route_order="departure", insertion_check="fail",
                                      warmup_s=60.0))
    config.demand.mainline_vph = 20000.0  # far above five lanes' capacity: vehicles queue outside the network
    path = tmp_path / "jam.yaml"
    OmegaConf.save(config, path)
    with pytest.raises(DedError, match=r"SUMO inserted [\d,]+ vehicles for a demand of .* lower --demand"):
        simulate(tmp_path / "out", scenario=str(path), minutes=0.2)


def test_insertion_problems_name_each_cause():
    flows = demand_flows(load_scenario("us101-like"), 600.0)
    demand = sum(flow.expected_vehicles() for flow in flows)
    fine = SumoReport(loaded=demand, inserted=demand, waiting=0, teleports=0, collisions=0,
                      emergency_braking=0, warnings=[])
    assert insertion_problems(fine, flows) == []
    assert insertion_problems(SumoReport(**{**fine.__dict__, "inserted": round(0.96 * demand)}), flows) == []
    short = insertion_problems(SumoReport(**{**fine.__dict__, "inserted": round(0.9 * demand)}), flows)
    assert len(short) == 1 and "more than 5% off" in short[0]
    storm = insertion_problems(SumoReport(**{**fine.__dict__, "teleports": demand // 20}), flows)
    assert len(storm) == 1 and "teleported" in storm[0]
    warning = f"Warning: Route file should be sorted by departure time, ignoring '{flows[-1].id}'!"
    dropped = insertion_problems(SumoReport(**{**fine.__dict__, "warnings": [warning]}), flows)
    assert len(dropped) == 1 and flows[-1].id in dropped[0]
    assert insertion_problems(SumoReport(**{**fine.__dict__, "inserted": None}), flows)


def test_slices_insert_the_whole_vehicles_they_owe(fixed):
    """A 50 vph flow in one-minute slices owes 0.83 vehicles a slice: SUMO's rate per slice would round
    every slice up (60 vph); whole vehicles carry the fraction and add up to the demand."""
    scenario = load_scenario(fixed)
    scenario.demand.variation = 0.1
    flows = [flow for flow in demand_flows(scenario, 3600.0) if flow.route == "ramp_exit"]
    d = scenario.demand
    owed = sum(d.onramp_vph * d.offramp_share_onramp * factor * (end - begin) / 3600.0
               for begin, end, factor in demand_slices(d, 3600.0, 0.0))
    assert all(flow.number in (1, 2) for flow in flows) and len(flows) < 60  # slices owing 0 are left out
    assert abs(sum(flow.expected_vehicles() for flow in flows) - owed) <= 1.0
    assert 'number="' in _routes_xml(scenario, 3600.0)
    scenario.demand.whole_vehicles = False  # version 2's rate per slice
    rounded_up = sum(flow.expected_vehicles() for flow in demand_flows(scenario, 3600.0) if flow.route == "ramp_exit")
    assert rounded_up == 60 and owed < 52


@pytest.mark.slow
def test_recorded_footprints_stay_apart(fifteen_minutes):
    """With the wander and the noise, at most 0.1 % of agents meet another's box within 5 s (real head
    file: none; versions 1-2 with their noise: about 2 %)."""
    from ded.sim.footprints import overlapping_agents

    columns = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "v_Length", "v_Width")
    hits, agents = overlapping_agents(*(fifteen_minutes[c].to_numpy() for c in columns))
    assert agents > 100_000
    assert hits <= 1e-3 * agents, f"{hits} of {agents} agents overlap within 5 s"
