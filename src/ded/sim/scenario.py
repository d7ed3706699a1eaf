"""The simulator's scenario: a typed, versioned config and the SUMO network and demand files it implies.

Geometry (SUMO coordinates, metres): traffic drives along +x; the section runs from x = 0 to
``section_length_m``; the left (median) road edge is y = 0 and lanes lie at negative y, so NGSIM's
``Local_X`` is ``-y`` and ``Local_Y`` is ``x``. NGSIM US-101 lane numbers: 1 (median) .. 5 main
lanes, 6 the auxiliary lane between the on-ramp merge and the off-ramp diverge, 7 the on-ramp,
8 the off-ramp. Downstream of the section a slow zone (the congestion US-101 has further on at
7:50 am) makes a queue that spills back through the section.
"""

from __future__ import annotations

import importlib.resources
from dataclasses import dataclass, field
from pathlib import Path

from ded.config import load_config
from ded.errors import DedError

SCENARIO_PACKAGE_DIR = ("configs", "scenarios")
V_CLASSES = {"car": ("passenger", 2), "truck": ("truck", 3)}  # ded name -> (SUMO vClass, NGSIM v_Class)
LANE_AUX, LANE_ONRAMP, LANE_OFFRAMP = 6, 7, 8
CAR_FOLLOW_MODELS = ("Krauss", "IDM")
ROUTE_ORDERS = ("departure", "route")
INSERTION_CHECKS = ("fail", "warn")
SECTION_EDGES = ("a", "b", "c", "ramp", "off")  # edges whose vehicles are recorded (then cut to 0 <= x <= L)


@dataclass
class SpeedFactorConfig:
    """Each driver's desired speed is the limit times a draw from a truncated normal."""

    mean: float = 1.0
    dev: float = 0.15
    min: float = 0.6
    max: float = 1.4


@dataclass
class VehicleTypeConfig:
    """One vehicle type of the mix (Krauss car-following parameters)."""

    id: str = "car"
    probability: float = 1.0  # share of the mix (normalised over the types)
    v_class: str = "car"  # car | truck
    length_m: float = 4.8
    width_m: float = 1.9
    accel_mps2: float = 2.6
    decel_mps2: float = 4.5
    emergency_decel_mps2: float = 9.0
    sigma: float = 0.3  # Krauss driver imperfection, 0..1
    tau_s: float = 1.4  # desired time headway
    car_follow_model: str = "Krauss"  # Krauss | IDM (SUMO's names)
    idm_delta: float = 4.0  # IDM only: the acceleration exponent
    min_gap_m: float = 2.0  # standstill gap
    max_speed_mps: float = 45.0
    speed_factor: SpeedFactorConfig = field(default_factory=SpeedFactorConfig)


@dataclass
class LaneChangeConfig:
    """SUMO's sub-lane lane-change model (SL2015): lateral motion is continuous."""

    model: str = "SL2015"
    lateral_resolution_m: float = 1.2  # sumo --lateral-resolution
    strategic: float = 1.0  # lcStrategic
    cooperative: float = 1.0  # lcCooperative
    speed_gain: float = 6.0  # lcSpeedGain
    keep_right: float = 0.1  # lcKeepRight
    sublane: float = 3.0  # lcSublane: eagerness to keep the lateral alignment
    impatience: float = 0.7  # lcImpatience
    lane_discipline: float = 1.0  # lcLaneDiscipline: reluctance to drive across a lane boundary
    assertive: float = 1.2  # lcAssertive (> 1 accepts smaller gaps)
    max_speed_lat_mps: float = 1.0  # maxSpeedLat
    min_gap_lat_m: float = 1.0  # minGapLat
    lat_alignment: str = "center"  # latAlignment


