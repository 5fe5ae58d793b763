"""Episode GIFs, learning curves and the attention analysis (matplotlib, Pillow).

- :func:`render_episode` draws a recorded :class:`~sarnet_jax.evaluate.Trajectory`
  frame by frame: particle environments (agents coloured by team, landmarks
  grey, the deception goal outlined) and the traffic junction (road cells,
  alive cars, cars sharing a cell in red). For models with attention
  (SARNet, TarMAC) every sender → receiver weight above ``min_weight`` is an
  edge whose opacity and width grow with the weight.
- :func:`plot_curves` plots metrics of ``metrics.csv`` rows against
  environment steps (one line per seed plus their mean).
- :func:`plot_attention_analysis` is the paper's Fig. 3 (top): one agent's
  attention over an episode next to its normalised distances to the others.

Requires the ``viz`` extra (matplotlib, which brings Pillow).
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sarnet_jax.training.loop import WALL_KEY

TEAM_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("rendering needs matplotlib: pip install 'sarnet-jax[viz]'") from err
    return plt


def _host(tree: Any) -> Any:
    import jax

    return jax.tree.map(np.asarray, jax.device_get(tree))


def _figure_to_rgb(fig: Any) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _finish_frame(plt: Any, fig: Any, ax: Any, title: str, t: int) -> np.ndarray:
    """No ticks, ``"<title> t=<t>"``, render ``fig`` to ``uint8[H, W, 3]`` and close it."""
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"{title} t={t}", fontsize=9)
    frame = _figure_to_rgb(fig)
    plt.close(fig)
    return frame


def _save_figure(plt: Any, fig: Any, path: str | os.PathLike, title: str = "") -> Path:
    """Title, tight layout, save (creating the folder) and close ``fig``."""
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 10.0) -> Path:
    """Write ``frames`` (``uint8[H, W, 3]`` each) as a looping GIF."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def gif_strip(gif: str | os.PathLike, steps: Sequence[int], path: str | os.PathLike) -> Path:
    """Frames ``steps`` of the GIF ``gif`` side by side in one PNG (a still of
    an episode for a README; negative steps count from the end)."""
    from PIL import Image, ImageSequence

    with Image.open(gif) as im:
        frames = [f.convert("RGB") for f in ImageSequence.Iterator(im)]
    try:
        chosen = [frames[s] for s in steps]
    except IndexError:
        raise ValueError(f"gif_strip: {gif} has {len(frames)} frames; steps {list(steps)} are out of range") from None
    if not chosen:
        raise ValueError("gif_strip: no steps")
    width, height = sum(f.width for f in chosen), max(f.height for f in chosen)
    strip = Image.new("RGB", (width, height), "white")
    x = 0
    for f in chosen:
        strip.paste(f, (x, 0))
        x += f.width
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    strip.save(path)
    return path


# ---------------------------------------------------------------- episodes
def _agent_positions(env: Any, state: Any, t: int) -> dict[str, np.ndarray]:
    """``{team: [n, 2]}`` positions at step ``t`` (particle envs)."""
    pos = state.p_pos[t]
    return {team: pos[env.team_slices[team]] for team in env.teams}


def _attention_edges(
    ax: Any, pos: np.ndarray, att: np.ndarray, alive: np.ndarray, min_weight: float, colour: str
) -> None:
    """Edges sender j → receiver i with opacity ∝ ``att[i, j]`` (self excluded)."""
    n = att.shape[0]
    for i in range(n):
        for j in range(n):
            w = float(att[i, j])
            if i == j or w < min_weight or not (alive[i] and alive[j]):
                continue
            ax.annotate(
                "",
                xy=pos[i],
                xytext=pos[j],
                arrowprops=dict(arrowstyle="->", color=colour, alpha=min(1.0, 0.15 + w), lw=0.5 + 3.0 * w),
            )


