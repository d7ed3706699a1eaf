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
import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ded.config import load_config
from ded.errors import DedError

SCENARIO_PACKAGE_DIR = ("configs", "scenarios")
V_CLASSES = {"car": ("passenger", 2), "truck": ("truck", 3)}  # ded name -> (SUMO vClass, NGSIM v_Class)
LANE_AUX, LANE_ONRAMP, LANE_OFFRAMP = 6, 7, 8
CAR_FOLLOW_MODELS = ("Krauss", "IDM")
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


@dataclass
class SimulationConfig:
    """SUMO run settings."""

    step_length_s: float = 0.1  # must be 0.1: one step per NGSIM frame
    action_step_s: float = 0.5  # drivers decide every action step (a reaction time); positions move every step
    warmup_s: float = 240.0  # simulated before the recording starts, so that the queue is in place
    teleport_after_s: float = 300.0  # sumo --time-to-teleport (-1: never); a teleport splits the track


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
    if s.simulation.warmup_s < 0 or s.simulation.action_step_s < s.simulation.step_length_s:
        problems.append("simulation needs warmup_s >= 0 and action_step_s >= step_length_s")
    if min(s.noise.longitudinal_m, s.noise.lateral_m, s.noise.white_longitudinal_m, s.noise.white_lateral_m) < 0 \
            or s.noise.correlation_s <= 0 or s.noise.lateral_correlation_s < 0:
        problems.append("noise needs standard deviations >= 0 and correlation_s > 0")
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


# ---------------------------------------------------------------------------------------------
# SUMO input files
# ---------------------------------------------------------------------------------------------


def write_sumo_inputs(s: ScenarioConfig, folder: Path, end_s: float, phase: float = 0.0) -> dict[str, Path]:
    """Write the plain network files, the routes and the FCD edge filter for one run into ``folder``
    (``phase``: of the demand's variation, radians)."""
    files = {
        "nodes": folder / "net.nod.xml",
        "edges": folder / "net.edg.xml",
        "connections": folder / "net.con.xml",
        "routes": folder / "routes.rou.xml",
        "fcd_edges": folder / "fcd-edges.txt",
        "net": folder / "net.net.xml",
        "additional": folder / "slowzone.add.xml",
    }
    nodes, edges, connections = _network_xml(s.network)
    files["nodes"].write_text(nodes)
    files["edges"].write_text(edges)
    files["connections"].write_text(connections)
    files["routes"].write_text(_routes_xml(s, end_s, phase))
    files["fcd_edges"].write_text("".join(f"edge:{e}\n" for e in SECTION_EDGES))
    files["additional"].write_text(_slow_zone_xml(s, end_s))
    return files


