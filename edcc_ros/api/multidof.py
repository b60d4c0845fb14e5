"""N-DOF runs as records and figures: from the graph's streams (a bag, or the live runner) or
from :func:`~edcc_ros.core.multidof_scenarios.simulate_nd` (no rclpy).

:func:`nd_trajectory` aligns ``joint_states``, ``environment/effort`` and ``passivation/state``
of an N-joint graph (docs/interfaces.md, "N joints") by stamp into the
:class:`~edcc_ros.core.multidof_scenarios.NdTrajectory` the offline loop returns, so that
:func:`edcc_ros.analysis.multidof.nd_metrics` and the figures below serve both. What the
streams do not carry: the plant's true position (``true_x`` is the sampled ``x``) and the
saturation count (the device's diagnostics have it).

Figures (``reproduce_multidof`` and ``analyze_bag`` both draw them): :func:`path_figure`
(the tool's path coloured by |F_d|), :func:`energy_figure` (E over time) and
:func:`passivation_figure` (F_d along the normal and tangential).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from edcc_ros.analysis.multidof import tangent_projector
from edcc_ros.api.plotting import COLORS
from edcc_ros.core.kinematics import CartesianKinematics, Kinematics, solve_transpose
from edcc_ros.core.multidof_graph import contact_width, nd_state_fields
from edcc_ros.core.multidof_scenarios import NdTrajectory
from edcc_ros.core.validation import ParameterError

METHOD_COLORS = {'none': COLORS['none'], 'tdpa': COLORS['tdpa'], 'edcc_axis': '#2ca02c',
                 'edcc_normal': COLORS['edcc']}
#: Counters of ``passivation/state`` reported as ``NdTrajectory.counters`` (by their key).
_COUNTERS = {'velocity_guard': 'velocity_guard_count', 'force_guard': 'force_guard_count',
             'damping_guard': 'damping_guard_count', 'passivation': 'passivation_count'}

JointSample = tuple[int, Sequence[float], Sequence[float], Sequence[float]]
EnvSample = tuple[int, Sequence[float], Sequence[float], Sequence[float]]


def nd_trajectory(joint_states: Sequence[JointSample], env: Sequence[EnvSample],
                  states: Sequence[tuple[int, Sequence[float]]], state_names: Sequence[str],
                  kin: Kinematics, joints: Sequence[str], faces: int, *, scenario: str,
                  method: str, variant: str, dt: float, slide: tuple[float, float],
                  diverged: bool = False) -> tuple[NdTrajectory, int, int]:
    """Samples present in all three streams, in stamp order (a stamp seen twice keeps its
    first message); with the joint states not in it, and of those the ones before its first
    sample (a real-time device held still before the loop closed).

    :param joint_states: (stamp [ns], position, velocity, effort) per message.
    :param env: (stamp, position = q*, effort = -f_c, velocity = contact block) per message.
    :param states: (stamp, values) per ``passivation/state`` message, named ``state_names``.
    """
    n = len(joints)
    width = contact_width(n, faces)
    wanted = nd_state_fields(joints, faces)
    missing = [name for name in wanted if name not in state_names]
    if missing:
        raise ParameterError(f'passivation/state lacks {", ".join(missing[:4])}: not an '
                             f'N-DOF run of joints {list(joints)} with {faces} face(s)')
    col = {name: list(state_names).index(name) for name in wanted}
    js: dict[int, JointSample] = {}
    for sample in joint_states:
        if len(sample[1]) == n:
            js.setdefault(sample[0], sample)
    ev: dict[int, EnvSample] = {}
    for sample in env:
        if len(sample[2]) == n and len(sample[3]) == width:
            ev.setdefault(sample[0], sample)
    st: dict[int, Sequence[float]] = {}
    for stamp, values in states:
        st.setdefault(stamp, values)
    common = sorted(set(js) & set(ev) & set(st))
    steps, m = len(common), kin.task_dim
    cartesian = isinstance(kin, CartesianKinematics)

    def task(jac: list[list[float]], joint_force: Sequence[float]) -> list[float]:
        return list(joint_force) if cartesian else solve_transpose(jac, joint_force)

    out = {name: np.zeros((steps, w)) for name, w in (
        ('q', n), ('qd', n), ('x', m), ('fc', m), ('fc_joint', n), ('force', n),
        ('applied', n), ('applied_task', m), ('passivation_joint', n), ('passivation', m),
        ('face_energy', faces), ('depth', faces))}
    energy = np.zeros(steps)
    normal = np.zeros((steps, faces, m))
    jac = kin.new_jacobian()
    x = [0.0] * m
    for k, stamp in enumerate(common):
        _, q, qd, _ = js[stamp]
        _, _, env_effort, contact = ev[stamp]
        values = st[stamp]
        kin.fk_into(q, x)
        kin.jacobian_into(q, jac)
        out['q'][k] = q
        out['qd'][k] = qd
        out['x'][k] = x
        fc = [-e for e in env_effort]
        out['fc_joint'][k] = fc
        out['fc'][k] = task(jac, fc)
        force = [values[col[f'force/{j}']] for j in joints]
        out['force'][k] = force
        fd = [values[col[f'passivation_force/{j}']] for j in joints]
        out['passivation_joint'][k] = fd
        out['passivation'][k] = task(jac, fd)
        nxt = js.get(common[k + 1]) if k + 1 < steps else None
        applied = [-e for e in nxt[3]] if nxt is not None else force
        out['applied'][k] = applied
        out['applied_task'][k] = task(jac, applied)
        energy[k] = values[col['energy']]
        for i in range(faces):
            base = i * (2 + n)
            out['depth'][k, i] = contact[base]
            normal[k, i] = task(jac, contact[base + 2:base + 2 + n])
            out['face_energy'][k, i] = values[col[f'face_energy/{i}']]
    last = st[common[-1]] if steps else ()
    counters = {key: int(last[col[name]]) for key, name in _COUNTERS.items()} if steps else {}
    tr = NdTrajectory(scenario=scenario, method=method, variant=variant, dt=dt, slide=slide,
                      time=np.arange(steps, dtype=np.float64) * dt, true_x=out['x'].copy(),
                      energy=energy, normal=normal, diverged=diverged, counters=counters,
                      **out)
    leading = sum(1 for s in js if s < common[0]) if steps else len(js)
    return tr, len(js) - steps, leading


def save_trajectory(tr: NdTrajectory, path: Path) -> None:
    """The per-sample arrays of ``tr`` as .npz (``record.npz`` of an N-DOF run)."""
    arrays = {name: getattr(tr, name) for name in (
        'time', 'q', 'qd', 'x', 'fc', 'fc_joint', 'force', 'applied', 'applied_task',
        'passivation_joint', 'passivation', 'energy', 'face_energy', 'depth', 'normal')}
    np.savez_compressed(path, allow_pickle=False, **arrays)


def force_components(tr: NdTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """Per sample: F_d along the deepest face's normal, and the magnitude of the rest."""
    face = np.argmax(tr.depth, axis=1)
    normal = np.zeros(tr.steps)
    tangential = np.zeros(tr.steps)
    for k in range(tr.steps):
        n = tr.normal[k, face[k]]
        use = tr.depth[k] > 0.0
        if not use.any():
            use = np.arange(tr.depth.shape[1]) == face[k]
        fd = tr.passivation[k]
        normal[k] = float(fd @ n)
        tangential[k] = float(np.linalg.norm(tangent_projector(tr.normal[k], use) @ fd))
    return normal, tangential