def _mpe_frame(
    plt: Any, env: Any, params: Any, traj: Any, t: int, attention_teams: Sequence[str], min_weight: float, title: str
) -> np.ndarray:
    fig, ax = plt.subplots(figsize=(4, 4), dpi=80)
    size = np.asarray(params.size)
    total = env.total_agents
    pos_all = traj.states.p_pos[t]
    for k in range(env.n_landmarks):
        goal = bool(getattr(env, "has_goal", False)) and int(traj.states.goal[t]) == k
        ax.add_patch(
            plt.Circle(
                pos_all[total + k], size[total + k], color="0.6", ec="red" if goal else None, lw=2 if goal else 0
            )
        )
    positions = _agent_positions(env, traj.states, t)
    for c, team in enumerate(env.teams):
        sl = env.team_slices[team]
        for i, p in enumerate(positions[team]):
            ax.add_patch(plt.Circle(p, size[sl][i], color=TEAM_COLOURS[c % len(TEAM_COLOURS)], alpha=0.8))
        if team in attention_teams:
            alive = np.ones(len(positions[team]), bool)
            _attention_edges(ax, positions[team], traj.attention[team][t], alive, min_weight, "black")
    lim = max(1.2, float(np.max(np.abs(pos_all))) + 0.2)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    return _finish_frame(plt, fig, ax, title, t)


def _tj_frame(
    plt: Any, env: Any, traj: Any, t: int, attention_teams: Sequence[str], min_weight: float, title: str
) -> np.ndarray:
    fig, ax = plt.subplots(figsize=(4, 4), dpi=80)
    road = np.zeros((env.size, env.size), bool)
    for r, length in enumerate(env.route_lengths):
        cells = env.route_cells[r, :length]
        road[cells[:, 0], cells[:, 1]] = True
    ax.imshow(np.where(road, 0.85, 0.3), cmap="gray", vmin=0, vmax=1, origin="upper")
    loc, alive = traj.states.car_loc[t], traj.states.alive[t]
    counts: dict[tuple[int, int], int] = {}
    for i in np.flatnonzero(alive):
        counts[tuple(loc[i])] = counts.get(tuple(loc[i]), 0) + 1
    for i in np.flatnonzero(alive):
        crashed = counts[tuple(loc[i])] > 1
        ax.add_patch(
            plt.Rectangle((loc[i][1] - 0.4, loc[i][0] - 0.4), 0.8, 0.8, color="red" if crashed else "tab:blue")
        )
        ax.text(loc[i][1], loc[i][0], str(i), ha="center", va="center", color="white", fontsize=6)
    if "agents" in attention_teams:
        xy = np.stack([loc[:, 1], loc[:, 0]], -1).astype(float)
        _attention_edges(ax, xy, traj.attention["agents"][t], alive, min_weight, "yellow")
    return _finish_frame(plt, fig, ax, title, t)


def render_episode(
    env: Any,
    env_params: Any,
    trajectory: Any,
    path: str | os.PathLike,
    *,
    attention_teams: Sequence[str] = (),
    min_weight: float = 0.1,
    fps: float = 10.0,
    title: str = "",
    max_steps: int | None = None,
) -> Path:
    """Write a GIF of a recorded episode (particle environments or traffic junction).

    ``attention_teams``: teams whose model reports attention; their edges are drawn.
    ``max_steps``: draw only the episode's first steps (smoke runs: a frame costs
    about 0.1 s of matplotlib); ``None`` draws them all."""
    if max_steps is not None and not (isinstance(max_steps, int) and max_steps >= 1):
        raise ValueError(f"render_episode: max_steps must be an int >= 1 or None, got {max_steps!r}")
    plt = _plt()
    traj = _host(trajectory)
    steps = len(next(iter(traj.rewards.values())))
    if max_steps is not None:
        steps = min(steps, max_steps)
    is_tj = hasattr(env, "route_cells")
    if not is_tj and not hasattr(env, "team_slices"):
        raise ValueError(f"render_episode: no renderer for environment {getattr(env, 'name', env)!r}")
    frames = []
    for t in range(steps):
        if is_tj:
            frames.append(_tj_frame(plt, env, traj, t, attention_teams, min_weight, title))
        else:
            frames.append(_mpe_frame(plt, env, env_params, traj, t, attention_teams, min_weight, title))
    return save_gif(frames, path, fps)


# ------------------------------------------------------------------ curves
_INDEXED = re.compile(r"^(.*)\[(\d+)\]$")


def curve_series(rows: Sequence[Mapping[str, float]], key: str) -> dict[int, np.ndarray]:
    """``{seed index: values [segments]}`` of metric ``key`` (``key`` itself
    when one seed was trained, else ``key[i]``)."""
    if not rows:
        return {}
    if key in rows[0]:
        return {0: np.array([r[key] for r in rows], float)}
    out = {}
    for name in rows[0]:
        m = _INDEXED.match(name)
        if m and m.group(1) == key:
            out[int(m.group(2))] = np.array([r[name] for r in rows], float)
    return dict(sorted(out.items()))