def _network_xml(n: NetworkConfig) -> tuple[str, str, str]:
    w, lanes, L = n.lane_width_m, n.main_lanes, n.section_length_m
    right = -lanes * w  # right border of the main lanes (the ramps' left border)
    taper = right - n.ramp_offset_m
    r1 = n.merge_m - n.onramp_parallel_m  # the on-ramp becomes parallel here
    o1 = n.diverge_m + n.offramp_parallel_m  # the off-ramp leaves the main road here
    dn, end = L + n.downstream_length_m, L + n.downstream_length_m + n.slow_zone_length_m
    node_list = [
        ("up", -n.upstream_length_m, 0.0), ("merge", n.merge_m, 0.0),
        ("diverge", n.diverge_m, 0.0), ("slow", dn, 0.0), ("end", end, 0.0),
        ("ramp_start", r1 - 150.0, taper - 60.0), ("ramp_par", r1, taper),
        ("off_par", o1, taper), ("off_end", o1 + 150.0, taper - 60.0),
    ]
    nodes = "<nodes>\n" + "".join(
        f'    <node id="{i}" x="{x:.2f}" y="{y:.2f}" type="priority"/>\n' for i, x, y in node_list
    ) + "</nodes>\n"
    entry, weave, exit_ = (v or n.speed_limit_mps for v in (n.entry_speed_mps, n.weave_speed_mps, n.exit_speed_mps))
    one = f'numLanes="1" width="{w:.2f}"'
    edge_list = [
        f'<edge id="a" from="up" to="merge" numLanes="{lanes}" speed="{entry:.2f}" width="{w:.2f}"/>',
        f'<edge id="b" from="merge" to="diverge" numLanes="{lanes + 1}" speed="{weave:.2f}" width="{w:.2f}"/>',
        f'<edge id="c" from="diverge" to="slow" numLanes="{lanes}" speed="{exit_:.2f}" width="{w:.2f}"/>',
        f'<edge id="slowzone" from="slow" to="end" numLanes="{lanes}" speed="{n.slow_zone_speed_mps:.2f}" width="{w:.2f}"/>',
        f'<edge id="ramp_in" from="ramp_start" to="ramp_par" {one} speed="{n.ramp_speed_limit_mps:.2f}"/>',
        f'<edge id="ramp" from="ramp_par" to="merge" {one} speed="{n.ramp_speed_limit_mps:.2f}" '
        f'shape="{r1:.2f},{taper:.2f} {n.merge_m:.2f},{right:.2f}"/>',
        f'<edge id="off" from="diverge" to="off_par" {one} speed="{n.ramp_speed_limit_mps:.2f}" '
        f'shape="{n.diverge_m:.2f},{right:.2f} {o1:.2f},{taper:.2f}"/>',
        f'<edge id="off_out" from="off_par" to="off_end" {one} speed="{n.ramp_speed_limit_mps:.2f}"/>',
    ]
    edges = "<edges>\n" + "".join(f"    {e}\n" for e in edge_list) + "</edges>\n"
    con = ['<connection from="ramp" to="b" fromLane="0" toLane="0"/>',
           '<connection from="b" to="off" fromLane="0" toLane="0"/>']
    con += [f'<connection from="a" to="b" fromLane="{i}" toLane="{i + 1}"/>' for i in range(lanes)]
    con += [f'<connection from="b" to="c" fromLane="{i + 1}" toLane="{i}"/>' for i in range(lanes)]
    for a, b in (("c", "slowzone"), ("ramp_in", "ramp"), ("off", "off_out")):
        width = 1 if a in ("ramp_in", "off") else lanes
        con += [f'<connection from="{a}" to="{b}" fromLane="{i}" toLane="{i}"/>' for i in range(width)]
    connections = "<connections>\n" + "".join(f"    {c}\n" for c in con) + "</connections>\n"
    return nodes, edges, connections


def _slow_zone_xml(s: ScenarioConfig, end_s: float) -> str:
    """A variable speed sign on the slow zone: slow, lifted for ``release_s`` at the end of each period."""
    n, start = s.network, s.simulation.warmup_s
    steps = [(0.0, n.slow_zone_speed_mps)]
    period, release = n.slow_zone_release_period_s, n.slow_zone_release_s
    if period > 0 and release > 0:
        k = 0
        while start + k * period < end_s:
            lift = start + (k + 1) * period - release
            steps += [(lift, n.speed_limit_mps), (lift + release, n.slow_zone_speed_mps)]
            k += 1
    lanes = " ".join(f"slowzone_{i}" for i in range(n.main_lanes))
    body = "".join(f'        <step time="{t:.1f}" speed="{v:.2f}"/>\n' for t, v in steps)
    return f'<additional>\n    <variableSpeedSign id="slowzone" lanes="{lanes}">\n{body}    </variableSpeedSign>\n</additional>\n'