@dataclass
class NetworkConfig:
    """Road geometry in metres; x is measured from the start of the recorded section."""

    lane_width_m: float = 3.6
    main_lanes: int = 5
    section_length_m: float = 640.0
    upstream_length_m: float = 150.0  # entry road before the section (traffic settles there)
    downstream_length_m: float = 100.0  # road between the section end and the slow zone
    speed_limit_mps: float = 29.0
    merge_m: float = 183.0  # the on-ramp joins: the auxiliary lane starts here
    diverge_m: float = 400.0  # the auxiliary lane leaves as the off-ramp here
    onramp_parallel_m: float = 120.0  # on-ramp length running beside the main lanes (lane 7)
    offramp_parallel_m: float = 60.0  # off-ramp length beside the main lanes (lane 8)
    ramp_offset_m: float = 2.0  # the ramps' lateral taper beside the main lanes
    ramp_speed_limit_mps: float = 22.0
    # speed limits that rise along the section (0: speed_limit_mps), as traffic leaves a queue upstream:
    entry_speed_mps: float = 0.0  # up to the merge
    weave_speed_mps: float = 0.0  # from the merge to the diverge
    exit_speed_mps: float = 0.0  # from the diverge to the slow zone
    slow_zone_length_m: float = 150.0
    slow_zone_speed_mps: float = 13.5  # downstream congestion; = speed_limit_mps for none
    slow_zone_release_period_s: float = 0.0  # > 0: every period the slow zone lifts for a while
    slow_zone_release_s: float = 0.0  # how long it lifts (at the end of each period after warm-up)


@dataclass
class DemandConfig:
    """Vehicles per hour entering at the upstream end and on the on-ramp, and how they vary in time.

    The rates are multiplied by ``level`` (``ded simulate --demand``) and, when ``variation`` > 0, by
    ``1 + variation * sin(2 pi t / variation_period_s + phase)`` in slices of ``variation_slice_s``,
    the phase drawn from the recording's seed (so that recordings of one seed range differ).
    """

    mainline_vph: float = 10000.0
    onramp_vph: float = 500.0
    offramp_share_mainline: float = 0.03  # share of mainline vehicles that take the off-ramp
    offramp_share_onramp: float = 0.10
    level: float = 1.0
    variation: float = 0.0  # relative amplitude of the demand's slow variation (0: constant)
    variation_period_s: float = 600.0
    variation_slice_s: float = 60.0
    # each slice inserts the whole vehicles its demand owes, the fraction carried to the next slice;
    # false: a rate per slice (version 2's), which SUMO rounds up in every slice (+20 % on a 50 vph flow)
    whole_vehicles: bool = True


@dataclass
class SimulationConfig:
    """SUMO run settings."""

    step_length_s: float = 0.1  # must be 0.1: one step per NGSIM frame
    action_step_s: float = 0.5  # drivers decide every action step (a reaction time); positions move every step
    warmup_s: float = 240.0  # simulated before the recording starts, so that the queue is in place
    teleport_after_s: float = 300.0  # sumo --time-to-teleport (-1: never); a teleport splits the track
    # the route file's order of flows: departure (sorted by begin) | route (version 2's, with which
    # SUMO silently dropped most flows; kept only to reproduce version 2)
    route_order: str = "departure"
    # a dropped flow, a teleport storm or an inserted count off the demand: fail (a DedError) | warn
    # (logged; for the versions made before the check, whose recordings it would refuse)
    insertion_check: str = "fail"


@dataclass
class NoiseConfig:
    """Position noise of NGSIM's size, independent per vehicle: Gaussian-smoothed white noise plus,
    optionally, a white (per-frame) part and sparse jitter, NGSIM's video-tracking errors."""

    enabled: bool = True
    longitudinal_m: float = 0.3  # standard deviation on Local_Y
    lateral_m: float = 0.2  # standard deviation on Local_X
    correlation_s: float = 0.5  # standard deviation of the Gaussian smoothing kernel
    lateral_correlation_s: float = 0.0  # the lateral part's kernel (0: correlation_s)
    white_longitudinal_m: float = 0.0  # standard deviation of the per-frame part on Local_Y
    white_lateral_m: float = 0.0  # on Local_X
    # NGSIM's tracking errors are sparse and heavy-tailed: on a share of the frames, an extra
    # Gaussian error of these sizes (0: none)
    jitter_share: float = 0.0
    jitter_longitudinal_m: float = 0.0
    jitter_lateral_m: float = 0.0
    # a second, fast smoothed error along the road (0: none): NGSIM's acceleration has most of its power
    # at 0.5-1.5 Hz, which a slow error (correlation_s) cannot give without far too large a CV error
    fast_longitudinal_m: float = 0.0
    fast_correlation_s: float = 0.25