def plot_curves(
    rows: Sequence[Mapping[str, float]],
    keys: Sequence[str],
    path: str | os.PathLike,
    *,
    title: str = "",
) -> Path:
    """One panel per metric against environment steps; thin lines per seed,
    a thick line for their mean. When the rows have the host loop's wall
    clock (``wall_s``, seconds since the run started, compilation included),
    a second row of panels shows the same metrics against it. Metrics absent
    from ``rows`` are skipped (a ``ValueError`` if none is present). NaN
    entries (a segment in which no episode ended) are left out, so the lines
    join the reported points."""
    plt = _plt()
    present = [k for k in keys if curve_series(rows, k)]
    if not present:
        raise ValueError(f"plot_curves: none of {list(keys)} is in the metrics")
    axes_x = [("environment steps", curve_series(rows, "env_steps"))]
    wall = curve_series(rows, WALL_KEY)
    if wall and np.all(np.isfinite(wall[0])):
        axes_x.append(("wall-clock seconds (compilation included)", wall))
    fig, axes = plt.subplots(
        len(axes_x), len(present), figsize=(4.5 * len(present), 3.2 * len(axes_x)), dpi=100, squeeze=False
    )
    for row_axes, (label, x) in zip(axes, axes_x):
        for ax, key in zip(row_axes, present):
            _curve_panel(ax, curve_series(rows, key), x, label)
            ax.set_title(key, fontsize=9)
    return _save_figure(plt, fig, path, title)


def _curve_panel(ax: Any, series: dict[int, np.ndarray], x: dict[int, np.ndarray], label: str) -> None:
    """Draw one metric's per-seed lines (and their mean) against ``x``."""
    for i, y in series.items():
        xs = np.asarray(x.get(i, x.get(0, np.arange(1, len(y) + 1))))
        ok = np.isfinite(y)
        ax.plot(
            xs[ok],
            np.asarray(y)[ok],
            lw=0.8,
            alpha=0.5 if len(series) > 1 else 1.0,
            marker="." if ok.sum() < 30 else None,
        )
    if len(series) > 1:
        stacked = np.stack(list(series.values()))
        with warnings.catch_warnings():  # a segment where every seed is NaN (no episode ended) stays NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(stacked, 0)
        ok = np.isfinite(mean)
        ax.plot(np.asarray(next(iter(x.values())))[ok], mean[ok], lw=2.0, color="black", label="mean")
        ax.legend(fontsize=7)
    ax.set_xlabel(label)
    ax.grid(alpha=0.3)


# --------------------------------------------------------------- attention
def attention_and_distances(env: Any, trajectory: Any, team: str, agent: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Agent ``agent``'s attention ``[T, n]`` over its team and its distances
    ``[T, n]`` to each teammate normalised per step by the largest one
    (self: distance 0). Particle environments only."""
    traj = _host(trajectory)
    att = np.asarray(traj.attention[team])[:, agent, :]
    pos = np.asarray(traj.states.p_pos)[:, env.team_slices[team]]
    dist = np.linalg.norm(pos - pos[:, agent : agent + 1], axis=-1)
    norm = dist / np.maximum(dist.max(axis=1, keepdims=True), 1e-8)
    return att, norm


def plot_attention_analysis(
    env: Any, trajectory: Any, team: str, path: str | os.PathLike, *, agent: int = 0, title: str = ""
) -> Path:
    """Fig. 3 (top): agent ``agent``'s attention to each teammate over an
    episode (top) and its normalised distance to each (bottom)."""
    plt = _plt()
    att, dist = attention_and_distances(env, trajectory, team, agent)
    steps = np.arange(1, att.shape[0] + 1)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 4.5), dpi=100, sharex=True)
    for j in range(att.shape[1]):
        label = f"agent {j + 1}" + (" (self)" if j == agent else "")
        colour = f"C{j % 10}"  # the same colour for agent j in both panels
        a1.plot(steps, att[:, j], label=label, lw=1.2, ls="--" if j == agent else "-", color=colour)
        if j != agent:
            a2.plot(steps, dist[:, j], label=label, lw=1.2, color=colour)
    a1.set_ylabel(f"attention of agent {agent + 1}")
    a2.set_ylabel("normalised distance")
    a2.set_xlabel("episode step")
    a1.legend(fontsize=6, ncol=3)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    return _save_figure(plt, fig, path, title)


__all__ = [
    "attention_and_distances",
    "curve_series",
    "gif_strip",
    "plot_attention_analysis",
    "plot_curves",
    "render_episode",
    "save_gif",
]
