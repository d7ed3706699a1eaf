"""The paired verdicts of one bench table (docs/verdicts.md): every pair of its rows, the sign-flip
test's p-values adjusted by Holm over the table's pairs, the ranking line and the matrix."""

from __future__ import annotations

from ded.evaluation.paired import (
    DEFAULT_RULE,
    VehicleErrors,
    VerdictRule,
    paired_ranks,
    verdict_matrix,
)


def _errors(record: dict) -> VehicleErrors | None:
    payload = record["result"].get("per_vehicle")
    return None if payload is None else VehicleErrors.from_json(payload, record["label"])


class PairedVerdicts:
    """The paired verdicts at 5 s between the rows of one table that carry per-vehicle errors (every
    row scored on the same targets), with the bench's resamples and seed: the sign-flip test's
    p-values adjusted by Holm over the table's pairs (docs/verdicts.md)."""

    def __init__(self, records: list[dict], n_boot: int, seed: int = 0, rule: VerdictRule = DEFAULT_RULE) -> None:
        self.rows = {r["label"]: e for r in records if (e := _errors(r)) is not None}
        self.rule = rule
        self.verdicts = verdict_matrix(self.rows, n_boot=n_boot, seed=seed, rule=rule)
        self.ranks = paired_ranks(self.rows, self.verdicts)
        self.best = min(self.rows, key=lambda name: self.rows[name].rmse[-1]) if self.rows else None

    def against(self, label: str, other: str | None) -> str:
        """``label - other`` at 5 s with its paired interval and adjusted p; ``-`` for the row itself or
        without errors."""
        if other is None or label == other or (label, other) not in self.verdicts:
            return "-"
        return self.verdicts[label, other].cell()

    def undecided(self) -> str | None:
        """Why this table's rows cannot be ranked at all ("too few vehicles" / "too few blocks"), or None."""
        first = next(iter(self.verdicts.values()), None)
        return None if first is None else first.undecided

    def method(self) -> str:
        first = next(iter(self.verdicts.values()), None)
        if first is None:
            return ""
        units = (f"the {first.n_vehicles} test vehicles" if self.rule.block_s is None else
                 f"{first.n_units} time blocks of {self.rule.block_s:g} s ({first.n_vehicles} test vehicles)")
        return (f"paired sign-flip test over {units}, level {self.rule.alpha:g}, p adjusted by Holm over this "
                f"table's {len(self.verdicts) // 2} pair(s); `too few vehicles` below {self.rule.min_vehicles}")

    def ranking_line(self) -> str:
        if len(self.rows) < 2:
            return ""
        reason = self.undecided()
        if reason is not None:
            first = next(iter(self.verdicts.values()))
            return (f"Ranking at 5 s, here: none, {reason} ({first.n_vehicles} test vehicles in {first.n_units} "
                    f"unit(s); the minimum is {self.rule.min_vehicles} vehicles, see docs/verdicts.md): no row is "
                    "ranked above another by this table, whatever the differences in its columns.")
        ordered = sorted(self.rows, key=lambda name: (self.ranks[name], self.rows[name].rmse[-1]))
        return ("Ranking at 5 s, here (" + self.method() + ": a row ranks below another only where the test "
                "says so; rank = 1 + the rows clearly below it, so rows that share a rank are not separated, and no "
                "tie is chained): " + ", ".join(f"{name} ({self.ranks[name]})" for name in ordered) + ".")

    def matrix(self) -> list[str]:
        """The table of every pair's verdict at 5 s: `<` the row is below the column, `>` above, `=` tied."""
        if len(self.rows) < 3 or self.undecided() is not None:
            return []
        names = sorted(self.rows, key=lambda name: self.rows[name].rmse[-1])
        symbol = {-1: "<", 0: "=", 1: ">"}
        lines = ["Paired verdicts at 5 s (row against column: `<` lower, `>` higher, `=` tied; " + self.method()
                 + "):", "", "| | " + " | ".join(names) + " |", "| --- |" + " :---: |" * len(names)]
        for row in names:
            cells = [" " if row == col else symbol[int(self.verdicts[row, col].verdict[-1])] for col in names]
            lines.append(f"| {row} | " + " | ".join(cells) + " |")
        return [*lines, ""]
