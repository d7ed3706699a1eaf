"""The SUMO input files a scenario implies: the plain network, the routes (demand slices) and the
slow zone downstream, in SUMO's coordinates (see ``ded.sim.scenario``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from ded.sim.scenario import (
    SECTION_EDGES,
    V_CLASSES,
    DemandConfig,
    NetworkConfig,
    ScenarioConfig,
)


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


@dataclass(frozen=True)
class Flow:
    """One flow of the route file: ``vph`` vehicles per hour on ``route`` from ``begin_s`` to ``end_s``,
    or, where ``number`` is given, exactly that many vehicles spaced evenly over that time."""

    id: str
    route: str
    begin_s: float
    end_s: float
    vph: float
    depart_lane: str
    number: int | None = None

    def expected_vehicles(self) -> int:
        """How many vehicles SUMO inserts for it: ``number``, or one every 3600 / vph s from ``begin_s``
        while < ``end_s`` (so a short flow of a small rate rounds up: 1 vehicle for 0.2 owed)."""
        if self.number is not None:
            return self.number
        return max(0, math.ceil(round((self.end_s - self.begin_s) * self.vph / 3600.0, 9)))

    def xml(self) -> str:
        amount = f'vehsPerHour="{self.vph:.3f}"' if self.number is None else f'number="{self.number}"'
        return (f'    <flow id="{self.id}" type="mix" route="{self.route}" begin="{self.begin_s:g}" '
                f'end="{self.end_s:g}" {amount} departLane="{self.depart_lane}" '
                'departSpeed="max" departPos="base"/>')


ROUTES = {
    "main_through": "a b c slowzone", "main_exit": "a b off off_out",
    "ramp_through": "ramp_in ramp b c slowzone", "ramp_exit": "ramp_in ramp b off off_out",
}


def demand_flows(s: ScenarioConfig, end_s: float, phase: float = 0.0) -> list[Flow]:
    """The flows of one run in the order the route file lists them.

    SUMO reads a route file incrementally and silently drops a flow whose begin has passed when it
    is read, so by default (``simulation.route_order: departure``) the flows are sorted by their
    begin; with ``demand.whole_vehicles`` each slice of a varying demand gets the whole vehicles it
    owes (the fractions carried to the next), since a rate per slice rounds every slice up; ``route`` is version 2's order (every slice of one route, then the next route's), which
    dropped every route but the first from all slices but the last, kept to reproduce it."""
    d = s.demand
    rates = {
        "main_through": d.mainline_vph * (1 - d.offramp_share_mainline),
        "main_exit": d.mainline_vph * d.offramp_share_mainline,
        "ramp_through": d.onramp_vph * (1 - d.offramp_share_onramp),
        "ramp_exit": d.onramp_vph * d.offramp_share_onramp,
    }
    flows = []
    for route, vph in rates.items():
        if vph <= 0:
            continue
        depart_lane = "best" if route.endswith("exit") else "random"
        owed = 0.0  # vehicles owed by the slices so far (a fraction carries over to the next slice)
        for index, (begin, end, factor) in enumerate(demand_slices(d, end_s, phase)):
            name = route if factor is None else f"{route}_{index}"
            rate = vph * d.level * (1.0 if factor is None else factor)
            number = None
            if factor is not None and d.whole_vehicles:
                number = round(owed + rate * (end - begin) / 3600.0) - round(owed)
                owed += rate * (end - begin) / 3600.0
                if number == 0:
                    continue  # SUMO refuses a flow of 0 vehicles
            flows.append(Flow(name, route, begin, end, rate, depart_lane, number))
    if s.simulation.route_order == "departure":
        flows.sort(key=lambda flow: flow.begin_s)  # stable: one slice keeps the routes' order
    return flows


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
    lines += [f'    <route id="{r}" edges="{e}"/>' for r, e in ROUTES.items()]
    lines += [flow.xml() for flow in demand_flows(s, end_s, phase)]
    lines.append("</routes>")
    return "\n".join(lines) + "\n"
