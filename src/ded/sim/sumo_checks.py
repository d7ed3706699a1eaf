"""What SUMO said about one run, and the checks that refuse a recording whose demand did not happen.

SUMO's warnings (``--error-log``) go into the recording's log; a flow SUMO dropped, a storm of
teleports, or an inserted vehicle count off the demand by more than `DEMAND_TOLERANCE` fails the
run with a `DedError` (``simulation.insertion_check: fail``, the default) or is logged as a warning
(``warn``, for the scenario versions made before these checks).
"""

from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from ded.errors import DedError
from ded.sim.sumo_inputs import Flow

__all__ = ["DEMAND_TOLERANCE", "SumoReport", "check_insertion", "read_sumo_report"]

log = logging.getLogger("ded.sim.simulator")

DEMAND_TOLERANCE = 0.05  # largest relative difference of the inserted vehicles from the demand
TELEPORT_STORM_SHARE = 0.01  # more teleports than this share of the inserted vehicles is a storm ...
TELEPORT_STORM_MIN = 5  # ... and than this count
DROPPED_FLOW = re.compile(r"ignoring '([^']+)'")
SHOWN_WARNINGS = 5


@dataclass
class SumoReport:
    """The counts of SUMO's statistic output and its warnings, for one run."""

    loaded: int | None
    inserted: int | None
    waiting: int | None
    teleports: int | None
    collisions: int | None
    emergency_braking: int | None
    warnings: list[str]


def _int(element: ET.Element | None, key: str) -> int | None:
    value = None if element is None else element.get(key)
    return None if value is None else int(float(value))


def read_sumo_report(statistics: Path, error_log: Path) -> SumoReport:
    """Read ``--statistic-output`` and ``--error-log`` (either may be missing: None, no warnings)."""
    try:
        root = ET.parse(statistics).getroot()
    except (OSError, ET.ParseError):
        root = ET.Element("statistics")
    vehicles, teleports, safety = root.find("vehicles"), root.find("teleports"), root.find("safety")
    try:
        lines = error_log.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    warnings = [line.strip() for line in lines if line.strip()]
    return SumoReport(
        loaded=_int(vehicles, "loaded"), inserted=_int(vehicles, "inserted"), waiting=_int(vehicles, "waiting"),
        teleports=_int(teleports, "total"), collisions=_int(safety, "collisions"),
        emergency_braking=_int(safety, "emergencyBraking"), warnings=warnings,
    )


def _log_warnings(report: SumoReport, name: str) -> None:
    if not report.warnings:
        return
    kinds = Counter(re.sub(r"'[^']*'|\d+(\.\d+)?", "_", w) for w in report.warnings)
    log.info("%s: SUMO wrote %d warning(s) of %d kind(s); the most common: %s", name, len(report.warnings),
             len(kinds), "; ".join(f"{count} x {kind}" for kind, count in kinds.most_common(SHOWN_WARNINGS)))
    for line in report.warnings:
        log.debug("%s: SUMO: %s", name, line)


def insertion_problems(report: SumoReport, flows: list[Flow]) -> list[str]:
    """Why this run's traffic is not its demand: dropped flows, a teleport storm, a count off the demand."""
    problems = []
    known = {flow.id for flow in flows}
    dropped = sorted({m.group(1) for w in report.warnings for m in DROPPED_FLOW.finditer(w)} & known)
    if dropped:
        problems.append(f"SUMO dropped {len(dropped)} of {len(flows)} flows ({', '.join(dropped[:6])}"
                        f"{', ...' if len(dropped) > 6 else ''})")
    expected = sum(flow.expected_vehicles() for flow in flows)
    inserted = report.inserted
    if inserted is None:
        problems.append("SUMO wrote no vehicle counts (its statistic output is missing)")
    elif expected > 0 and abs(inserted - expected) > DEMAND_TOLERANCE * expected:
        backlog = report.waiting or 0
        hint = ("; the road does not let that demand in: lower --demand, or run a copy of the scenario "
                "with simulation.insertion_check: warn" if backlog > 0 else "")
        problems.append(f"SUMO inserted {inserted:,} vehicles for a demand of {expected:,} "
                        f"({inserted / expected - 1:+.1%}, more than {DEMAND_TOLERANCE:.0%} off; "
                        f"{backlog:,} still waiting to enter{hint})")
    storm = max(TELEPORT_STORM_MIN, TELEPORT_STORM_SHARE * (inserted or 0))
    if report.teleports is not None and report.teleports > storm:
        problems.append(f"SUMO teleported {report.teleports:,} vehicles (a jam it could not resolve; "
                        f"more than {storm:g})")
    return problems


def check_insertion(report: SumoReport, flows: list[Flow], name: str, mode: str) -> None:
    """Log the run's counts and warnings; raise (``mode`` fail) or warn (warn) on an insertion problem."""
    log.info("%s: SUMO inserted %s of %s loaded vehicles (demand %d), teleports %s, collisions %s, "
             "emergency braking %s", name, report.inserted, report.loaded,
             sum(flow.expected_vehicles() for flow in flows), report.teleports, report.collisions,
             report.emergency_braking)
    _log_warnings(report, name)
    problems = insertion_problems(report, flows)
    if not problems:
        return
    message = f"{name}: the simulated traffic is not the scenario's demand: " + "; ".join(problems) + "."
    if mode == "fail":
        raise DedError(message + " Nothing was written.")
    log.warning("%s (kept: this scenario sets simulation.insertion_check: warn)", message)