def _plt() -> Any:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _color(label: str) -> str:
    return METHOD_COLORS.get(label.split()[0], 'k')


def path_figure(path: Path, name: str, runs: Mapping[str, NdTrajectory]) -> Path:
    """The tool's path (3-D, or planar), coloured by |F_d|, one panel per run."""
    plt = _plt()
    n = len(runs)
    three_d = next(iter(runs.values())).x.shape[1] == 3
    fig = plt.figure(figsize=(4.6 * n, 4.4))
    peak = max((float(np.max(np.linalg.norm(tr.passivation, axis=1))) for tr in runs.values()
                if tr.steps), default=0.0) or 1.0
    for i, (method, tr) in enumerate(runs.items()):
        mag = np.linalg.norm(tr.passivation, axis=1)
        if three_d:
            ax = fig.add_subplot(1, n, i + 1, projection='3d')
            sc = ax.scatter(tr.x[:, 0], tr.x[:, 1], tr.x[:, 2], c=mag, s=2, cmap='viridis',
                            vmin=0.0, vmax=peak)
            ax.set(xlabel='x [m]', ylabel='y [m]', zlabel='z [m]')
            # Equal scales, so that a circle on the sphere looks like one.
            ax.set_box_aspect(tuple(np.ptp(tr.x, axis=0) + 1e-3))
            ax.view_init(elev=30.0, azim=60.0)
        else:
            ax = fig.add_subplot(1, n, i + 1)
            sc = ax.scatter(tr.x[:, 0], tr.x[:, 1], c=mag, s=2, cmap='viridis', vmin=0.0,
                            vmax=peak)
            ax.set(xlabel='x [m]', ylabel='y [m]')
            ax.set_aspect('equal', adjustable='datalim')
        ax.set_title(method)
    fig.colorbar(sc, ax=fig.axes, shrink=0.7, label='|F_d| [N]')
    fig.suptitle(f'{name}: tool path coloured by passivation force')
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _two_panels(runs: Mapping[str, NdTrajectory],
                series: Callable[[NdTrajectory], tuple[np.ndarray, np.ndarray] | None]
                ) -> tuple[Any, Any, Any]:
    """A 1 x 2 figure with, for each run, ``series(run)`` (left, right) drawn over time."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for method, tr in runs.items():
        curves = series(tr)
        if curves is None:
            continue
        for ax, y in zip(axes, curves):
            ax.plot(tr.time, y, color=_color(method), label=method, lw=0.9)
    return plt, fig, axes


def _save(plt: Any, fig: Any, axes: Any, path: Path, title: str) -> Path:
    """Grid and legend on every axis, then title, write and close the figure."""
    for ax in axes:
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def energy_figure(path: Path, name: str, runs: Mapping[str, NdTrajectory]) -> Path:
    """The joint-space energy over time: whole range (symlog) and near zero."""
    plt, fig, axes = _two_panels(runs, lambda tr: (tr.energy, tr.energy))
    axes[0].set_yscale('symlog', linthresh=1e-3)
    axes[0].set(title='energy E (symlog)', xlabel='time [s]', ylabel='E [J]')
    axes[1].set_ylim(-2e-3, 1e-2)
    axes[1].axhline(-1e-4, color='k', ls=':', lw=0.8)
    axes[1].set(title='near zero (dotted: -1e-4 J)', xlabel='time [s]', ylabel='E [J]')
    return _save(plt, fig, axes, path, f'{name}: joint-space energy')


def passivation_figure(path: Path, name: str, runs: Mapping[str, NdTrajectory]) -> Path:
    """The passivation force along the contact normal and tangential to it, over time."""
    plt, fig, axes = _two_panels(
        runs, lambda tr: None if tr.method == 'none' else force_components(tr))
    slide = next(iter(runs.values())).slide
    for ax, title in zip(axes, ('along the normal, F_d . n [N]', 'tangential, |P_t F_d| [N]')):
        ax.axvspan(*slide, color='0.9', zorder=0)
        ax.set(title=f'passivation force {title}', xlabel='time [s] (grey: sliding)')
    return _save(plt, fig, axes, path, f'{name}: passivation force')


def write_nd_figures(out: Path, name: str, runs: Mapping[str, NdTrajectory]) -> list[Path]:
    """The three figures of one scenario, every run overlaid (or one panel each)."""
    return [path_figure(out / f'{name}_path.png', name, runs),
            energy_figure(out / f'{name}_energy.png', name, runs),
            passivation_figure(out / f'{name}_passivation.png', name, runs)]