def demand_slices(d: DemandConfig, end_s: float, phase: float) -> list[tuple[float, float, float | None]]:
    """(begin, end, factor) of the flows: one constant flow (factor None) without variation, else
    slices whose rate follows the slow sinusoid at each slice's middle."""
    if d.variation <= 0:
        return [(0.0, end_s, None)]
    slices, begin = [], 0.0
    while begin < end_s:
        end = min(begin + d.variation_slice_s, end_s)
        middle = 0.5 * (begin + end)
        slices.append((begin, end, 1.0 + d.variation * math.sin(2 * math.pi * middle / d.variation_period_s + phase)))
        begin = end
    return slices


def _routes_xml(s: ScenarioConfig, end_s: float, phase: float = 0.0) -> str:
    lc, sim = s.lane_change, s.simulation
    total = sum(t.probability for t in s.vehicle_types)
    lines = ["<routes>", '    <vTypeDistribution id="mix">']
    for t in s.vehicle_types:
        sf = t.speed_factor
        attributes = {
            "id": t.id, "probability": f"{t.probability / total:.6f}", "vClass": V_CLASSES[t.v_class][0],
            "length": f"{t.length_m:.3f}", "width": f"{t.width_m:.3f}", "minGap": f"{t.min_gap_m:.3f}",
            "maxSpeed": f"{t.max_speed_mps:.3f}", "accel": f"{t.accel_mps2:.3f}", "decel": f"{t.decel_mps2:.3f}",
            "emergencyDecel": f"{t.emergency_decel_mps2:.3f}", "sigma": f"{t.sigma:.3f}", "tau": f"{t.tau_s:.3f}",
            "speedFactor": f"normc({sf.mean:g},{sf.dev:g},{sf.min:g},{sf.max:g})",
            "carFollowModel": t.car_follow_model, "actionStepLength": f"{sim.action_step_s:g}",
            "laneChangeModel": lc.model, "latAlignment": lc.lat_alignment,
            "maxSpeedLat": f"{lc.max_speed_lat_mps:g}", "minGapLat": f"{lc.min_gap_lat_m:g}",
            "lcStrategic": f"{lc.strategic:g}", "lcCooperative": f"{lc.cooperative:g}",
            "lcSpeedGain": f"{lc.speed_gain:g}", "lcKeepRight": f"{lc.keep_right:g}",
        }
        if t.car_follow_model == "IDM":
            attributes["delta"] = f"{t.idm_delta:g}"
        if lc.model == "SL2015":
            attributes.update(lcSublane=f"{lc.sublane:g}", lcImpatience=f"{lc.impatience:g}",
                              lcAssertive=f"{lc.assertive:g}", lcLaneDiscipline=f"{lc.lane_discipline:g}")
        lines.append("        <vType " + " ".join(f"{k}={quoteattr(v)}" for k, v in attributes.items()) + "/>")
    lines.append("    </vTypeDistribution>")
    routes = {
        "main_through": "a b c slowzone", "main_exit": "a b off off_out",
        "ramp_through": "ramp_in ramp b c slowzone", "ramp_exit": "ramp_in ramp b off off_out",
    }
    lines += [f'    <route id="{r}" edges="{e}"/>' for r, e in routes.items()]
    d = s.demand
    flows = {
        "main_through": d.mainline_vph * (1 - d.offramp_share_mainline),
        "main_exit": d.mainline_vph * d.offramp_share_mainline,
        "ramp_through": d.onramp_vph * (1 - d.offramp_share_onramp),
        "ramp_exit": d.onramp_vph * d.offramp_share_onramp,
    }
    for route, vph in flows.items():
        if vph <= 0:
            continue
        depart_lane = "best" if route.endswith("exit") else "random"
        for index, (begin, end, factor) in enumerate(demand_slices(d, end_s, phase)):
            name = route if factor is None else f"{route}_{index}"
            lines.append(
                f'    <flow id="{name}" type="mix" route="{route}" begin="{begin:g}" end="{end:g}" '
                f'vehsPerHour="{vph * d.level * (1.0 if factor is None else factor):.3f}" '
                f'departLane="{depart_lane}" departSpeed="max" departPos="base"/>'
            )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"
