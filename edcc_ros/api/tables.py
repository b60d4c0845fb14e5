"""The summary table the tools print under a ``metrics.json`` (pure)."""

from __future__ import annotations

from typing import Any

from edcc_ros.api.plotting import format_value

#: (metrics.json key, column heading) of :func:`table`.
COLUMNS = (('max_position_m', 'max x [m]'), ('min_energy_j', 'min E [J]'),
           ('energy_at_first_exit_j', 'E exit [J]'), ('exited_after_first_contact', 'exits'),
           ('peak_passivation_force_n', 'peak f_d [N]'), ('passivation_samples', 'f_d smp'),
           ('symmetry_index', 'asym'), ('diverged', 'diverged'))


def table(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    """One row per scenario and method of ``metrics`` (``metrics.json``'s ``scenarios``)."""
    head = ['scenario', 'method'] + [label for _, label in COLUMNS]
    rows = [head]
    for scen, by_method in metrics.items():
        for method, m in by_method.items():
            rows.append([scen, method] + [format_value(m.get(key)) for key, _ in COLUMNS])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return '\n'.join('  '.join(cell.ljust(w) for cell, w in zip(r, widths)) for r in rows)
