"""``locirl eval``: a controller over the evaluation families, per family and per scenario."""
from __future__ import annotations

from dataclasses import dataclass

from .families import families
from .runner import ControllerFactory, run_direct
from .scenario import Scenario


@dataclass
class FamilyResult:
    family: str
    runs: list[dict]

    @property
    def row(self) -> dict:
        n = len(self.runs)
        seps = [r["min_separation"] for r in self.runs if r["min_separation"] is not None]
        clr = [r["min_clearance"] for r in self.runs if r["min_clearance"] is not None]
        return {
            "family": self.family,
            "scenarios": n,
            "success_rate": sum(r["success"] for r in self.runs) / n,
            "collisions": sum(r["collisions"] for r in self.runs),
            "min_separation": min(seps) if seps else None,
            "min_clearance": min(clr) if clr else None,
            "efficiency": sum(r["efficiency"] for r in self.runs) / n,
        }


def evaluate(make_controller: ControllerFactory, controller_name: str,
             fams: dict[str, list[Scenario]] | None = None, seed: int = 0) -> list[FamilyResult]:
    """Run every scenario of every family once (seeded) and collect the summaries."""
    fams = fams if fams is not None else families()
    return [FamilyResult(name, [run_direct(s, make_controller, controller_name, seed=seed, record=False).summary
                                for s in scens])
            for name, scens in fams.items() if scens]  # `--random 0` asks for no random family


def format_table(results: list[FamilyResult], controller: str) -> str:
    """Markdown table, one row per family."""
    head = f"| family ({controller}) | n | success | collisions | least separation m | least clearance m | efficiency |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for fr in results:
        r = fr.row
        fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
        lines.append(f"| {r['family']} | {r['scenarios']} | {100 * r['success_rate']:.0f}% | {r['collisions']} "
                     f"| {fmt(r['min_separation'])} | {fmt(r['min_clearance'])} | {r['efficiency']:.3f} |")
    return "\n".join(lines)