@dataclass
class LaneKeepingConfig:
    """Drivers' slow, smooth wander around the lane centre, which SUMO (centre alignment) does not
    model: a per-vehicle Gaussian-smoothed offset (autocorrelation exp(-lag^2 / (4 corr^2))) added to
    the lateral position in the main lanes after lanes are assigned, full at the lane centre and
    fading to 0 at the lane lines, so that it never changes a Lane_ID and lane changes stay smooth."""

    wander_m: float = 0.0  # standard deviation (0: none)
    wander_correlation_s: float = 2.0  # standard deviation of the Gaussian smoothing kernel


@dataclass
class OutputConfig:
    """How the NGSIM columns that are not positions are filled."""

    base_time_ms: int = 1_500_000_000_000  # Global_Time of frame 0 of recording 0 (epoch ms)
    recording_spacing_ms: int = 86_400_000  # recording i starts i days later
    first_frame: int = 1
    global_origin_ft: list[float] = field(default_factory=lambda: [6451000.0, 1873000.0])
    heading_deg: float = -47.8  # travel direction, counter-clockwise from +Global_X


@dataclass
class ScenarioConfig:
    """A named, versioned simulator scenario; the defaults are those of ``us101-like`` version 1."""

    name: str = "unnamed"
    version: int = 1
    description: str = ""
    seed: int = 0  # mixed with the seed given to simulate()
    network: NetworkConfig = field(default_factory=NetworkConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    vehicle_types: list[VehicleTypeConfig] = field(default_factory=lambda: [VehicleTypeConfig()])
    lane_change: LaneChangeConfig = field(default_factory=LaneChangeConfig)
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    lane_keeping: LaneKeepingConfig = field(default_factory=LaneKeepingConfig)
    # the wander and the noise never make two footprints overlap that SUMO kept apart (ded.sim.positions);
    # false: added without regard to the neighbours, as versions 1 and 2 did
    keep_footprints_apart: bool = True
    output: OutputConfig = field(default_factory=OutputConfig)


def shipped_scenarios() -> list[str]:
    """Names of the scenarios that ship inside the package."""
    folder = importlib.resources.files("ded").joinpath(*SCENARIO_PACKAGE_DIR)
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


def scenario_path(name_or_path: str | Path) -> Path:
    """The YAML file of a shipped scenario name, or the given path when it is a file."""
    path = Path(name_or_path)
    if path.is_file():
        return path
    shipped = importlib.resources.files("ded").joinpath(*SCENARIO_PACKAGE_DIR, f"{name_or_path}.yaml")
    if shipped.is_file():
        return Path(str(shipped))
    raise DedError(
        f"unknown scenario {str(name_or_path)!r}: it is neither a YAML file nor a shipped scenario "
        f"(shipped: {', '.join(shipped_scenarios()) or 'none'})."
    )


def load_scenario(name_or_path: str | Path) -> ScenarioConfig:
    """The typed scenario of a shipped name (``us101-like``) or a YAML path; unknown keys are errors."""
    path = scenario_path(name_or_path)
    scenario = load_config(ScenarioConfig, path)
    _validate(scenario, path)
    return scenario


def _validate(s: ScenarioConfig, path: Path) -> None:
    net, problems = s.network, []
    if abs(s.simulation.step_length_s - 0.1) > 1e-12:
        problems.append("simulation.step_length_s must be 0.1 (one SUMO step per 10 Hz NGSIM frame)")
    if not 0 < net.merge_m < net.diverge_m < net.section_length_m:
        problems.append("network needs 0 < merge_m < diverge_m < section_length_m")
    if net.merge_m - net.onramp_parallel_m < 0 or net.diverge_m + net.offramp_parallel_m > net.section_length_m:
        problems.append("the ramps' parallel parts must lie inside the section")
    if net.slow_zone_release_period_s < 0 or not 0 <= net.slow_zone_release_s <= net.slow_zone_release_period_s:
        problems.append("network needs 0 <= slow_zone_release_s <= slow_zone_release_period_s")
    if net.main_lanes < 1 or net.lane_width_m <= 0:
        problems.append("network needs main_lanes >= 1 and lane_width_m > 0")
    if min(net.upstream_length_m, net.downstream_length_m, net.slow_zone_length_m) <= 0:
        problems.append("upstream, downstream and slow-zone lengths must be > 0")
    if s.lane_change.model != "SL2015" or s.lane_change.lateral_resolution_m <= 0:
        problems.append("lane_change needs model SL2015 and lateral_resolution_m > 0 (continuous lateral motion)")
    if not s.vehicle_types or any(t.probability <= 0 for t in s.vehicle_types):
        problems.append("vehicle_types must be non-empty, each with probability > 0")
    if len({t.id for t in s.vehicle_types}) != len(s.vehicle_types):
        problems.append("vehicle type ids must be unique")
    bad_class = sorted({t.v_class for t in s.vehicle_types} - set(V_CLASSES))
    if bad_class:
        problems.append(f"unknown v_class {bad_class} (use {', '.join(V_CLASSES)})")
    if s.demand.mainline_vph < 0 or s.demand.onramp_vph < 0 or s.demand.mainline_vph + s.demand.onramp_vph <= 0:
        problems.append("demand must be >= 0 and not all zero")
    if not s.demand.level > 0 or not 0 <= s.demand.variation < 1:
        problems.append("demand needs level > 0 and 0 <= variation < 1")
    if s.demand.variation_period_s <= 0 or s.demand.variation_slice_s <= 0:
        problems.append("demand needs variation_period_s > 0 and variation_slice_s > 0")
    bad_model = sorted({t.car_follow_model for t in s.vehicle_types} - set(CAR_FOLLOW_MODELS))
    if bad_model:
        problems.append(f"unknown car_follow_model {bad_model} (use {', '.join(CAR_FOLLOW_MODELS)})")
    for share in (s.demand.offramp_share_mainline, s.demand.offramp_share_onramp):
        if not 0 <= share <= 1:
            problems.append("off-ramp shares must lie in [0, 1]")
    if s.simulation.route_order not in ROUTE_ORDERS or s.simulation.insertion_check not in INSERTION_CHECKS:
        problems.append(f"simulation needs route_order in {ROUTE_ORDERS} and insertion_check in {INSERTION_CHECKS}")
    if s.simulation.warmup_s < 0 or s.simulation.action_step_s < s.simulation.step_length_s:
        problems.append("simulation needs warmup_s >= 0 and action_step_s >= step_length_s")
    if min(s.noise.longitudinal_m, s.noise.lateral_m, s.noise.white_longitudinal_m, s.noise.white_lateral_m) < 0 \
            or s.noise.correlation_s <= 0 or s.noise.lateral_correlation_s < 0 \
            or s.noise.fast_longitudinal_m < 0 or s.noise.fast_correlation_s <= 0:
        problems.append("noise needs standard deviations >= 0 and correlation_s, fast_correlation_s > 0")
    if s.lane_keeping.wander_m < 0 or s.lane_keeping.wander_correlation_s <= 0:
        problems.append("lane_keeping needs wander_m >= 0 and wander_correlation_s > 0")
    if not 0 <= s.noise.jitter_share <= 1 or min(s.noise.jitter_longitudinal_m, s.noise.jitter_lateral_m) < 0:
        problems.append("noise needs 0 <= jitter_share <= 1 and jitter sizes >= 0")
    if min(net.entry_speed_mps, net.weave_speed_mps, net.exit_speed_mps) < 0:
        problems.append("network needs entry, weave and exit speeds >= 0 (0: the speed limit)")
    if len(s.output.global_origin_ft) != 2:
        problems.append("output.global_origin_ft must be [x, y]")
    if problems:
        raise DedError(f"{path}: invalid scenario {s.name!r}: " + "; ".join(problems) + ".")
